"""Default-mode self-calibration on synthetic tracks with known cameras (fast, no images)."""

from __future__ import annotations

import numpy as np
import pytest

from sc4dgs_ns.calib.export import camera_set
from sc4dgs_ns.calib.initialise import tracks_to_observations
from sc4dgs_ns.calib.metrics import align_cameras, camera_metrics, rotation_angle_deg
from sc4dgs_ns.calib.config import SolverConfig
from sc4dgs_ns.calib.solve import solve, solve_sparse_frames
from sc4dgs_ns.errors import InputError

from synthetic_tracks import make_tracks


def _run(kind: str, num_frames: int = 40):
    st = make_tracks(kind, num_frames, seed=1)
    obs = tracks_to_observations(st.points_2d, st.point_ids, st.num_points)
    result = solve(obs, st.width, st.height, SolverConfig())
    names = [f"{i}.png" for i in range(num_frames)]
    times = np.linspace(0, 1, num_frames)
    pred = camera_set(result.w2c, result.focal_px, result.cx, result.cy, st.width, st.height, names, times)
    ref = camera_set(st.w2c, st.focal_px, st.width / 2, st.height / 2, st.width, st.height, names, times)
    return result, camera_metrics(pred, ref)


def test_orbit_tracks_recover_focal_and_trajectory():
    result, m = _run("orbit")
    assert result.motion == "translating"
    assert m.focal_relative_error < 0.01
    assert m.ate_relative < 0.005
    assert m.rpe_rotation_deg_median < 0.1
    assert result.obs_error_px[result.obs_inlier].mean() < 0.5
    assert np.isfinite(result.points).all() and result.point_valid.mean() > 0.8


def test_rotation_tracks_use_rotation_model():
    result, m = _run("rotate")
    assert result.motion == "rotation"
    assert m.focal_relative_error < 0.02
    assert m.rotation_error_deg_median < 0.3


def test_static_tracks_report_static_camera_without_nan():
    result, _ = _run("static", 20)
    assert result.motion == "static" and "static camera" in result.message
    assert np.isfinite(result.w2c).all() and np.isfinite(result.points).all() and np.isfinite(result.focal_px)


def test_frames_without_tracks_raise_input_error_naming_them():
    st = make_tracks("orbit", 20)
    points_2d, point_ids = st.points_2d.copy(), st.point_ids.copy()
    point_ids[[3, 7]] = -1
    names = [f"frame_{i:03d}" for i in range(20)]
    with pytest.raises(InputError, match="frame_003, frame_007"):
        tracks_to_observations(points_2d, point_ids, st.num_points, names)


def test_long_video_keyframe_strategy_registers_every_frame():
    st = make_tracks("orbit", 60, span=(15, 40), seed=5)
    obs = tracks_to_observations(st.points_2d, st.point_ids, st.num_points)
    result = solve(obs, st.width, st.height, SolverConfig(max_keyframes=20))
    assert "20 keyframes of 60" in result.message
    assert {f["model"] for f in result.models} == {"static", "rotation", "translating"}  # the keyframes' fits
    names, times = [f"{i}.png" for i in range(60)], np.linspace(0, 1, 60)
    pred = camera_set(result.w2c, result.focal_px, result.cx, result.cy, st.width, st.height, names, times)
    ref = camera_set(st.w2c, st.focal_px, st.width / 2, st.height / 2, st.width, st.height, names, times)
    m = camera_metrics(pred, ref)
    assert m.focal_relative_error < 0.01 and m.ate_relative < 0.005 and m.rpe_rotation_deg_median < 0.1


def test_every_model_is_scored_and_a_model_can_be_forced():
    st = make_tracks("orbit", 24, seed=6)
    obs = tracks_to_observations(st.points_2d, st.point_ids, st.num_points)
    auto = solve(obs, st.width, st.height, SolverConfig())
    scores = {}
    for f in auto.models:
        scores.setdefault(f["model"], f["score"])
        assert 0 < f["inlier_share"] <= 1 and np.isfinite(f["focal_px"]) and f["num_params"] > 0
    assert set(scores) == {"static", "rotation", "translating"}
    assert auto.motion == "translating" and scores["translating"] < min(scores["rotation"], scores["static"])
    chosen = [f for f in auto.models if f["model"] == "translating" and f["init"] in auto.message]
    assert chosen and all(f["completed"] for f in chosen)  # the winner had its full adjustment, not only screening
    inits = [f["init"] for f in auto.models]
    assert any("solved again linearly" in i for i in inits)  # SolverConfig.linear_restart
    without = solve(obs, st.width, st.height, SolverConfig(linear_restart=False))
    assert not any("solved again linearly" in f["init"] for f in without.models)
    forced = solve(obs, st.width, st.height, SolverConfig(motion="rotation"))
    assert forced.motion == "rotation" and {f["model"] for f in forced.models} == {"rotation"}
    assert "forced" in forced.message
    with pytest.raises(InputError, match="--config.solver.motion"):
        solve(obs, st.width, st.height, SolverConfig(motion="dolly"))


