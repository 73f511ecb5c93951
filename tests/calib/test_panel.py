"""Randomised acceptance panel (issue 9): scenes drawn from seeds over the presets, layouts, sizes (96-960 px),
focal lengths (0.5-1.5 x width) and frame counts; each is calibrated without ground truth and must reach its motion
class and the class's targets. Most scenes use tracks projected from the ground-truth geometry (noise + outliers);
two are rendered and go through SPE. The slow orbit's 16 degrees fix the focal to 1 % only with many pixels and
frames, so there the focal must be within 1.25 x the error of the tracks' own least-squares optimum. The track noise, 0.05 px per axis, is about what SPE reaches on the generator's
renders (0.04 px rms inlier error at 320x240)."""

from __future__ import annotations

import numpy as np
import pytest

from sc4dgs_ns.calib.config import CalibrationConfig, SolverConfig
from sc4dgs_ns.calib.initialise import tracks_to_observations
from sc4dgs_ns.calib.optimise import BundleOptions, Reconstruction, bundle_adjust
from sc4dgs_ns.calib.pipeline import calibrate_scene
from sc4dgs_ns.calib.solve import solve
from sc4dgs_ns.synth.config import SynthConfig
from sc4dgs_ns.synth.generate import generate_scene
from sc4dgs_ns.synth.ground_truth import load_ground_truth

from panel import PanelScene, failures, panel, score
from synthetic_tracks import scene_tracks

TRACK_SCENES = panel(range(100, 113), max_frames=40)


def _registered(result, obs) -> np.ndarray:
    """Frames with a finite pose and at least 6 inlier observations [N] bool."""
    count = np.bincount(obs.frame[result.obs_inlier], minlength=obs.num_frames)
    return np.isfinite(result.w2c).all((1, 2)) & (count >= 6)


def _optimum_focal_error(st, obs, result) -> float:
    """Focal error of the least-squares optimum of the tracks the calibration kept, reached from the ground truth:
    what the data fix the focal to."""
    keep = result.obs_inlier & result.point_valid[obs.point]
    gt = Reconstruction(st.w2c[:, :3, :3].copy(), st.w2c[:, :3, 3].copy(), st.points_3d.copy(), st.focal_px, 0.0,
                        st.width / 2, st.height / 2)
    optimum, _ = bundle_adjust(gt, obs.subset(keep), BundleOptions(loss="l2", max_iterations=200, rel_tol=1e-12))
    return abs(optimum.focal_px - st.focal_px) / st.focal_px


@pytest.mark.parametrize("scene", TRACK_SCENES, ids=[s.name for s in TRACK_SCENES])
def test_panel_scene_from_tracks(scene: PanelScene):
    c = scene.config
    n = c.resolved_num_frames()
    span = (n, n) if c.preset == "rig" else (8, 30)
    per_frame = 100 if n < 60 else 60  # about the same number of observations for the slow orbit
    st = scene_tracks(c, per_frame=per_frame, noise_px=0.05, outlier_fraction=0.01, span=span, seed=c.seed)
    obs = tracks_to_observations(st.points_2d, st.point_ids, st.num_points)
    result = solve(obs, st.width, st.height, SolverConfig())
    m = score(result.w2c, result.focal_px, st.w2c, st.focal_px, st.width, st.height)
    bound = _optimum_focal_error(st, obs, result) if c.preset == "slow_orbit" else None
    assert not failures(result.motion, scene, m, _registered(result, obs), bound), result.message
    assert {f["model"] for f in result.models} >= ({"static", "rotation"} if scene.motion == "static"
                                                     else {"static", "rotation", "translating"})


@pytest.mark.slow
@pytest.mark.parametrize("preset,layout,texture,motion,width", [("orbit", "box_room", "patches", "translating", 96),
                                                                ("pan", "box_room", "bricks", "rotation", 320)])
def test_panel_rendered_small_scene(tmp_path, preset, layout, texture, motion, width):
    """The issue's small box room (96x72, 24 frames), rendered and through SPE: the orbit (once called a static
    camera, ATE 31 %) must be found translating with every frame registered, and a tripod pan (320x240) must stay a
    rotation and meet the rotation targets.

    At 96x72 the tracks are noisier than the panel's projected ones, so the translating bounds are twice the panel's
    targets (measured: focal 0.70 %, ATE 0.26 % with SPE's pixel sizes shrunk to the frame width and its corner fill;
    1.42 %, 0.76 % with neither)."""
    config = SynthConfig(preset=preset, layout=layout, texture=texture, width=width, height=width * 3 // 4, num_frames=24,
                         supersample=2 if width < 200 else 1, seed=7)
    scene = generate_scene(config, tmp_path / "scene", show_progress=False)
    result = calibrate_scene(scene, tmp_path / "out", CalibrationConfig(), progress=False)
    gt = load_ground_truth(scene)
    m = score(result.cameras.w2c, result.focal_px, gt.w2c, gt.focal_px, width, width * 3 // 4)
    assert result.motion == motion, result.message
    assert (result.per_frame_error_px > 0).all()  # every frame keeps inlier observations
    if motion == "translating":
        assert m.focal_relative_error < 0.02 and m.ate_relative < 0.01, result.message
    else:
        assert m.focal_relative_error < 0.02 and m.rotation_error_deg_median < 0.3, result.message


def test_a_small_distant_orbit_is_found_translating(tmp_path):
    """A 160x120 orbit before a distant background (varied seed 43 of the mask panel; given masks, 2 movers): its
    best-scoring translating fit explains 88 noise sigmas of parallax. The earlier 100-sigma floor turned it down
    and the rotation model was kept (ATE 16.1 %, focal 0.03 %); it is the right model (measured: ATE 2.05 %, focal
    1.0 %, rotation error 0.31 deg)."""
    config = SynthConfig(preset="orbit", layout="distant", texture="patches", width=160, height=120, num_frames=30,
                         focal_px=99.8, noise_std=2.0, num_objects=2, supersample=2, seed=43)
    scene = generate_scene(config, tmp_path / "scene", show_progress=False)
    result = calibrate_scene(scene, tmp_path / "out", CalibrationConfig(masks="given"), progress=False)
    gt = load_ground_truth(scene)
    m = score(result.cameras.w2c, result.focal_px, gt.w2c, gt.focal_px, 160, 120)
    assert result.motion == "translating", result.message
    assert m.ate_relative < 0.04 and m.focal_relative_error < 0.02, (m, result.message)
