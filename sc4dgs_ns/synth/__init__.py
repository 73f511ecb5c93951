"""Deterministic synthetic dynamic scenes with exact ground truth (``sc4dgs-synth``).

The names below load on first use, so that importing :mod:`sc4dgs_ns.synth.config` (``--help``) stays light.
"""

from importlib import import_module

_EXPORTS = {"SynthConfig": "config", "make_contact_sheet": "contact_sheet", "generate_scene": "generate",
            "GroundTruth": "ground_truth", "load_ground_truth": "ground_truth"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_EXPORTS[name]}"), name)
