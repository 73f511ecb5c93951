"""Acceptance of the automatic motion masks (issue 10) on generated scenes, seed 7 (the estimator was tuned on
seeds 0-2 and 7): mask IoU against the generator's masks, and the calibration with estimated masks against the one
with the given masks."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest

from geometry_fixtures import FOCAL, HEIGHT, WIDTH, hand_held_pan, planes_video, project, tracks as geometry_tracks
from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
from sc4dgs_ns.calib.pipeline import calibrate_scene
from sc4dgs_ns.calib.solve import SolveResult
from sc4dgs_ns.frames import load_frames
from sc4dgs_ns.masks.config import MaskEstimatorConfig
from sc4dgs_ns.masks.estimate import (calibrate_without, check_with_confident_tracks, dense_masks, drop_tracks,
                                      estimate_masks, misfit_shares, rotation_max_inverse_depths,
                                      static_range_points)
from sc4dgs_ns.masks.output import mask_iou
from sc4dgs_ns.masks.tracks import epipolar_scores, reprojection_scores
from sc4dgs_ns.synth.config import SynthConfig
from sc4dgs_ns.synth.generate import generate_scene
from sc4dgs_ns.synth.ground_truth import load_ground_truth

SEED = 7


def _scene(tmp_path_factory, preset: str, layout: str):
    config = SynthConfig(preset=preset, layout=layout, width=240, height=180, num_frames=30, supersample=1,
                         seed=SEED)
    return generate_scene(config, tmp_path_factory.mktemp(f"{preset}-{layout}") / "scene", show_progress=False)


@pytest.mark.parametrize("preset, layout, measured", [
    ("orbit", "room", 0.992), ("rotate", "room", 0.991), ("orbit", "box_room", 0.995), ("orbit", "facade", 0.987),
    ("orbit", "distant", 0.974),
])
def test_estimated_masks_match_the_generator(tmp_path_factory, preset, layout, measured):
    """IoU >= 0.7 (the acceptance) over all pixels; measured values in the parameters (seed 7 is one of the tuning
    seeds; the held-out seeds are in bench/RESULTS.md)."""
    scene = _scene(tmp_path_factory, preset, layout)
    frames = load_frames(scene, cache_dir=scene.parent / "out")
    estimated = estimate_masks(frames, CalibrationConfig())
    assert estimated.masks.shape == frames.masks.shape and estimated.masks.dtype == bool
    assert mask_iou(estimated.masks, frames.masks) >= 0.7
    assert estimated.stats["moving_tracks"] > 0 and len(estimated.stats["rounds"]) >= 1


def test_drop_tracks_renumbers_compactly():
    ids = np.array([[0, 1, 2, -1], [2, 1, -1, -1]], np.int32)
    xy = np.arange(16, dtype=np.float32).reshape(2, 4, 2)
    out, kept = drop_tracks({"point_ids": ids, "points_2d": xy, "num_points": 3},
                            np.array([False, True, False]))
    assert out["num_points"] == 2 and kept.tolist() == [0, 2]
    assert out["point_ids"].tolist() == [[0, -1, 1, -1], [1, -1, -1, -1]]
    assert (out["points_2d"][0, 1] == -1).all() and (out["points_2d"][0, 2] == xy[0, 2]).all()


def test_only_the_intermediate_calibrations_try_extra_starts(monkeypatch):
    """calibrate_without hands the solver the estimator's extra starts and share margin; the user's solver settings
    (those of the final calibration, 0 extra starts by default) are left as they are."""
    import sc4dgs_ns.calib.pipeline as pipeline_module

    seen = {}

    def fake_solve(tracks, config, source=""):
        seen["solver"] = config.solver
        raise pipeline_module.InputError("stop here")

    monkeypatch.setattr(pipeline_module, "solve_tracks", fake_solve)
    tracks = {"point_ids": np.zeros((3, 1), np.int32), "points_2d": np.zeros((3, 1, 2), np.float32), "num_points": 1}
    config = CalibrationConfig(masks_estimator=MaskEstimatorConfig(intermediate_extra_starts=4,
                                                                   intermediate_share_margin=0.1))
    with pytest.raises(pipeline_module.InputError, match="stop here"):
        calibrate_without(tracks, np.zeros(1, bool), config)
    assert (seen["solver"].extra_translating_starts, seen["solver"].extra_start_share_margin) == (4, 0.1)
    assert config.solver.extra_translating_starts == 0 and CalibrationConfig().solver.extra_translating_starts == 0
    assert MaskEstimatorConfig().intermediate_extra_starts == 6


def test_a_static_scene_gets_no_masks(tmp_path):
    """No moving object: almost nothing is flagged (the masks must not eat a static scene)."""
    config = SynthConfig(preset="orbit", width=160, height=120, num_frames=16, supersample=1, num_objects=0,
                         seed=SEED)
    frames = load_frames(generate_scene(config, tmp_path / "scene", show_progress=False), cache_dir=tmp_path / "o")
    assert estimate_masks(frames, CalibrationConfig()).masks.mean() < 0.005


def _planes_tracks(video: dict, num_far: int = 120, num_slab: int = 6, num_mover: int = 6, seed: int = 1):
    """Tracks of :func:`planes_video` seen in every frame (far wall points, then the slab's, then the mover's), the
    flags the flagging stage would give them (the slab's and the mover's flagged, as a near structure's few tracks
    are before a far background) and a calibration of the far points with the true cameras."""
    rng = np.random.default_rng(seed)
    n, K = len(video["w2c"]), video["K"]
    far = np.concatenate([rng.uniform(-8, 8, (num_far, 2)), np.full((num_far, 1), video["background_depth"])], 1)
    slab = np.concatenate([rng.uniform(*video["slab"], (num_slab, 2)), np.full((num_slab, 1), video["near_depth"])], 1)
    mover = np.concatenate([rng.uniform([0.3, -1.1], [1.1, -0.3], (num_mover, 2)),
                            np.full((num_mover, 1), video["mover_depth"])], 1)
    X = np.concatenate([np.broadcast_to(np.concatenate([far, slab]), (n, num_far + num_slab, 3)),
                        mover[None] + video["mover_shift"][:, None]], 1)  # [N, P, 3] world
    cam = np.einsum("nij,npj->npi", video["w2c"][:, :3, :3], X) + video["w2c"][:, None, :3, 3]
    uv = (cam[..., :2] / cam[..., 2:] * K[0, 0] + K[:2, 2]).astype(np.float32)  # [N, P, 2]
    num = X.shape[1]
    tracks = {"point_ids": np.broadcast_to(np.arange(num), (n, num)).astype(np.int32).copy(), "points_2d": uv,
              "num_points": num}
    moving = np.arange(num) >= num_far
    result = SolveResult(w2c=video["w2c"], focal_px=K[0, 0], k1=0.0, cx=K[0, 2], cy=K[1, 2], points=far,
                         point_valid=np.ones(num_far, bool), obs_error_px=np.zeros(0), obs_inlier=np.zeros(0, bool),
                         motion="translating", message="", timings_s={})
    return tracks, moving, result, np.arange(num_far)


def test_a_near_structure_whose_tracks_are_all_flagged_is_not_marked_moving():
    """A near slab before a far wall, all of whose tracks are flagged: the static depth range of the unflagged
    points alone ends far behind it and the dense stage marks it all as moving; its tracks triangulate
    consistently, so they extend the range (the mover's do not) and the slab stays static, while the square
    moving across the epipolar lines is still found."""
    video = planes_video()
    tracks, moving, result, kept = _planes_tracks(video)
    _, counted = static_range_points(tracks, moving, result, kept, 0.5, MaskEstimatorConfig())
    assert counted == 6  # the slab's tracks, none of the mover's
    slab, mover = video["slab_masks"], video["mover_masks"]
    old, _, _ = dense_masks(video["rgb"], tracks, moving, result, kept,
                         MaskEstimatorConfig(range_track_error_factor=0.0), 0.5)
    assert (old & slab).sum() > 0.9 * slab.sum()  # measured 0.958 with the tracks of seeds 0-3 (beb4a22)
    new, stats, _ = dense_masks(video["rgb"], tracks, moving, result, kept, MaskEstimatorConfig(), 0.5)
    assert stats["range_flagged_tracks"] == 6
    assert (new & slab).sum() < 0.02 * slab.sum()  # measured 0
    assert (new & mover).sum() / (new | mover).sum() >= 0.5  # measured 0.867 (seeds 0-3, beb4a22)


def _planes_with_static_slab(num_far: int = 120, num_slab: int = 20):
    """:func:`_planes_tracks` with the slab's tracks static and calibrated too (only the mover's flagged)."""
    video = planes_video()
    tracks, _, result, _ = _planes_tracks(video, num_far=num_far, num_slab=num_slab)
    rng = np.random.default_rng(1)  # the points _planes_tracks drew
    far = np.concatenate([rng.uniform(-8, 8, (num_far, 2)), np.full((num_far, 1), video["background_depth"])], 1)
    slab = np.concatenate([rng.uniform(*video["slab"], (num_slab, 2)), np.full((num_slab, 1), video["near_depth"])],
                          1)
    static = num_far + num_slab
    result = replace(result, points=np.concatenate([far, slab]), point_valid=np.ones(static, bool))
    return video, tracks, np.arange(tracks["num_points"]) >= static, result, np.arange(static)


def test_a_frame_whose_pose_misses_its_near_points_is_misfit_and_its_mask_comes_from_its_neighbours():
    """Frame 4's camera moved 0.3 (the slab 3 away shifts 8 px, the wall 40 away 0.6 px): 20 of its 140 static
    sightings miss by more than 1.5 px (0 on the other frames and with the true cameras). The dense stage then
    neither judges frame 4 nor compares with it, and still finds the mover there from the neighbouring frames'
    masks, also without holding (IoU 0.879 both, measured at beb4a22)."""
    video, tracks, moving, result, kept = _planes_with_static_slab()
    assert np.array_equal(misfit_shares(tracks, kept, result, 1.5), np.zeros(len(result.w2c)))
    w2c = result.w2c.copy()
    w2c[4, 1, 3] += 0.3
    shifted = replace(result, w2c=w2c)
    shares = misfit_shares(tracks, kept, shifted, 1.5)
    assert shares[4] == pytest.approx(20 / 140) and np.all(np.delete(shares, 4) == 0)
    masks, stats, _ = dense_masks(video["rgb"], tracks, moving, shifted, kept, MaskEstimatorConfig(), 0.5)
    assert stats["misfit_frames"] == 1
    mover = video["mover_masks"][4]
    assert (masks[4] & mover).sum() / (masks[4] | mover).sum() >= 0.7
    unheld, _, _ = dense_masks(video["rgb"], tracks, moving, shifted, kept, MaskEstimatorConfig(hold_frames=0), 0.5)
    assert (unheld[4] & mover).sum() / (unheld[4] | mover).sum() >= 0.7  # carried from its neighbours alone
    _, off, _ = dense_masks(video["rgb"], tracks, moving, shifted, kept, MaskEstimatorConfig(max_misfit_fraction=1.0),
                         0.5)
    assert off["misfit_frames"] == 0


def test_a_rotation_calibrations_static_range_follows_its_tracks_parallax():
    """A hand-held pan (4 cm sway) over static points 2-8 m ahead, one short track (2 views, 0.3 px noise) and one
    flagged track 0.2 m ahead: the range is rotation_parallax_factor / 2 m (the nearest long static track), not
    set by the short or the flagged one; with no sway there is no range."""
    from types import SimpleNamespace

    rng = np.random.default_rng(1)
    w2c = hand_held_pan()
    n, num = len(w2c), 42
    depth = np.concatenate([[2.0], rng.uniform(2.5, 8.0, num - 3), [4.0, 0.2]])
    X = np.stack([rng.uniform(-0.1, 0.1, num) * depth, rng.uniform(-0.1, 0.1, num) * depth, depth], 1)
    ids = np.broadcast_to(np.arange(num), (n, num)).astype(np.int32).copy()
    ids[2:, num - 2] = -1  # the short track
    settings = MaskEstimatorConfig()
    moving = np.arange(num) == num - 1
    for sway, expected in ((0.04, settings.rotation_parallax_factor / 2.0), (0.0, 0.0)):
        cams = hand_held_pan(sway_m=sway)
        uv, _ = project(cams, np.broadcast_to(X, (n, num, 3)))
        uv[1, num - 2] += 0.3
        tracks = {"point_ids": ids, "points_2d": uv.astype(np.float32), "num_points": num}
        result = SimpleNamespace(motion="rotation", w2c=cams, focal_px=FOCAL, cx=WIDTH / 2, cy=HEIGHT / 2)
        rho_max = rotation_max_inverse_depths(tracks, moving, result, settings)
        assert rho_max.shape == (n,) and np.allclose(rho_max, expected, rtol=0.15, atol=1e-9), rho_max[0]


def test_dense_masks_take_the_parallax_range_and_no_track_seeds_under_a_rotation_calibration(monkeypatch):
    """dense_masks hands the dense stage the parallax range (rotation_max_inverse_depths) and no track seeds (the
    parallax of near static structure flags its tracks) when the calibration is rotation-dominant, and the
    calibrated points' range and the configured seeds otherwise."""
    from types import SimpleNamespace

    import sc4dgs_ns.masks.estimate as estimate_module

    rng = np.random.default_rng(2)
    w2c = hand_held_pan()
    n, num = len(w2c), 30
    depth = rng.uniform(2.0, 8.0, num)
    X = np.stack([rng.uniform(-0.1, 0.1, num) * depth, rng.uniform(-0.1, 0.1, num) * depth, depth], 1)
    uv, _ = project(w2c, np.broadcast_to(X, (n, num, 3)))
    tracks = {"point_ids": np.broadcast_to(np.arange(num), (n, num)).astype(np.int32).copy(),
              "points_2d": uv.astype(np.float32), "num_points": num}
    seen = {}

    def fake_densify(rgb, w2c, K, max_inverse_depth, moving_xy, config, progress=None, misfit=None):
        seen["rho"], seen["track_seeds"] = max_inverse_depth, config.track_seeds
        return np.zeros(rgb.shape[:3], bool), {}, np.zeros(rgb.shape[:3], bool)

    monkeypatch.setattr(estimate_module, "densify_masks", fake_densify)
    rgb = np.zeros((n, 8, 8, 3), np.uint8)
    moving, kept, settings = np.zeros(num, bool), np.arange(num), MaskEstimatorConfig()
    model_points = X * 0.05  # a rotation model's points: depths not measured
    for motion in ("rotation", "translating"):
        result = SimpleNamespace(motion=motion, w2c=w2c, focal_px=FOCAL, cx=WIDTH / 2, cy=HEIGHT / 2,
                                 points=model_points, point_valid=np.ones(num, bool))
        dense_masks(rgb, tracks, moving, result, kept, settings, 0.5)
        expected = (rotation_max_inverse_depths(tracks, moving, result, settings) if motion == "rotation"
                    else estimate_module.max_inverse_depths(w2c, model_points, settings.max_inverse_depth_factor))
        assert np.allclose(seen["rho"], expected)
        assert seen["track_seeds"] == (motion == "translating")
    dense_masks(rgb, tracks, moving, result, kept, replace(settings, track_seeds=False), 0.5)
    assert not seen["track_seeds"]  # a translating calibration passes the setting on as configured
    assert seen["rho"].max() > 5 * rotation_max_inverse_depths(tracks, moving, result, settings).max()


