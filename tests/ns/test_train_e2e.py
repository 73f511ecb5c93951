"""End to end on the CPU: ns-train sc4dgs-cpu-smoke on a self-calibrated tiny synthetic video (with and without the
deformation), ns-eval against the training's own last evaluation, checkpoint reload, export at two times, camera
paths (rendered in-process: ns-render needs ffmpeg)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

BIN = Path(sys.executable).parent
ITERATIONS = 250
RES_SCALE = 0.5
"""Train at half the resolution the scene is calibrated at (the CPU rasterizer's cost grows with the pixels)."""
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}  # conftest.py registers the sc4dgs-cpu-smoke preset


def _train(scene: Path, out: Path, name: str, deformation: bool) -> Path:
    cmd = [str(BIN / "ns-train"), "sc4dgs-cpu-smoke", "--data", str(scene), "--output-dir", str(out),
           "--experiment-name", "e2e", "--timestamp", name, "--max-num-iterations", str(ITERATIONS),
           "--vis", "tensorboard", "--pipeline.model.use-deformation", str(deformation),
           "--steps-per-eval-all-images", str(ITERATIONS - 1),  # the last step's model, evaluated in training
           "--pipeline.datamanager.camera-res-scale-factor", str(RES_SCALE),
           "sc4dgs-data", "--min-seed-points", "1000"]
    result = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    return out / "e2e" / "sc4dgs-cpu-smoke" / name / "config.yml"


def _eval(config: Path) -> dict:
    output = config.parent / "eval.json"
    cmd = [str(BIN / "ns-eval"), "--load-config", str(config), "--output-path", str(output)]
    result = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(output.read_text())["results"]


@pytest.fixture(scope="module")
def runs(calib_scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    configs = {name: _train(calib_scene, out, name, deformation) for name, deformation in
               (("dynamic", True), ("static", False))}
    return {name: (config, _eval(config)) for name, config in configs.items()}


@pytest.fixture(scope="module")
def pipeline(runs):
    from nerfstudio.utils.eval_utils import eval_setup

    _, pipeline, checkpoint, _ = eval_setup(runs["dynamic"][0], test_mode="inference")
    return pipeline, checkpoint


def _scalars(config: Path, tag: str) -> np.ndarray:
    """The values the training run logged to TensorBoard under ``tag``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(config.parent))
    events.Reload()
    return np.array([e.value for e in events.Scalars(tag)])


def _train_losses(config: Path) -> np.ndarray:
    return _scalars(config, "Train Loss")


def test_training_loss_falls(runs):
    losses = _train_losses(runs["dynamic"][0])
    assert len(losses) >= 10
    assert losses[-5:].mean() < 0.8 * losses[:3].mean()


def test_eval_writes_metrics_and_deformation_beats_static(runs):
    dynamic, static = runs["dynamic"][1], runs["static"][1]
    for results in (dynamic, static):
        assert {"psnr", "ssim", "lpips", "psnr_static", "ssim_static"} <= set(results)  # the scene has masks/
        assert 0 < results["ssim"] <= 1 and 0 <= results["lpips"] <= 1 and 0 < results["ssim_static"] <= 1
    print(f"held-out PSNR dynamic {dynamic['psnr']:.2f} dB (static part {dynamic['psnr_static']:.2f} dB) vs "
          f"static model {static['psnr']:.2f} dB (static part {static['psnr_static']:.2f} dB)")
    assert dynamic["psnr"] > static["psnr"]


def test_checkpoint_holds_the_whole_model_and_evaluates_as_the_trained_model_did(runs, pipeline):
    """ns-eval, from the saved checkpoint, gives the metrics the training process computed on its last step's model
    before saving: the checkpoint holds everything the renders depend on (Gaussians, MLP, training step)."""
    config, results = runs["dynamic"]
    in_training = _scalars(config, "Eval Images Metrics Dict (all images)/psnr")
    assert len(in_training) == 1
    assert abs(float(in_training[-1]) - results["psnr"]) < 1e-3

    pipeline, checkpoint = pipeline
    state = torch.load(checkpoint, map_location="cpu")["pipeline"]
    model_state = {k[len("_model."):]: v for k, v in state.items() if k.startswith("_model.")}
    assert any(k.startswith("deformation.") for k in model_state)
    pipeline.model.load_state_dict(model_state, strict=True)  # nerfstudio itself falls back to strict=False


def test_export_at_two_times_moves_the_gaussians_only(runs, tmp_path):
    from plyfile import PlyData

    from sc4dgs_ns.cli.export import ExportArgs, main

    config = runs["dynamic"][0]
    paths = [main(ExportArgs(load_config=config, output_path=tmp_path / f"t{t}.ply", time=t)) for t in (0.0, 1.0)]
    at0, at1 = (PlyData.read(str(p))["vertex"].data for p in paths)
    assert len(at0) == len(at1) > 0
    names = at0.dtype.names
    assert names[:3] == ("x", "y", "z") and {"f_dc_0", "opacity", "scale_0", "rot_0"} <= set(names)
    xyz0, xyz1 = (np.stack([a["x"], a["y"], a["z"]], -1) for a in (at0, at1))
    assert np.linalg.norm(xyz1 - xyz0, axis=-1).max() > 1e-4  # the deformation moved them
    for name in ("opacity", "f_dc_0", "f_dc_1", "f_dc_2"):  # and changed nothing else but pose and size
        assert np.array_equal(at0[name], at1[name])


def test_camera_paths_render_over_time_and_orbit(runs, pipeline, tmp_path):
    from nerfstudio.cameras.camera_paths import get_path_from_json

    from sc4dgs_ns.cli.camera_path import CameraPathArgs, main

    config = runs["dynamic"][0]
    pipeline, _ = pipeline
    train = pipeline.datamanager.train_dataset.cameras
    fixed = json.loads(main(CameraPathArgs(config, tmp_path / "fixed.json", kind="fixed", num_frames=3,
                                           camera_index=0)).read_text())
    orbit = json.loads(main(CameraPathArgs(config, tmp_path / "orbit.json", kind="bullet-time", num_frames=3,
                                           camera_index=0, time=0.5)).read_text())
    fixed_cams, orbit_cams = get_path_from_json(fixed), get_path_from_json(orbit)
    assert torch.allclose(fixed_cams.times.squeeze(-1), torch.tensor([0.0, 0.5, 1.0]))
    assert torch.allclose(orbit_cams.times.squeeze(-1), torch.full((3,), 0.5))
    assert torch.allclose(fixed_cams.camera_to_worlds[0], train.camera_to_worlds[0], atol=1e-6)
    assert abs(float(fixed_cams.fy[0]) / float(train.fy[0]) - 1) < 1e-4
    centres = orbit_cams.camera_to_worlds[:, :3, 3]
    assert torch.allclose(orbit_cams.camera_to_worlds[1], train.camera_to_worlds[0], atol=1e-5)  # middle = start
    assert (centres[0] - centres[2]).norm() > 1e-3
    with torch.no_grad():
        frames = [pipeline.model.get_outputs_for_camera(fixed_cams[i:i + 1])["rgb"] for i in range(3)]
    assert frames[0].shape == (fixed["render_height"], fixed["render_width"], 3)
    assert (frames[0] - frames[2]).abs().max() > 1e-3  # same view, different times