def test_model_score_counts_parameters_and_caps_outliers():
    from sc4dgs_ns.calib.solve import ModelFit, num_model_params, score_fits

    err = np.full(1000, 0.5)
    err[:10] = 100.0  # outliers cost the cap, not their size
    fits = [ModelFit(name, "", None, np.ones(50, bool), np.ones(1000, bool), err.copy(), 0.0, 1.0, 1.0,
                     num_model_params(name, 10, 50)) for name in ("static", "translating")]
    score_fits(fits, outlier_sigmas=3.0)
    assert fits[0].residual_term == pytest.approx(fits[1].residual_term)
    assert fits[1].score - fits[0].score == pytest.approx(np.log(2000) * (fits[1].num_params - fits[0].num_params))
    assert fits[0].residual_term == pytest.approx(990 * 2 * np.log(2) + 10 * 9.0)  # sigma^2 = median e^2 / 2 ln 2


def test_a_near_tie_goes_to_the_simpler_model():
    from sc4dgs_ns.calib.solve import ModelFit, choose_fit

    def fit(name, score):
        return ModelFit(name, "", None, np.ones(1, bool), np.ones(1, bool), np.zeros(1), 0.0, 1.0, 1.0, 1, score=score)

    rotation, translating = fit("rotation", 10_150.0), fit("translating", 10_000.0)  # 1.5 % apart
    assert choose_fit([translating, rotation], 0.02, 0.05) is rotation
    assert choose_fit([translating, rotation], 0.01, 0.05) is translating
    assert choose_fit([rotation, translating, fit("static", 10_100.0)], 0.02, 0.05).name == "static"
    assert choose_fit([fit("translating", 9_990.0), translating, fit("rotation", 10_500.0)], 0.02, 0.05).score == 9_990.0


def test_a_better_scoring_translating_fit_just_under_the_parallax_floor_is_reported():
    """A translating fit that scored lower than the rotation (12821 against 12980, as once measured on s43 orbit
    distant 160 px) but explained only 90 % of the parallax floor (4.77 px against 80 sigmas of 0.0662 px = 5.30 px)
    is turned down, and the warning says so; one that scored higher, reached the floor, lost frames or was under
    85 % of it is not reported, nor is anything when the model was forced or the warning is off. A hand-held
    rotation's translating fit also scores lower, with 77 % of the floor's parallax: under the 85 % the warning
    starts at."""
    from sc4dgs_ns.calib.solve import ModelFit, parallax_floor_warning

    def fit(name, score, parallax=0.0, frames=30):
        return ModelFit(name, "", None, np.ones(1, bool), np.ones(1, bool), np.zeros(1), 0.0, 1.0, 1.0, 1,
                        score=score, parallax_px=parallax, frames_explained=frames)

    config, var = SolverConfig(), 0.0662 ** 2
    floor = config.min_parallax_sigmas * 0.0662
    assert abs(floor - 5.296) < 1e-9 and config.parallax_warning_fraction == 0.85  # the defaults written for

    def warning(fits, best, cfg=config, variance=var):
        return parallax_floor_warning(fits, best, variance, cfg, num_frames=30)

    rotation, weak = fit("rotation", 12_980.0), fit("translating", 12_821.0, parallax=4.77)
    message = warning([rotation, weak, fit("translating", 13_767.0, 10.06)], rotation)
    assert "12821 vs 12980" in message and "4.77 px, is 90 %" in message and "(5.30 px)" in message
    assert "--config.solver.motion translating" in message
    assert warning([rotation, fit("translating", 13_000.0, 4.77)], rotation) == ""  # scored higher
    assert warning([rotation, fit("translating", 12_821.0, 5.82)], rotation) == ""  # eligible: over the floor
    assert warning([rotation, fit("translating", 12_821.0, 4.77, frames=28)], rotation) == ""  # lost 2 frames
    assert warning([rotation, weak], rotation, SolverConfig(motion="rotation")) == ""  # forced
    assert warning([rotation, weak], rotation, SolverConfig(parallax_warning_fraction=1.0)) == ""  # off
    assert warning([weak, rotation], fit("translating", 12_500.0, 9.0)) == ""  # translating chosen
    assert warning([rotation, fit("translating", 12_821.0, 0.86 * floor)], rotation) != ""  # just over 85 %
    assert warning([rotation, fit("translating", 12_821.0, 0.84 * floor)], rotation) == ""
    hand_held = fit("rotation", 29_530.0)  # s43 rotate room 320 px: 1.35 px of parallax against a 1.74 px floor
    assert warning([hand_held, fit("translating", 24_271.0, 1.35)], hand_held, variance=0.0218 ** 2) == ""