def test_a_first_calibration_bent_by_the_less_confident_tracks_is_replaced():
    """s28 orbit facade: the moving sphere's tracks pass the two-view screening (a homography explains the wall)
    and bend the first calibration to a focal of 133 px (192 px true); the one on the confident half explains
    those tracks 4.8x better and replaces it. Here: cameras with a focal 15 % off stand for the bent calibration."""
    ids, uv, moving, w2c = geometry_tracks(num_frames=12)
    num = ids.shape[1]
    track_arrays = {"point_ids": ids, "points_2d": uv, "num_points": num, "image_size": np.array([WIDTH, HEIGHT])}
    two_view = epipolar_scores(ids, uv, num, 3)
    config = CalibrationConfig()
    unflagged = np.zeros(num, bool)
    bent_result = SolveResult(w2c=w2c, focal_px=0.85 * FOCAL, k1=0.0, cx=WIDTH / 2, cy=HEIGHT / 2,
                              points=np.zeros((num, 3)), point_valid=np.ones(num, bool), obs_error_px=np.zeros(0),
                              obs_inlier=np.zeros(0, bool), motion="translating", message="", timings_s={})
    bent = (bent_result, np.arange(num), reprojection_scores(ids, uv, num, w2c, 0.85 * FOCAL, WIDTH / 2, HEIGHT / 2))
    chosen, stats = check_with_confident_tracks(track_arrays, unflagged, two_view, bent, config)
    assert stats["confident_calibration"] == "used" and stats["confident_error_ratio"] > 2
    assert chosen[0].focal_px == pytest.approx(FOCAL, rel=0.01)
    assert not (chosen[1] >= num - moving.sum()).any()  # the confident half holds none of the moving tracks
    good = calibrate_without(track_arrays, moving, config)
    chosen, stats = check_with_confident_tracks(track_arrays, unflagged, two_view, good, config)
    assert stats["confident_calibration"] == "agrees" and chosen is good
    _, stats = check_with_confident_tracks(track_arrays, unflagged, two_view, good,
                                           replace(config, masks_estimator=MaskEstimatorConfig(confident_quantile=0)))
    assert stats == {}


