"""Masks in the calibration pipeline: auto estimates them for a scene without masks/ (the large crossing object
of sc4dgs-synth --object-path cross must then not corrupt the cameras), given uses the scene's, none uses none;
the masks are written to <output>/masks/ (readable back as a scene's masks/), drawn in masks.png, recorded
in calibration.json and in the cache manifest."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
from sc4dgs_ns.calib.pipeline import calibrate_scene
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.frames import load_frames
from sc4dgs_ns.masks.output import mask_iou
from sc4dgs_ns.synth.config import SynthConfig
from sc4dgs_ns.synth.generate import generate_scene
from sc4dgs_ns.synth.ground_truth import load_ground_truth


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    """A 24-frame 160x120 orbit with one large object crossing the view (a third of the frame wide)."""
    config = SynthConfig(preset="orbit", object_path="cross", width=160, height=120, num_frames=24, supersample=1,
                         seed=5)
    return generate_scene(config, tmp_path_factory.mktemp("cross") / "scene", show_progress=False)


def _images_only(scene, folder):
    shutil.copytree(scene / "images", folder / "images")
    return folder


def test_auto_without_masks_estimates_them_and_keeps_the_cameras(crossing, tmp_path):
    data = _images_only(crossing, tmp_path / "unmasked")
    result = calibrate_scene(data, None, CalibrationConfig(), progress=False)
    out = data / "sc4dgs"
    summary = json.loads((out / "calibration.json").read_text())
    assert summary["masks"]["source"] == "estimated" and summary["masks"]["dir"] == "masks"
    assert summary["masks"]["moving_tracks"] > 0 and summary["masks"]["frames_with_motion"] > 20
    written_share, used_share = summary["masks"]["moving_fraction_mean"], summary["masks"][
        "calibration_moving_fraction_mean"]  # the written masks and the narrower ones SPE and the solver used
    assert 0.5 * written_share < used_share < 2.0 * written_share
    names = [f"{i:05d}" for i in range(24)]
    assert sorted(p.stem for p in (out / "masks").iterdir()) == names
    assert all(f"masks/{n}.png" in summary["outputs"] for n in names) and "masks.png" in summary["outputs"]
    first = np.asarray(Image.open(out / "masks" / "00000.png"))
    assert first.dtype == np.uint8 and first.shape == (120, 160) and set(np.unique(first)) <= {0, 255}
    gt = load_ground_truth(crossing)
    estimated = load_frames(crossing).masks  # the generator's masks
    written = np.stack([np.asarray(Image.open(out / "masks" / f"{n}.png")) > 0 for n in names])
    assert mask_iou(written, estimated) > 0.5  # measured 0.978 (0.65 with the flow at the frames' 160 px)
    m = camera_metrics(read_cameras(result.transforms_path), gt.cameras)
    assert m.focal_relative_error < 0.02 and m.ate_relative < 0.01  # issue 10's large-object acceptance
    assert Image.open(out / "masks.png").size[0] >= 160
    again = calibrate_scene(data, None, CalibrationConfig(), progress=False)
    assert again.cached
    (out / "masks" / "00003.png").write_bytes((out / "masks" / "00004.png").read_bytes())  # edited by hand
    assert not calibrate_scene(data, None, CalibrationConfig(), progress=False).cached  # the manifest covers them

    # a corrected copy of <output>/masks/ given as <scene>/masks/ is read as given masks
    shutil.copytree(out / "masks", data / "masks")
    assert np.array_equal(load_frames(data).masks, written)
    none_out = tmp_path / "none"
    calibrate_scene(data, none_out, CalibrationConfig(masks="none"), progress=False)
    assert json.loads((none_out / "calibration.json").read_text())["masks"] == {"source": "none", "dir": None}
    assert not (none_out / "masks").exists() and not (none_out / "masks.png").exists()


def test_given_masks_are_used_and_written(small_orbit, tmp_path):
    calibrate_scene(small_orbit, tmp_path / "out", CalibrationConfig(masks="given"), progress=False)
    summary = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert summary["masks"]["source"] == "given"
    given = load_frames(small_orbit).masks
    written = np.stack([np.asarray(Image.open(tmp_path / "out" / "masks" / f"{i:05d}.png")) > 0 for i in range(12)])
    assert np.array_equal(written, given)


def test_given_without_masks_names_the_folder(small_orbit, tmp_path):
    data = _images_only(small_orbit, tmp_path / "scene")
    with pytest.raises(InputError, match=f"--config.masks given: {data / 'masks'} not found"):
        calibrate_scene(data, None, CalibrationConfig(masks="given"), progress=False)
    cli = subprocess.run([sys.executable, "-m", "sc4dgs_ns.cli.calibrate", "--data", str(data), "--config.masks",
                          "given"], capture_output=True, text=True)
    assert cli.returncode == 2 and cli.stderr.startswith("error: --config.masks given") and "Traceback" not in cli.stderr
    assert not (data / "sc4dgs" / "calibration.json").exists()