def test_a_near_tie_within_one_model_goes_to_the_fit_that_keeps_more_observations():
    """s27 orbit distant without masks: an incremental translating fit that called 14 % of the observations
    outliers beat, by 0.6 % of the score, one that kept 99.7 %, and the masks took the static scene for moving.
    A share a few points larger is no reason (s27 distant with estimated masks: 99.5 % against 99.2 %, and the
    lower score was the better focal)."""
    from sc4dgs_ns.calib.solve import ModelFit, choose_fit

    def fit(score, kept):
        inlier = np.arange(1000) < kept
        return ModelFit("translating", "", None, np.ones(1, bool), inlier, np.zeros(1000), 0.0, 1.0, 1.0, 1,
                        score=score)

    discarding, keeping = fit(18_047.0, 865), fit(18_238.0, 997)
    assert choose_fit([discarding, keeping], 0.02, 0.05) is keeping
    assert choose_fit([discarding, keeping], 0.005, 0.05) is discarding  # not a near tie
    assert choose_fit([discarding, keeping, fit(18_100.0, 970)], 0.02, 0.05).score == 18_100.0  # 2.7 % less kept
    assert choose_fit([discarding, keeping], 0.02, 0.2) is discarding  # 13 % more kept is not enough there


@pytest.mark.parametrize("kind", ["orbit", "rotate"])
def test_frames_with_few_points_are_registered_after_the_others(kind):
    """Frame 3 keeps 5 points (of its longest tracks) and frame 7 one: the clip is calibrated without them, frame 3 is then registered on
    its own points and frame 7 interpolated, and the warning names both (measured, noise 0.3 px: frame 3 within
    0.73 deg and 1.1 % of the extent by PnP on 5 points, frame 7 within 0.24 deg; the others about 0.2 deg)."""
    st = make_tracks(kind, 20, seed=2)
    point_ids = st.point_ids.copy()
    track_length = np.bincount(point_ids[point_ids >= 0], minlength=st.num_points)
    longest = np.argsort(-np.where(point_ids[3] >= 0, track_length[point_ids[3]], -1))
    point_ids[3, longest[5:]], point_ids[7, 1:] = -1, -1
    names = [f"frame_{i:03d}" for i in range(20)]
    obs = tracks_to_observations(st.points_2d, point_ids, st.num_points, names, min_points_per_frame=0)
    result = solve_sparse_frames(obs, st.width, st.height, SolverConfig(), 8, names)
    assert "frame_003, frame_007" in result.warning and "1 registered on their own points, 1 interpolated" in \
        result.warning
    aligned = align_cameras(np.linalg.inv(result.w2c), np.linalg.inv(st.w2c))[0]  # [N, 4, 4] c2w
    ref = np.linalg.inv(st.w2c)
    rotation_deg = rotation_angle_deg(np.swapaxes(aligned[:, :3, :3], 1, 2) @ ref[:, :3, :3])
    extent = np.ptp(ref[:, :3, 3], axis=0).max()
    position = np.linalg.norm(aligned[:, :3, 3] - ref[:, :3, 3], axis=1) / extent
    assert rotation_deg[3] < 1.0 and rotation_deg[7] < 1.0 and np.median(rotation_deg) < 0.3
    if kind == "orbit":
        assert position[3] < 0.02 and position[7] < 0.005


def test_most_frames_with_few_points_is_an_input_error():
    st = make_tracks("orbit", 20, seed=2)
    point_ids = st.point_ids.copy()
    point_ids[:11, 5:] = -1
    obs = tracks_to_observations(st.points_2d, point_ids, st.num_points, min_points_per_frame=0)
    with pytest.raises(InputError, match="11 frame"):
        solve_sparse_frames(obs, st.width, st.height, SolverConfig(), 8)