def test_a_calibration_round_that_explains_the_common_tracks_worse_is_not_kept(monkeypatch):
    """v48 room-cross: the first calibration had focal 282.4 px (285 true); the round without its flagged tracks
    fell to 196.3 px, explaining the tracks both used 1.76x worse, and masked 43 % of each frame instead of 14 %.
    Here the second calibration has the true cameras and a focal 30 % off: it is not kept, the first calibration
    and its flags stand; with the check off (round_error_ratio inf) it is."""
    import sc4dgs_ns.masks.estimate as estimate_module

    ids, uv, moving, w2c = geometry_tracks(num_frames=12)
    num = ids.shape[1]
    track_arrays = {"point_ids": ids, "points_2d": uv, "num_points": num}
    focals = []

    def fake_calibrate(tracks, drop, config):  # the true cameras, the focal of the call's turn
        focal = FOCAL if not focals else 0.7 * FOCAL
        focals.append(focal)
        result = SolveResult(w2c=w2c, focal_px=focal, k1=0.0, cx=WIDTH / 2, cy=HEIGHT / 2,
                             points=np.zeros((int((~drop).sum()), 3)), point_valid=np.ones(int((~drop).sum()), bool),
                             obs_error_px=np.zeros(0), obs_inlier=np.zeros(0, bool), motion="translating",
                             message="", timings_s={})
        return result, np.flatnonzero(~drop), reprojection_scores(ids, uv, num, w2c, focal, WIDTH / 2, HEIGHT / 2)

    monkeypatch.setattr(estimate_module, "calibrate_without", fake_calibrate)
    monkeypatch.setattr(estimate_module, "epipolar_scores", lambda *args: np.zeros(num))  # nothing flagged there
    settings = MaskEstimatorConfig(confident_quantile=0)
    flagged, result, _, stats = estimate_module.flag_moving_tracks(
        track_arrays, CalibrationConfig(masks_estimator=settings))
    assert focals == [FOCAL, 0.7 * FOCAL]
    assert stats["rounds"][0]["next_rejected"] and stats["rounds"][0]["next_error_ratio"] > 2
    assert result.focal_px == FOCAL and len(stats["rounds"]) == 1
    assert not (flagged & ~moving).any() and flagged[moving].sum() >= 14  # the first's flags (measured 14 of 15)
    focals.clear()
    _, result, _, stats = estimate_module.flag_moving_tracks(
        track_arrays, CalibrationConfig(masks_estimator=replace(settings, round_error_ratio=float("inf"))))
    assert result.focal_px == 0.7 * FOCAL and "next_rejected" not in stats["rounds"][0]


