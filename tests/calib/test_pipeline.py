"""Pipeline on tracks files: outputs well-formed, paper mode runs and decreases its loss, cache, CLI errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sc4dgs_ns.calib.export import camera_set
from sc4dgs_ns.calib.metrics import read_cameras
from sc4dgs_ns.calib.config import PaperConfig
from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.calib.pipeline import calibrate_tracks_file
from sc4dgs_ns.cli.eval_cameras import EvalCamerasArgs
from sc4dgs_ns.cli.eval_cameras import main as eval_main
from sc4dgs_ns.io_utils import save_npz_atomic

from synthetic_tracks import make_tracks


@pytest.fixture(scope="module")
def tracks(tmp_path_factory):
    st = make_tracks("orbit", 24, seed=4)
    folder = tmp_path_factory.mktemp("tracks")
    path = save_npz_atomic(folder / "tracks.npz", **st.tracks_dict())
    names = [f"{i:05d}.png" for i in range(24)]
    ref = camera_set(st.w2c, st.focal_px, 160, 120, 320, 240, names, np.linspace(0, 1, 24))
    return path, st, ref


def test_default_mode_writes_consistent_outputs(tracks, tmp_path):
    path, st, ref = tracks
    result = calibrate_tracks_file(path, tmp_path, reference=ref)
    for name in ("transforms.json", "structural_points.ply", "trajectory.png", "calibration.json",
                 "sparse/0/cameras.bin", "sparse/0/images.bin", "sparse/0/points3D.bin"):
        assert (tmp_path / name).exists(), name
    from_json, from_colmap = read_cameras(tmp_path / "transforms.json"), read_cameras(tmp_path / "sparse/0")
    assert np.allclose(from_json.w2c, from_colmap.w2c, atol=1e-9)
    assert from_colmap.fx[0] == pytest.approx(result.focal_px)
    summary = json.loads((tmp_path / "calibration.json").read_text())
    assert summary["mode"] == "default" and len(summary["per_frame_reprojection_error_px"]) == 24
    assert summary["metrics_vs_reference"]["focal_relative_error"] < 0.02
    ply = (tmp_path / "structural_points.ply").read_text().splitlines()
    assert int(ply[2].split()[-1]) == int(result.point_valid.sum())
    import pycolmap

    model = pycolmap.Reconstruction(str(tmp_path / "sparse/0"))
    assert model.num_reg_images() == 24 and model.compute_mean_reprojection_error() < 1.0
    metrics = eval_main(EvalCamerasArgs(pred=tmp_path / "sparse/0", ref=tmp_path / "transforms.json"))
    assert metrics["ate"] < 1e-9


def test_paper_mode_runs_and_loss_decreases(tracks, tmp_path):
    path, _, ref = tracks
    config = CalibrationConfig(mode="paper", paper=PaperConfig(iterations=300, log_every=50))
    result = calibrate_tracks_file(path, tmp_path, config, reference=ref)
    summary = json.loads((tmp_path / "calibration.json").read_text())
    losses = [h["loss"] for h in summary["loss_history"]]
    assert losses[-1] < 0.5 * losses[0]
    assert summary["mode"] == "paper" and np.isfinite(result.focal_px)
    assert read_cameras(tmp_path / "transforms.json").w2c.shape == (24, 4, 4)


def test_eval_cameras_rejects_missing_files(tmp_path):
    from sc4dgs_ns.errors import InputError

    with pytest.raises(InputError, match="--pred"):
        eval_main(EvalCamerasArgs(pred=tmp_path / "nope.json", ref=tmp_path / "nope.json"))


def test_malformed_tracks_raise_input_error(tmp_path):
    from sc4dgs_ns.errors import InputError

    path = save_npz_atomic(tmp_path / "tracks.npz", points_2d=np.zeros((3, 4, 2)))
    with pytest.raises(InputError, match="point_ids"):
        calibrate_tracks_file(path, tmp_path / "out")
    path = save_npz_atomic(tmp_path / "tracks.npz", points_2d=np.zeros((3, 4, 2)), point_ids=np.zeros((3, 5)),
                           num_points=1, image_size=np.array([320, 240]), frame_names=np.array(["a", "b", "c"]),
                           times=np.zeros(3), config_json=np.asarray("{}"))
    with pytest.raises(InputError, match="points_2d must be"):
        calibrate_tracks_file(path, tmp_path / "out")


def test_calibration_json_lists_the_models_tried(tracks, tmp_path):
    path, _, ref = tracks
    calibrate_tracks_file(path, tmp_path, reference=ref)
    selection = json.loads((tmp_path / "calibration.json").read_text())["model_selection"]
    assert selection["requested"] == "auto" and selection["chosen"] == "translating"
    assert {m["model"] for m in selection["models"]} == {"static", "rotation", "translating"}
    for m in selection["models"]:
        assert {"score", "cost", "focal_px", "inlier_share"} <= set(m)
