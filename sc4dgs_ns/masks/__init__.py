"""Automatic motion masks without learned weights: tracks that move independently of the camera
(:mod:`~sc4dgs_ns.masks.tracks`), densified to per-frame pixel masks (:mod:`~sc4dgs_ns.masks.dense`), run on a
scene by :mod:`~sc4dgs_ns.masks.estimate` and written by :mod:`~sc4dgs_ns.masks.output`."""