SLACK = {"focal": 0.005, "ate": 0.0025, "rotation_deg": 0.15}
"""Half the acceptance targets of tests/calib/panel.py (focal 1 %, ATE 0.5 %, rotation 0.3 deg): errors of the
given-mask calibration are often 0.01 % or less, where a ratio means nothing (measured with the denser SPE of
issue 9: orbit box_room, seed 7, focal 0.30 % with estimated masks against 0.003 % with the given ones)."""


@pytest.mark.slow
@pytest.mark.parametrize("preset, layout", [
    ("orbit", "room"),
    ("rotate", "room"),
    ("orbit", "box_room"), ("orbit", "facade"), ("orbit", "distant")])
def test_calibration_with_estimated_masks_is_as_good(tmp_path_factory, preset, layout):
    """Error with estimated masks <= 1.5 x the error with the given masks (+ :data:`SLACK`)."""
    scene = _scene(tmp_path_factory, preset, layout)
    gt = load_ground_truth(scene).cameras
    given = calibrate_scene(scene, scene.parent / "given", CalibrationConfig(masks="given"), progress=False)
    hidden = scene.parent / "hidden"
    shutil.copytree(scene / "images", hidden / "images")
    estimated = calibrate_scene(hidden, None, CalibrationConfig(), progress=False)
    assert estimated.motion == given.motion
    m_given = camera_metrics(read_cameras(given.transforms_path), gt)
    m_est = camera_metrics(read_cameras(estimated.transforms_path), gt)
    assert m_est.focal_relative_error <= 1.5 * m_given.focal_relative_error + SLACK["focal"]
    assert m_est.rotation_error_deg_median <= 1.5 * m_given.rotation_error_deg_median + SLACK["rotation_deg"]
    if given.motion == "translating":
        assert m_est.ate_relative <= 1.5 * m_given.ate_relative + SLACK["ate"]

