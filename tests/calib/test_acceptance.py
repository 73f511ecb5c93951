"""Acceptance: the real chain (sc4dgs-synth scene -> SPE -> default-mode calibration, no GT used by the method)
meets the accuracy targets; static and bad-by-construction inputs are handled."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from PIL import Image

from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.calib.pipeline import calibrate_scene
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.synth.config import SynthConfig
from sc4dgs_ns.synth.generate import generate_scene
from sc4dgs_ns.synth.ground_truth import load_ground_truth

pytestmark = pytest.mark.slow


def _scene(tmp_path_factory, preset: str, num_frames: int):
    folder = tmp_path_factory.mktemp(preset)
    return generate_scene(SynthConfig(preset=preset, num_frames=num_frames, supersample=1, seed=0), folder / "scene",
                          show_progress=False)


def _metrics(scene, result):
    gt = load_ground_truth(scene).cameras
    return camera_metrics(read_cameras(result.output_dir / "transforms.json"), gt)


@pytest.fixture(scope="module")
def static_scene(tmp_path_factory):
    return _scene(tmp_path_factory, "static", 16)


def test_orbit_meets_targets(tmp_path_factory):
    scene = _scene(tmp_path_factory, "orbit", 80)
    result = calibrate_scene(scene, None, CalibrationConfig(), progress=False)
    m = _metrics(scene, result)
    assert result.motion == "translating"
    assert m.focal_relative_error < 0.01
    assert m.ate_relative < 0.005
    assert m.rpe_rotation_deg_median < 0.1
    assert result.mean_error_px < 0.5
    again = calibrate_scene(scene, None, CalibrationConfig(), progress=False)  # cached: same answer at once
    assert again.cached and again.focal_px == pytest.approx(result.focal_px)
    assert np.array_equal(again.point_valid, result.point_valid)
    assert np.allclose(again.points, result.points, atol=1e-5 * np.abs(result.points).max())


def test_orbit_without_masks(tmp_path_factory, tmp_path):
    """Masks are optional (the paper needs them): points on the moving object are rejected as outliers."""
    scene = _scene(tmp_path_factory, "orbit", 40)
    shutil.copytree(scene / "images", tmp_path / "images")
    result = calibrate_scene(tmp_path, None, CalibrationConfig(), progress=False)
    m = _metrics(scene, result)
    assert m.focal_relative_error < 0.02
    assert m.ate_relative < 0.01
    assert result.mean_error_px < 0.5


def test_rotate_meets_targets(tmp_path_factory):
    scene = _scene(tmp_path_factory, "rotate", 40)
    result = calibrate_scene(scene, None, CalibrationConfig(), progress=False)
    m = _metrics(scene, result)
    # the hand-held rotate preset moves its centre by 4 cm, which SPE resolves at 320x240 (~0.04 px track noise): the
    # translating model may win the model selection, and either must meet the rotation targets
    assert result.motion in ("rotation", "translating")
    assert m.focal_relative_error < 0.02
    assert m.rotation_error_deg_median < 0.3


def test_static_reports_static_camera(static_scene):
    result = calibrate_scene(static_scene, None, CalibrationConfig(), progress=False)
    assert result.motion == "static" and "static camera" in result.message
    cams = read_cameras(result.output_dir / "transforms.json")
    assert np.isfinite(cams.w2c).all() and np.isfinite(cams.fx).all() and np.isfinite(result.points).all()


def test_blank_frames_are_calibrated_and_named_in_the_warning(static_scene, tmp_path):
    """A few frames without structure (here 2 of 16, blank) no longer stop the clip: they get poses from their
    neighbours and the warning names them; when they are most of the clip it is an input error naming them."""
    import json

    shutil.copytree(static_scene / "images", tmp_path / "images")
    paths = sorted((tmp_path / "images").iterdir())
    for i in (4, 9):
        Image.fromarray(np.full((240, 320, 3), 128, np.uint8)).save(paths[i])
    result = calibrate_scene(tmp_path, None, CalibrationConfig(), progress=False)
    assert result.motion == "static" and len(result.cameras) == 16
    warning = json.loads((result.output_dir / "calibration.json").read_text())["model_selection"]["warning"]
    assert f"{paths[4].stem}, {paths[9].stem}" in warning
    for i in range(9):
        Image.fromarray(np.full((240, 320, 3), 128, np.uint8)).save(paths[i])
    with pytest.raises(InputError, match=f"{paths[0].stem}, {paths[1].stem}"):
        calibrate_scene(tmp_path, tmp_path / "again", CalibrationConfig(), progress=False)


def test_calibrate_cli_runs_and_reports_errors(static_scene, tmp_path):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "sc4dgs_ns.cli.calibrate"]
    ok = subprocess.run(cmd + ["--data", str(static_scene), "--output", str(tmp_path / "out")], capture_output=True,
                        text=True)
    assert ok.returncode == 0, ok.stderr
    assert "static camera" in ok.stdout
    for name in ("transforms.json", "tracks.npz", "tracks.png", "tracks.mp4", "trajectory.png", "calibration.json",
                 "structural_points.ply", "sparse/0/cameras.bin"):
        assert (tmp_path / "out" / name).exists(), name
    bad = subprocess.run(cmd + ["--data", str(tmp_path / "missing")], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error: --data") and "Traceback" not in bad.stderr