def test_a_fit_that_leaves_a_frame_without_inliers_is_not_eligible():
    """s508 (hand-held rotate, 640 px): an incremental translating fit kept 42 % of the observations, 7 frames none,
    and won on score because it counts parameters only for the points it kept; it must not be chosen."""
    from sc4dgs_ns.calib.optimise import Observations
    from sc4dgs_ns.calib.solve import ModelFit, _eligible

    frame, point = np.repeat(np.arange(3), 10), np.tile(np.arange(10), 3)
    obs = Observations(frame, point, np.zeros((30, 2)), 3, 10)
    everything = np.ones(30, bool)

    def fit(name: str, inlier: np.ndarray) -> ModelFit:
        return ModelFit(name, "test", None, np.ones(10, bool), inlier, np.zeros(30), 0.0, 100.0, 100.0, 10,
                        parallax_px=1e3)

    whole, partial = fit("rotation", everything), fit("translating", frame != 2)
    assert _eligible([whole, partial], 1e-4, SolverConfig(), obs) == [whole]
    assert "1 frame(s) keep fewer than 6 inlier observations" in partial.note
    assert _eligible([whole, partial], 1e-4, SolverConfig(motion="translating"), obs) == [whole, partial]


def test_an_extra_start_that_gives_up_many_more_observations_is_not_eligible():
    """t2 orbit distant without masks: two extra starts kept 83-84 % of the observations and scored lowest (17402
    against 19059 for the best earlier start, which kept 98.5 %) by giving up the near structure."""
    from sc4dgs_ns.calib.optimise import Observations
    from sc4dgs_ns.calib.solve import ModelFit, _eligible

    obs = Observations(np.repeat(np.arange(3), 100), np.tile(np.arange(100), 3), np.zeros((300, 2)), 3, 100)

    def fit(share: float, score: float, extra: bool) -> ModelFit:
        inlier = np.arange(300) % 100 < round(100 * share)  # every frame keeps the same share
        return ModelFit("translating", "test", None, np.ones(100, bool), inlier, np.zeros(300), 0.0, 100.0, 100.0,
                        10, score=score, parallax_px=1e3, extra=extra)

    freed, best_regular = fit(1.0, 19_913.0, False), fit(0.98, 19_059.0, False)
    fewer, close, whole = fit(0.83, 17_402.0, True), fit(0.94, 19_300.0, True), fit(1.0, 19_237.0, True)
    fits = [freed, best_regular, fewer, close, whole]
    assert _eligible(fits, 1e-4, SolverConfig(), obs) == [freed, best_regular, close, whole]
    assert "an extra start keeping 83.0% of the observations, under 93.0%" in fewer.note
    assert _eligible(fits, 1e-4, SolverConfig(extra_start_share_margin=0.2), obs) == fits
    # the floor comes from the best-scoring earlier start, not the largest share: leaving a mover out is no loss
    best_regular.inlier[:] = np.arange(300) % 100 < 89
    assert close in _eligible(fits, 1e-4, SolverConfig(), obs) and fewer.note.startswith("not eligible")


def test_extra_starts_try_each_focal_not_yet_tried_where_the_earlier_ones_fit_poorly():
    st = make_tracks("orbit", 24, seed=1)
    obs = tracks_to_observations(st.points_2d, st.point_ids, st.num_points)
    early = solve(obs, st.width, st.height, SolverConfig())
    assert solve(obs, st.width, st.height, SolverConfig(extra_translating_starts=8)).hypotheses == early.hypotheses
    # clean tracks: the earlier starts keep nearly every observation, so no extra one is tried unless always asked
    more = solve(obs, st.width, st.height, SolverConfig(extra_translating_starts=8, extra_starts_below_share=1.0))
    regular = [h["focal_init"] for h in early.hypotheses if h["model"] == "translating"]
    starts = [h["focal_init"] for h in more.hypotheses if h["model"] == "translating"]
    assert starts[: len(regular)] == regular  # the agreement rule's starts first, unchanged
    extra = starts[len(regular):]
    assert len(extra) >= len(SolverConfig().focal_factors)
    assert all(abs(a - b) >= 0.01 * b for i, a in enumerate(extra) for b in regular[1:] + extra[:i])
    flags = [m["extra"] for m in early.models if m["model"] == "translating"]  # some after the cross-check's consensus
    assert [m["extra"] for m in more.models if m["model"] == "translating"] == flags + [True] * len(extra)
    assert abs(more.focal_px - st.focal_px) < 0.01 * st.focal_px


