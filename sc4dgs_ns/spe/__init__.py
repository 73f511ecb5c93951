"""Structural points extraction (SPE, the paper's Algorithm 1): candidates, point trackers, extraction ->
``tracks.npz``, and pictures of the result.

The names below load on first use, so that importing :mod:`sc4dgs_ns.spe.config` (the CLIs' ``--help``) stays light.
"""

from importlib import import_module

_EXPORTS = {"SpeConfig": "config", "StructuralPoints": "extract", "extract_structural_points": "extract",
            "run_spe": "extract", "LucasKanadeTracker": "trackers", "OnnxCoTracker": "trackers",
            "Tracker": "trackers", "make_tracker": "trackers"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_EXPORTS[name]}"), name)
