"""SPE test fixtures: the synthetic orbit scene (generated once per session) and small hand-made videos."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def orbit_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The synthetic ``orbit`` scene, 60 frames 320x240, with GT cameras, depth and masks."""
    from sc4dgs_ns.synth import SynthConfig, generate_scene

    out = tmp_path_factory.mktemp("orbit")
    return generate_scene(SynthConfig(preset="orbit", width=320, height=240, num_frames=60, seed=0), out,
                          show_progress=False)