def test_a_model_that_leaves_frames_unregistered_is_not_eligible():
    from sc4dgs_ns.calib.solve import ModelFit, _eligible, num_model_params, score_fits

    st = make_tracks("orbit", 10, seed=2)
    obs = tracks_to_observations(st.points_2d, st.point_ids, st.num_points)
    m = len(obs.frame)
    everywhere = ModelFit("rotation", "", None, np.ones(obs.num_points, bool), np.ones(m, bool), np.full(m, 0.6),
                          0.0, 1.0, 1.0, num_model_params("rotation", 10, obs.num_points))
    err = np.full(m, 0.1)
    err[obs.frame >= 7] = 50.0  # the last 3 frames left at a neighbour's pose: all their observations are outliers
    partial = ModelFit("translating", "", None, np.ones(obs.num_points, bool), err < 3.0, err, 0.0, 1.0, 1.0,
                       num_model_params("translating", 10, obs.num_points), parallax_px=1e6)
    var = score_fits([everywhere, partial], outlier_sigmas=3.0)
    eligible = _eligible([everywhere, partial], var, SolverConfig(), obs)
    assert eligible == [everywhere]
    assert partial.frames_explained == 7 and "3 frame(s) keep fewer than 6 inlier observations" in partial.note
    forced = _eligible([partial], var, SolverConfig(motion="translating"), obs)
    assert forced == [partial] and partial.note == ""


def test_incremental_starts_skip_hypotheses_near_a_basin_already_found(monkeypatch):
    import sc4dgs_ns.calib.solve as solve_module

    def landscape(focal0: float) -> float:  # v43 facade without masks: starts under 130 px end at 106 px
        return 106.0 if focal0 < 130 else 240.0

    starts: list[float] = []

    def fake_incremental_fit(obs, focal0, cx, cy, config, timings):
        starts.append(focal0)
        return solve_module.ModelFit("translating", "fake", None, np.ones(1, bool), np.ones(1, bool), np.zeros(1),
                                     0.0, focal0, landscape(focal0), 1)

    monkeypatch.setattr(solve_module, "_incremental_fit", fake_incremental_fit)
    focals = [115.0, 113.0, 144.0, 288.0, 576.0]  # the homography's, the rotation model's, then 0.6 / 1.2 / 2.4 x 240
    fits = solve_module._translating_fits(None, focals, None, 120.0, 90.0, SolverConfig(), {})
    # 113 px lies within 15 % of the 115 px start; 106 px and 240 px differ, so 144 px does not stop the search;
    # 288 px reaches 240 px from 20 % away: an independent agreement
    assert starts == [115.0, 144.0, 288.0]
    assert [f.focal_px for f in fits] == [106.0, 240.0, 240.0]
    starts.clear()
    solve_module._translating_fits(None, focals, None, 120.0, 90.0, SolverConfig(start_spacing=0.0), {})
    assert starts == [115.0, 113.0]  # without the spacing the second start near 106 px agrees and stops the search


def test_the_cross_check_from_the_freed_fit_does_not_stop_the_starts_by_agreeing_with_it():
    st = make_tracks("orbit", 24, seed=1)
    obs = tracks_to_observations(st.points_2d, st.point_ids, st.num_points)
    result = solve(obs, st.width, st.height, SolverConfig())
    models = [m for m in result.models if m["model"] == "translating"]
    freed, cross_check = models[0], models[2]  # [freed, its linear restart, incremental starts ...]
    assert cross_check["focal_init"] == pytest.approx(freed["focal_px"], rel=0.02)  # the winner is completed after
    incremental = models[2:]
    assert len(incremental) >= 2  # a later hypothesis is tried although the cross-check agreed with the freed fit
    spacing = SolverConfig().start_spacing
    for i, m in enumerate(incremental[1:], start=1):
        reached = [f["focal_px"] for f in models[: 2 + i]] + [f["focal_init"] for f in incremental[:i]]
        assert all(abs(m["focal_init"] - f) >= 0.9 * spacing * f for f in reached)  # (completion moves a focal)
    # the cross-check agreed from the freed fit's own focal: the starts after it are held to the extra starts' share
    assert abs(cross_check["focal_px"] - freed["focal_px"]) < SolverConfig().screen_focal_agreement * freed["focal_px"]
    assert [m["extra"] for m in incremental] == [False] + [True] * (len(incremental) - 1)
    assert abs(result.focal_px - st.focal_px) < 0.01 * st.focal_px
