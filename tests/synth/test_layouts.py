"""The layouts, presets and textures added for the calibration panel (issue 9) make the scenes they promise."""

from __future__ import annotations

import numpy as np
import pytest

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.geometry import camera_centres
from sc4dgs_ns.synth import SynthConfig, generate_scene, load_ground_truth
from sc4dgs_ns.synth.layout import LAYOUTS, build_static_scene
from sc4dgs_ns.synth.paths import camera_path


def _render(tmp_path, **kw):
    config = SynthConfig(width=64, height=48, supersample=1, **kw)
    return load_ground_truth(generate_scene(config, tmp_path / "_".join(map(str, kw.values())), show_progress=False))


def _median_depth(gt) -> float:
    return float(np.median(np.stack([gt.depth(i) for i in range(len(gt))])))


def test_layout_depths(tmp_path):
    box_room = _render(tmp_path, preset="orbit", layout="box_room", num_frames=3)
    facade = _render(tmp_path, preset="rig", layout="facade")
    distant = _render(tmp_path, preset="orbit", layout="distant", num_frames=3)
    assert box_room.info["boxes"]["lo"] == [] and box_room.info["pillars_x_z_radius"] == []
    assert 4.0 < _median_depth(facade) < 9.0  # mostly the facade 6 m away
    assert _median_depth(distant) > 30.0  # mostly the far background
    near = np.stack([distant.depth(i) for i in range(3)]) < 8.0
    assert 0.02 < near.mean() < 0.5  # a few near objects
    for gt in (box_room, facade, distant):
        assert np.isfinite(np.stack([gt.depth(i) for i in range(len(gt))])).all()


def test_rig_pan_and_slow_orbit_paths():
    rig = camera_centres(camera_path("rig", 12))
    assert np.ptp(rig[:, 0]) == pytest.approx(4.8) and np.ptp(rig[:, 2]) < 0.25
    pan = camera_path("pan", 60)
    assert np.ptp(camera_centres(pan), axis=0).max() < 1e-12
    yaw = np.rad2deg(np.arctan2(pan[:, 2, 0], -pan[:, 2, 2]))
    assert np.ptp(yaw) == pytest.approx(60.0, abs=0.5)
    slow = camera_centres(camera_path("slow_orbit", 120))
    arc = np.rad2deg(np.arctan2(slow[:, 0], slow[:, 2]))
    assert np.ptp(arc) == pytest.approx(16.0, abs=0.1)
    # a point 3.6 m away moves well under a pixel per frame at focal 256 px, but degrees over the clip
    step = np.linalg.norm(np.diff(slow, axis=0), axis=1).max()
    assert 256 * step / 3.6 < 1.0


@pytest.mark.parametrize("texture", ["patches", "bricks"])
def test_textures_differ_from_the_waves_and_have_contrast(tmp_path, texture):
    base = _render(tmp_path, preset="orbit", layout="box_room", num_frames=2, texture="waves", num_objects=0)
    other = _render(tmp_path, preset="orbit", layout="box_room", num_frames=2, texture=texture, num_objects=0)
    a, b = base.image(0).astype(float), other.image(0).astype(float)
    assert np.abs(a - b).mean() > 10
    assert b.std() > 20
    np.testing.assert_array_equal(base.depth(0), other.depth(0))  # same geometry


def test_room_layout_is_unchanged_by_the_new_options():
    rng = np.random.default_rng([0, 0])
    scene = build_static_scene(SynthConfig(), rng)
    assert len(scene.boxes_lo) == len(LAYOUTS["room"].boxes_lo) == 4 and scene.wall_texture_scale == 1.0


def test_unknown_layout_and_texture_raise_input_error():
    with pytest.raises(InputError, match="--layout"):
        SynthConfig(layout="cave").validate()
    with pytest.raises(InputError, match="--texture"):
        SynthConfig(texture="marble").validate()
