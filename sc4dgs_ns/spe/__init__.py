"""Structural points extraction (SPE, the paper's Algorithm 1): candidates (:mod:`~sc4dgs_ns.spe.candidates`),
point trackers (:mod:`~sc4dgs_ns.spe.trackers`), extraction -> ``tracks.npz`` (:mod:`~sc4dgs_ns.spe.extract`), and
pictures of the result (:mod:`~sc4dgs_ns.spe.visualise`). Settings live in :mod:`~sc4dgs_ns.spe.config`, which
imports no tracker, so that importing the settings stays light (nerfstudio's dataparser discovery does)."""
