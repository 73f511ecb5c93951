"""sc4dgs-synth --object-path cross: one large object, about a third of the frame wide, crosses the view from left
to right over the clip while the camera translates."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.synth.config import SynthConfig
from sc4dgs_ns.synth.generate import generate_scene


def test_the_crossing_object_is_large_and_crosses(tmp_path):
    config = SynthConfig(preset="orbit", object_path="cross", width=96, height=72, num_frames=12, supersample=1)
    scene = generate_scene(config, tmp_path / "scene", show_progress=False)
    masks = np.stack([np.asarray(Image.open(scene / "masks" / f"{i:05d}.png")) > 0 for i in range(12)])
    middle = masks[6]
    cols = np.flatnonzero(middle.any(0))
    assert 0.25 < (cols.max() - cols.min() + 1) / 96 < 0.45  # a third of the width, fully in view mid-clip
    centres = [np.flatnonzero(m.any(0)).mean() for m in masks if m.any()]
    assert np.all(np.diff(centres) > 0)  # left to right
    assert masks[0].mean() < middle.mean() and masks[-1].mean() < middle.mean()  # enters and leaves


def test_crossing_needs_one_object():
    with pytest.raises(InputError, match="--num-objects"):
        SynthConfig(object_path="cross", num_objects=2).validate()
    with pytest.raises(InputError, match="--object-path"):
        SynthConfig(object_path="zigzag").validate()
