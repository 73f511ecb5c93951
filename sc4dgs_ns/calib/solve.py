"""Default (robust) self-calibration of tracks: motion analysis, model choice, focal hypotheses, incremental or
rotation-only initialisation, outlier rejection and a final robust global bundle adjustment."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sc4dgs_ns.calib.config import SolverConfig
from sc4dgs_ns.calib.initialise import (choose_initial_pair, frame_table,
                                        homography_inlier_ratio, initialise_incremental, initialise_rotation,
                                        motion_summary, point_table, register_frame, triangulate)
from sc4dgs_ns.calib.optimise import BundleOptions, Observations, Reconstruction, bundle_adjust, project
from sc4dgs_ns.geometry import make_w2c


@dataclass
class SolveResult:
    """Calibrated cameras and points of one video (project conventions, see sc4dgs_ns.geometry)."""

    w2c: np.ndarray  # [N, 4, 4] OpenCV world-to-camera
    focal_px: float
    k1: float
    cx: float
    cy: float
    points: np.ndarray  # [H, 3] world points (zeros where not valid)
    point_valid: np.ndarray  # [H] bool: triangulated and kept
    obs_error_px: np.ndarray  # [M] final reprojection error per observation (all observations)
    obs_inlier: np.ndarray  # [M] bool: used by the final adjustment
    motion: str  # "translating", "rotation" or "static"
    message: str
    timings_s: dict
    hypotheses: list = field(default_factory=list)  # [{focal_init, focal_final, cost}]
    loss_history: list = field(default_factory=list)  # paper mode: total loss every few iterations


def _track_motion_px(obs: Observations) -> float:
    """Median first-to-last displacement of the tracks (pixels)."""
    disp = [np.linalg.norm(uv[-1] - uv[0]) for f, uv in point_table(obs) if len(f) > 1]
    return float(np.median(disp)) if disp else 0.0


def _normalise_gauge(rec: Reconstruction, valid: np.ndarray) -> Reconstruction:
    """Frame 0 at the identity, median depth of the valid points in frame 0 equal to 1 (when positive)."""
    R0, t0 = rec.R[0], rec.t[0]
    out = rec.copy()
    out.R = rec.R @ R0.T
    out.t = rec.t - np.einsum("nij,j->ni", out.R, t0)
    out.points = (rec.points - (-R0.T @ t0)) @ R0.T  # points in frame-0 camera coordinates
    depth = out.points[valid, 2]
    scale = float(np.median(depth)) if valid.any() and np.median(depth) > 0 else 1.0
    out.t /= scale
    out.points /= scale
    return out


def _retriangulate(rec: Reconstruction, obs: Observations, valid: np.ndarray) -> np.ndarray:
    """Triangulate the not-yet-valid points from all their views; returns the new valid mask."""
    valid = valid.copy()
    todo = [(p, f, uv) for p, (f, uv) in enumerate(point_table(obs)) if not valid[p] and len(f) >= 2]
    if not todo:
        return valid
    v_max = max(len(f) for _, f, _ in todo)
    P = len(todo)
    frames, rays, vis = np.zeros((P, v_max), np.int64), np.zeros((P, v_max, 2)), np.zeros((P, v_max), bool)
    for k, (_, f, uv) in enumerate(todo):
        frames[k, : len(f)], rays[k, : len(f)], vis[k, : len(f)] = f, (uv - [rec.cx, rec.cy]) / rec.focal_px, True
    X = triangulate(rays, rec.R[frames], rec.t[frames], vis)
    cam = np.einsum("pvij,pj->pvi", rec.R[frames], X) + rec.t[frames]
    z = np.where(vis, cam[..., 2], 1.0)
    proj = cam[..., :2] / np.where(np.abs(cam[..., 2:]) < 1e-9, 1e-9, cam[..., 2:])
    err = np.where(vis, np.linalg.norm(proj - rays, axis=-1) * rec.focal_px, 0.0)
    good = (z > 0).all(1) & (err < 4.0).all(1) & np.isfinite(X).all(1)
    ids = np.array([p for p, _, _ in todo])[good]
    rec.points[ids] = X[good]
    valid[ids] = True
    return valid


def _final_adjust(rec: Reconstruction, obs: Observations, valid: np.ndarray, config: SolverConfig,
                  translation_prior: float = 0.0, refine_translation: bool = True, rounds: int = 3,
                  max_iterations: int | None = None, linear_solver: str = "direct"):
    """Robust global bundle adjustment on the valid points, alternating with outlier rejection: observations above
    max(outlier_px, 3 x median error) and whole tracks whose mean error exceeds 3 x the median track error (points
    sliding along edges) are dropped; the loss scale adapts to the median error."""
    def options(scale: float) -> BundleOptions:
        return BundleOptions(refine_focal=True, refine_k1=config.refine_k1, refine_translation=refine_translation,
                             translation_prior=translation_prior, loss=config.loss, loss_scale_px=scale,
                             max_iterations=max_iterations or config.final_iterations, linear_solver=linear_solver)

    inlier = valid[obs.point]
    scale = config.loss_scale_px
    for _ in range(rounds):
        rec, _ = bundle_adjust(rec, obs.subset(inlier), options(scale))
        uv, z = project(rec, obs)
        err = np.linalg.norm(uv - obs.uv, axis=1)
        median = float(np.median(err[inlier]))
        inlier = valid[obs.point] & (err < max(config.outlier_px, 3 * median)) & (z > 0)
        count = np.bincount(obs.point[inlier], minlength=obs.num_points)
        track_err = np.bincount(obs.point[inlier], weights=err[inlier], minlength=obs.num_points) / np.maximum(count, 1)
        good_track = track_err <= 3 * np.median(track_err[count > 0])
        inlier &= good_track[obs.point]
        scale = max(config.min_loss_scale_px, min(config.loss_scale_px, 1.5 * median))
    rec, report = bundle_adjust(rec, obs.subset(inlier), options(scale))
    uv, z = project(rec, obs)
    err = np.linalg.norm(uv - obs.uv, axis=1)
    return rec, inlier, err, report.cost


def _rotation_adjust(rec: Reconstruction, obs: Observations, valid: np.ndarray, config: SolverConfig,
                     rounds: int = 3, max_iterations: int | None = None, linear_solver: str = "direct"):
    """Rotation-only robust adjustment, then one with translations free but pulled towards 0 (the residual
    parallax of a hand-held rotation)."""
    rec, inlier, err, _ = _final_adjust(rec, obs, valid, config, refine_translation=False, rounds=rounds,
                                        max_iterations=max_iterations, linear_solver=linear_solver)
    rec, report = bundle_adjust(rec, obs.subset(inlier), BundleOptions(
        refine_k1=config.refine_k1, translation_prior=config.rotation_translation_prior, loss=config.loss,
        loss_scale_px=max(config.min_loss_scale_px, 1.5 * float(np.median(err[inlier]))),
        max_iterations=max_iterations or config.final_iterations, linear_solver=linear_solver))
    uv, _ = project(rec, obs)
    return rec, inlier, np.linalg.norm(uv - obs.uv, axis=1), report.cost


def _interpolate_poses(rec: Reconstruction, known: np.ndarray) -> None:
    """Fill the poses of frames not in ``known`` [N] bool by slerp/lerp between the nearest known frames."""
    from scipy.spatial.transform import Rotation, Slerp

    idx = np.flatnonzero(known)
    todo = np.flatnonzero(~known)
    if len(idx) == 1 or not len(todo):
        rec.R[todo], rec.t[todo] = rec.R[idx[0]], rec.t[idx[0]]
        return
    q = np.clip(todo, idx[0], idx[-1])
    rec.R[todo] = Slerp(idx, Rotation.from_matrix(rec.R[idx]))(q).as_matrix()
    for k in range(3):
        rec.t[todo, k] = np.interp(q, idx, rec.t[idx, k])


def _solve_keyframes(obs: Observations, width: int, height: int, config: SolverConfig) -> SolveResult:
    """Long video: calibrate evenly spaced keyframes, register the other frames on their points (PnP; pose
    interpolation for rotation-dominant video), then one global robust adjustment of everything."""
    from dataclasses import replace

    tic = time.perf_counter()
    n = obs.num_frames
    keys = np.unique(np.round(np.linspace(0, n - 1, config.max_keyframes)).astype(int))
    fmap = -np.ones(n, np.int64)
    fmap[keys] = np.arange(len(keys))
    sub = obs.subset(fmap[obs.frame] >= 0)
    sub = Observations(fmap[sub.frame], sub.point, sub.uv, len(keys), obs.num_points)
    key_result = solve(sub, width, height, replace(config, max_keyframes=0))
    timings = {f"keyframes/{k}": v for k, v in key_result.timings_s.items()}
    timings["keyframes"] = time.perf_counter() - tic
    if key_result.motion == "static":
        return _static_result(obs, width, height, config, _track_motion_px(obs), timings)
    tic = time.perf_counter()
    R, t = np.repeat(np.eye(3)[None], n, 0), np.zeros((n, 3))
    R[keys], t[keys] = key_result.w2c[:, :3, :3], key_result.w2c[:, :3, 3]
    rec = Reconstruction(R, t, key_result.points.copy(), key_result.focal_px, key_result.k1, key_result.cx,
                         key_result.cy)
    known = np.zeros(n, bool)
    known[keys] = True
    _interpolate_poses(rec, known)
    valid = key_result.point_valid.copy()
    if key_result.motion == "translating":
        table = frame_table(obs)
        for i in np.flatnonzero(~known):
            register_frame(rec, table, int(i), known | (np.arange(n) < i), valid, config.incremental)
        valid = _retriangulate(rec, obs, valid)
        rec, inlier, err, cost = _final_adjust(rec, obs, valid, config, rounds=1,
                                               max_iterations=config.long_final_iterations,
                                               linear_solver=config.long_linear_solver)
    else:
        valid[np.unique(obs.point)] = True
        rec, inlier, err, cost = _rotation_adjust(rec, obs, valid, config, rounds=1,
                                                  max_iterations=config.long_final_iterations,
                                                  linear_solver=config.long_linear_solver)
    timings["register_and_adjust"] = time.perf_counter() - tic
    valid &= np.bincount(obs.point[inlier], minlength=obs.num_points) >= 2
    rec = _normalise_gauge(rec, valid)
    return SolveResult(w2c=make_w2c(rec.R, rec.t), focal_px=float(rec.focal_px), k1=float(rec.k1), cx=rec.cx,
                       cy=rec.cy, points=np.where(valid[:, None], rec.points, 0.0), point_valid=valid,
                       obs_error_px=err, obs_inlier=inlier, motion=key_result.motion,
                       message=f"{key_result.message}; {len(keys)} keyframes of {n}, the rest registered on them",
                       timings_s=timings, hypotheses=key_result.hypotheses)


def solve(obs: Observations, width: int, height: int, config: SolverConfig) -> SolveResult:
    """Self-calibrate cameras, one focal and the H points from observations (default mode)."""
    if config.max_keyframes and obs.num_frames > config.max_keyframes:
        return _solve_keyframes(obs, width, height, config)
    timings: dict = {}
    cx, cy = width / 2.0, height / 2.0
    n, h = obs.num_frames, obs.num_points
    tic = time.perf_counter()
    table = frame_table(obs)
    step = max(1, int(round(n / 60)))
    summary = motion_summary(table, width, height, cx, cy, step=step, seed=config.incremental.seed)
    motion_px = _track_motion_px(obs)
    timings["motion_analysis"] = time.perf_counter() - tic
    if motion_px < config.static_motion_px:
        return _static_result(obs, width, height, config, motion_px, timings)
    f_h = summary.focal_from_homographies
    tic = time.perf_counter()
    parallax = choose_initial_pair(table, f_h or width, cx, cy, config.incremental)
    pair_ratio = 1.0 if parallax is None else homography_inlier_ratio(table, parallax[0], parallax[1],
                                                                        config.homography_threshold_px)
    rotation = parallax is None or pair_ratio >= config.rotation_inlier_ratio or parallax[4] < config.min_parallax_deg
    hypotheses: list = []
    best = None
    if not rotation:
        focals = ([f_h] if f_h is not None else []) + [k * width for k in config.focal_factors]
        finals: list[float] = []
        init_time = ba_time = 0.0
        for focal0 in focals:
            t0 = time.perf_counter()
            out = initialise_incremental(obs, focal0, cx, cy, config.incremental)
            init_time += time.perf_counter() - t0
            if out is None:
                continue
            rec, _, valid, _ = out
            t0 = time.perf_counter()
            valid = _retriangulate(rec, obs, valid)
            rec, inlier, err, cost = _final_adjust(rec, obs, valid, config)
            ba_time += time.perf_counter() - t0
            hypotheses.append({"focal_init": focal0, "focal_final": rec.focal_px, "cost": cost})
            # compare hypotheses by the robust cost per inlier observation, penalising dropped observations
            score = cost / max(inlier.sum(), 1) * (len(inlier) / max(inlier.sum(), 1)) ** 2
            if best is None or score < best[0]:
                best = (score, rec, valid, inlier, err)
            if any(abs(rec.focal_px - f) < config.focal_agreement * f for f in finals):
                break
            finals.append(rec.focal_px)
        timings["initialise"] = init_time
        timings["bundle_adjustment"] = ba_time
    if best is not None:
        _, rec, valid, inlier, err = best
        motion = "translating"
        message = f"translating camera; {len(hypotheses)} focal hypothesis(es) tried"
    else:  # rotation-dominant, or no frame pair could start an incremental reconstruction
        tic = time.perf_counter()
        focal0 = f_h if f_h is not None else config.focal_factors[0] * width
        rec = initialise_rotation(obs, summary, focal0, cx, cy)
        timings["initialise"] = timings.get("initialise", 0.0) + time.perf_counter() - tic
        tic = time.perf_counter()
        valid = np.zeros(h, bool)
        valid[np.unique(obs.point)] = True
        rec, inlier, err, cost = _rotation_adjust(rec, obs, valid, config)
        hypotheses.append({"focal_init": focal0, "focal_final": rec.focal_px, "cost": cost})
        motion = "rotation"
        why = (f"a homography explains {pair_ratio:.0%} of the tracks between the widest frame pair" if rotation
               else "no frame pair could start an incremental reconstruction")
        message = (f"rotation-dominant video ({why}): rotation-only initialisation, translations regularised "
                   "towards 0")
        timings["bundle_adjustment"] = timings.get("bundle_adjustment", 0.0) + time.perf_counter() - tic
        valid = np.zeros(h, bool)
        valid[np.unique(obs.point[inlier])] = True
    valid &= np.bincount(obs.point[inlier], minlength=h) >= 2
    rec = _normalise_gauge(rec, valid)
    points = np.where(valid[:, None], rec.points, 0.0)
    return SolveResult(w2c=make_w2c(rec.R, rec.t), focal_px=float(rec.focal_px), k1=float(rec.k1), cx=cx, cy=cy,
                       points=points, point_valid=valid, obs_error_px=err, obs_inlier=inlier, motion=motion,
                       message=message, timings_s=timings, hypotheses=hypotheses)


def _static_result(obs: Observations, width: int, height: int, config: SolverConfig, motion_px: float,
                   timings: dict) -> SolveResult:
    """Static camera: identity poses, a nominal focal, points on their mean viewing ray at unit depth."""
    n, h = obs.num_frames, obs.num_points
    focal = config.static_focal_factor * width
    cx, cy = width / 2.0, height / 2.0
    uv = np.zeros((h, 2))
    np.add.at(uv, obs.point, obs.uv)
    count = np.bincount(obs.point, minlength=h)
    valid = count > 0
    uv[valid] /= count[valid, None]
    points = np.concatenate([(uv - [cx, cy]) / focal, np.ones((h, 1))], 1) * valid[:, None]
    err = np.linalg.norm(obs.uv - uv[obs.point], axis=1)
    return SolveResult(w2c=np.repeat(np.eye(4)[None], n, 0), focal_px=focal, k1=0.0, cx=cx, cy=cy, points=points,
                       point_valid=valid, obs_error_px=err, obs_inlier=np.ones(len(err), bool), motion="static",
                       message=(f"static camera: tracks move {motion_px:.2f} px (< {config.static_motion_px} px); "
                                f"poses are the identity and the focal ({focal:.1f} px = {config.static_focal_factor}"
                                " x width) is unobservable, so it is a nominal value"),
                       timings_s=timings)
