"""Default (robust) self-calibration of tracks: the static, rotation-only and translating camera models are each
fitted to all frames (focal hypotheses, incremental or rotation-only initialisation, outlier rejection, robust
global bundle adjustment) and the model with the lowest robust BIC-like score is kept."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sc4dgs_ns.calib.config import SolverConfig
from sc4dgs_ns.calib.initialise import (frame_table, initialise_incremental, initialise_rotation, motion_summary,
                                        point_table, register_frame, translations_from_rotations, triangulate)
from sc4dgs_ns.calib.optimise import BundleOptions, Observations, Reconstruction, bundle_adjust, project
from sc4dgs_ns.errors import InputError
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
    hypotheses: list = field(default_factory=list)  # [{model, focal_init, focal_final, cost}]
    models: list = field(default_factory=list)  # every model fitted: ModelFit.summary() (score, cost, focal, ...)
    warning: str = ""  # one line when two models score close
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
        good_track = track_err <= config.track_outlier_factor * np.median(track_err[count > 0])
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
    warning = f"on the keyframes: {key_result.warning}" if key_result.warning else ""
    if key_result.motion == "static":
        return _static_result(obs, width, height, config, _track_motion_px(obs), timings,
                              models=key_result.models, warning=warning)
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
                       timings_s=timings, hypotheses=key_result.hypotheses, models=key_result.models,
                       warning=warning)


@dataclass(eq=False)
class ModelFit:
    """One camera model fitted to all the tracks, with what model selection needs."""

    name: str  # "static", "rotation" or "translating"
    init: str  # how it was initialised
    rec: Reconstruction | None  # None for the static model
    valid: np.ndarray  # [H] bool: points the model explains
    inlier: np.ndarray  # [M] bool: observations kept by its robust adjustment
    err: np.ndarray  # [M] reprojection error of every observation (pixels)
    cost: float  # final robust adjustment cost
    focal_init: float
    focal_px: float
    num_params: int
    score: float = float("nan")
    residual_term: float = float("nan")
    parallax_px: float = 0.0  # 90th percentile over its points of the parallax its cameras see (pixels)
    frames_explained: int = 0  # frames with at least SolverConfig.min_frame_inliers inlier observations
    extra: bool = False  # from an extra start (SolverConfig.extra_translating_starts) or one beyond a consensus
    completed: bool = False  # a translating fit's full adjustment ran (else only its screening one)
    note: str = ""

    def summary(self) -> dict:
        return {"model": self.name, "init": self.init, "score": self.score, "residual_term": self.residual_term,
                "penalty": self.score - self.residual_term, "num_params": self.num_params, "cost": self.cost,
                "focal_init": self.focal_init, "focal_px": self.focal_px, "inlier_share": float(self.inlier.mean()),
                "rms_inlier_px": float(np.sqrt(np.mean(self.err[self.inlier] ** 2))) if self.inlier.any() else 0.0,
                "parallax_px": self.parallax_px, "frames_explained": self.frames_explained, "extra": self.extra,
                "completed": self.completed, "note": self.note}


def num_model_params(name: str, num_frames: int, num_points: int) -> int:
    """Free parameters of a model of ``num_frames`` cameras and ``num_points`` points, gauge removed: static = 2 per
    point (its fixed pixel); rotation = 3 per frame but the first, 2 per point (a direction) and the focal;
    translating = 6 per frame but the first, less the scale, 3 per point and the focal."""
    if name == "static":
        return 2 * num_points
    if name == "rotation":
        return 3 * (num_frames - 1) + 2 * num_points + 1
    return 6 * (num_frames - 1) - 1 + 3 * num_points + 1


def noise_variance_px2(fits: list[ModelFit]) -> float:
    """Per-axis image noise variance (pixels^2): the robust estimate median(e^2) / (2 ln 2) (e = 2D error norm of
    an isotropic Gaussian) of the best-fitting model, which leaves the least unexplained motion."""
    var = min(float(np.median(f.err[np.isfinite(f.err)] ** 2)) / (2 * np.log(2)) for f in fits)
    return max(var, 1e-6)


def score_fits(fits: list[ModelFit], outlier_sigmas: float) -> float:
    """Robust BIC-like score of every fit (lower is better), written into the fits; returns the noise variance.

    score = sum over all observations of min(e^2 / sigma^2, c^2) + ln(2M) x free parameters, with sigma the noise
    estimate shared by all models (:func:`noise_variance_px2`) and c = ``outlier_sigmas``: an observation a model
    cannot explain costs c^2 whatever its error (Torr's GRIC robust term), every parameter costs ln of the number of
    measurements (BIC). Both terms are in units of the noise, so the score does not depend on the image size, the
    clip length or the track length except through the evidence itself."""
    var = noise_variance_px2(fits)
    for f in fits:
        e2 = np.where(np.isfinite(f.err), f.err ** 2 / var, np.inf)
        f.residual_term = float(np.minimum(e2, outlier_sigmas ** 2).sum())
        f.score = f.residual_term + np.log(2 * len(f.err)) * f.num_params
    return var


def parallax_px(rec: Reconstruction, obs: Observations, valid: np.ndarray, quantile: float = 0.9) -> float:
    """The ``quantile`` over the valid points of the largest angle between the rays from the cameras that see a
    point, times the focal: how many pixels of parallax a reconstruction's translations explain."""
    from sc4dgs_ns.calib.initialise import _angles_deg

    todo = [(p, f) for p, (f, _) in enumerate(point_table(obs)) if valid[p] and len(f) >= 2]
    if not todo:
        return 0.0
    v_max = max(len(f) for _, f in todo)
    frames, vis = np.zeros((len(todo), v_max), np.int64), np.zeros((len(todo), v_max), bool)
    for k, (_, f) in enumerate(todo):
        frames[k, : len(f)], vis[k, : len(f)] = f, True
    ids = np.array([p for p, _ in todo])
    angles = _angles_deg(rec.R[frames], rec.t[frames], rec.points[ids], vis)  # [P] degrees
    return float(np.quantile(np.radians(angles), quantile) * rec.focal_px)


def _fit_static(obs: Observations, width: int, config: SolverConfig) -> ModelFit:
    """Static model: every point stays at its median pixel."""
    h = obs.num_points
    uv = np.zeros((h, 2))
    for p, (_, puv) in enumerate(point_table(obs)):
        if len(puv):
            uv[p] = np.median(puv, axis=0)
    err = np.linalg.norm(obs.uv - uv[obs.point], axis=1)
    inlier = err < max(config.outlier_px, 3 * float(np.median(err)))
    valid = np.bincount(obs.point, minlength=h) > 0
    focal = config.static_focal_factor * width
    return ModelFit("static", "median pixel of each track", None, valid, inlier, err, float((err[inlier] ** 2).sum()),
                    focal, focal, num_model_params("static", obs.num_frames, int(valid.sum())))


def _fit_rotation(obs: Observations, summary, focal0: float, cx: float, cy: float, config: SolverConfig) -> ModelFit:
    """Rotation-only model from chained homographies, then its robust adjustment (translations fixed at 0)."""
    rec = initialise_rotation(obs, summary, focal0, cx, cy)
    valid = np.zeros(obs.num_points, bool)
    valid[np.unique(obs.point)] = True
    rec, inlier, err, cost = _final_adjust(rec, obs, valid, config, refine_translation=False)
    return ModelFit("rotation", "homography chain", rec, valid, inlier, err, cost, focal0, float(rec.focal_px),
                    num_model_params("rotation", obs.num_frames, int(valid.sum())))


def _fit_translating(rec: Reconstruction, valid: np.ndarray, obs: Observations, config: SolverConfig, init: str,
                     focal0: float, rounds: int = 1, max_iterations: int | None = None) -> ModelFit:
    """General (translating) model from an initial reconstruction: retriangulate, robust adjustment (by default a
    screening one: one outlier round of ``config.screen_iterations``)."""
    valid = _retriangulate(rec, obs, valid)
    rec, inlier, err, cost = _final_adjust(rec, obs, valid, config, rounds=rounds,
                                           max_iterations=max_iterations or config.screen_iterations)
    valid = valid & (np.bincount(obs.point[inlier], minlength=obs.num_points) >= 2)
    return ModelFit("translating", init, rec, valid, inlier, err, cost, focal0, float(rec.focal_px),
                    num_model_params("translating", obs.num_frames, int(valid.sum())),
                    parallax_px=parallax_px(rec, obs, valid))


def _translating_fits(obs: Observations, focals: list[float], rotation: ModelFit | None, cx: float, cy: float,
                      config: SolverConfig, timings: dict) -> list[ModelFit]:
    """Translating fits: first the rotation-only solution with its translations and point depths freed (the start
    that reaches planar or distant scenes under translation, where a homography also explains two views) and, with
    ``config.linear_restart``, that fit's rotations with its translations and points solved again linearly (not
    an independent start: it neither stops the incremental starts nor decides the extra ones), then incremental
    reconstructions from the freed fit's focal and the focal hypotheses (at most ``config.max_incremental_starts``;
    a hypothesis within ``config.start_spacing`` of a focal already tried or reached is skipped) until one screens
    to a focal another fit reached from elsewhere (``config.screen_focal_agreement``; the starts after one that
    screened to a focal from that very focal are ``extra``: v49 orbit distant, a start from 0.6 x width kept
    57 % of the observations and scored lowest by giving up the near structure); then, where the
    lowest-scoring of these keeps less than ``config.extra_starts_below_share`` of the observations, up to
    ``config.extra_translating_starts`` from the focals not yet tried (``extra``)."""
    fits: list[ModelFit] = []
    restart: list[ModelFit] = []
    if rotation is not None:
        tic = time.perf_counter()
        rec = rotation.rec.copy()
        rec.points = rec.points / np.maximum(np.linalg.norm(rec.points, axis=1, keepdims=True), 1e-12)
        fits.append(_fit_translating(rec, rotation.valid.copy(), obs, config, "rotation-only solution, translations "
                                     "and depths freed", rotation.focal_px))
        if config.linear_restart:
            freed = fits[0]
            t, points = translations_from_rotations(freed.rec.R, freed.focal_px, cx, cy, obs, freed.inlier)
            rec = Reconstruction(freed.rec.R.copy(), t, points, freed.focal_px, freed.rec.k1, cx, cy)
            restart.append(_fit_translating(rec, freed.valid.copy(), obs, config, "the freed fit's rotations, "
                                            "translations and points solved again linearly", freed.focal_px))
        timings["bundle_adjustment"] = timings.get("bundle_adjustment", 0.0) + time.perf_counter() - tic
        focals = [fits[0].focal_px] + list(focals)  # first cross-check the freed solution's focal
    tried: list[float] = []
    band = config.screen_focal_agreement
    agreed = False  # a fit screened to another's focal from a start at that focal
    for focal0 in focals:
        if len(tried) >= config.max_incremental_starts:
            break
        known = tried + [f.focal_px for f in fits + restart] if tried else []  # the cross-check is always made
        if any(abs(focal0 - f) < config.start_spacing * f for f in known):
            continue
        tried.append(focal0)
        fit = _incremental_fit(obs, focal0, cx, cy, config, timings)
        if fit is None:
            continue
        near = [f for f in fits if abs(fit.focal_px - f.focal_px) < band * f.focal_px]
        fit.extra = agreed  # a start beyond a consensus, held to the extra starts' inlier share (_eligible)
        fits.append(fit)
        if any(abs(focal0 - f.focal_px) >= band * f.focal_px for f in near):
            break
        agreed = agreed or bool(near)
    extra = 0
    if fits and config.extra_translating_starts:  # score the fits so far: is the best one poor?
        score_fits(fits, config.outlier_sigmas)
        if float(min(fits, key=lambda f: f.score).inlier.mean()) >= config.extra_starts_below_share:
            return fits[:1] + restart + fits[1:]
    for focal0 in focals:
        if extra >= config.extra_translating_starts:
            break
        if any(abs(focal0 - f) < 0.01 * f for f in tried):
            continue
        tried.append(focal0)
        extra += 1
        fit = _incremental_fit(obs, focal0, cx, cy, config, timings)
        if fit is not None:
            fit.extra = True
            fits.append(fit)
    return fits[:1] + restart + fits[1:]


def _incremental_fit(obs: Observations, focal0: float, cx: float, cy: float, config: SolverConfig,
                     timings: dict) -> ModelFit | None:
    """The screened translating fit of an incremental reconstruction from ``focal0`` (None when none starts)."""
    tic = time.perf_counter()
    out = initialise_incremental(obs, focal0, cx, cy, config.incremental)
    timings["initialise"] = timings.get("initialise", 0.0) + time.perf_counter() - tic
    if out is None:
        return None
    rec, _, valid, _ = out
    tic = time.perf_counter()
    fit = _fit_translating(rec, valid, obs, config, "incremental (essential matrix, PnP)", focal0)
    timings["bundle_adjustment"] = timings.get("bundle_adjustment", 0.0) + time.perf_counter() - tic
    return fit


def frames_explained(fit: ModelFit, obs: Observations, min_inliers: int) -> int:
    """How many frames keep at least ``min_inliers`` of their observations (or all they have, when fewer) among the
    fit's inliers: the frames the model registers (an incremental reconstruction that could not register a frame
    leaves it at a neighbour's pose, where its observations are outliers)."""
    counts = np.bincount(obs.frame, minlength=obs.num_frames)
    kept = np.bincount(obs.frame[fit.inlier], minlength=obs.num_frames)
    return int((kept >= np.minimum(counts, min_inliers)).sum())


def _eligible(fits: list[ModelFit], var_px2: float, config: SolverConfig, obs: Observations) -> list[ModelFit]:
    """The fits that may be chosen (each other fit gets a ``note`` saying why not); a forced model is always
    eligible. In auto mode:

    * a rotation or translating fit must register every frame (:func:`frames_explained` with
      ``config.min_frame_inliers``): its score counts only the points it kept, so a fit that gives up on frames
      could otherwise win on the rest;
    * a translating fit must explain a parallax of ``config.min_parallax_sigmas`` noise sigmas (in noise units:
      scale-free). Tracks drift by tens of sigmas over their length under a pure rotation (LK on rotating,
      perspective-distorted patches), and a translating model absorbs that drift into depths and small
      translations; below that parallax the rotation model, whose final adjustment still frees regularised
      translations, is the better-conditioned estimate;
    * a translating fit from an extra start (``extra``) must keep an inlier share of at least the lowest-scoring
      earlier translating fit's less ``config.extra_start_share_margin`` (t2 orbit distant without masks: two extra
      starts kept 83-84 % of the observations, against 98.5 %, and scored lowest by giving up the near structure;
      a room with a large mover: the earlier fits that leave the mover out keep 89 %, and an extra one that bends
      the cameras to it 98.8 %, scoring higher)."""
    floor = config.min_parallax_sigmas * np.sqrt(var_px2)
    regular = [f for f in fits if f.name == "translating" and not f.extra]
    share_floor = (float(min(regular, key=lambda f: f.score).inlier.mean()) - config.extra_start_share_margin
                   if regular else 0.0)
    for f in fits:
        f.note = ""
        f.frames_explained = frames_explained(f, obs, config.min_frame_inliers)
        if config.motion != "auto" or f.name == "static":
            continue
        lost = obs.num_frames - f.frames_explained
        if f.name == "translating" and f.parallax_px < floor:
            f.note = (f"not eligible: parallax {f.parallax_px:.2f} px < {config.min_parallax_sigmas:.0f} noise "
                      f"sigmas ({floor:.2f} px)")
        elif f.extra and float(f.inlier.mean()) < share_floor:
            f.note = (f"not eligible: an extra start keeping {f.inlier.mean():.1%} of the observations, under "
                      f"{share_floor:.1%} ({config.extra_start_share_margin:.0%} below the best earlier start)")
        elif lost:
            f.note = (f"not eligible: {lost} frame(s) keep fewer than {config.min_frame_inliers} inlier "
                      "observations")
    return [f for f in fits if not f.note] or fits


MODEL_ORDER = ("static", "rotation", "translating")  # fewest parameters first


def near_best(fits: list[ModelFit], tie_fraction: float) -> list[ModelFit]:
    """The scored fits whose score is within ``tie_fraction`` of the best (lowest) score, the best included."""
    lowest = min(f.score for f in fits)
    return [f for f in fits if f.score - lowest <= tie_fraction * abs(lowest)]


def preferred_fit(fits: list[ModelFit], share_margin: float) -> ModelFit:
    """The preferred of near-tied ``fits``: those of the simplest model (:data:`MODEL_ORDER`); of these, the ones
    whose inlier share is within ``share_margin`` of the largest; of these, the lowest score. Two fits of one model
    that tie while one keeps many fewer observations differ in what they call outliers, not in how well they fit:
    the score caps every observation beyond ``outlier_sigmas`` noise sigmas, so discarding a tenth of the points as
    outliers can cost no more than fitting them a little worse."""
    simplest = min(MODEL_ORDER.index(f.name) for f in fits)
    pool = [f for f in fits if MODEL_ORDER.index(f.name) == simplest]
    most = max(float(f.inlier.mean()) for f in pool)
    return min((f for f in pool if float(f.inlier.mean()) >= most - share_margin), key=lambda f: f.score)


def choose_fit(fits: list[ModelFit], tie_fraction: float, share_margin: float) -> ModelFit:
    """The scored fit with the lowest score, unless other fits score within ``tie_fraction`` of the best score: a
    near tie goes to :func:`preferred_fit` of them (the simpler model, then a clearly larger inlier share). Near
    ties between rotation and translating come from weak parallax (a pan over a distant or planar scene, a few
    residual moving tracks), where the translating fit is poorly conditioned and the rotation model's adjustment
    still frees regularised translations."""
    return preferred_fit(near_best(fits, tie_fraction), share_margin)


def parallax_floor_warning(fits: list[ModelFit], best: ModelFit, var_px2: float, config: SolverConfig,
                           num_frames: int) -> str:
    """A warning when a translating fit scored lower than the chosen ``best`` fit, registered all ``num_frames``
    frames, and was kept out only by the parallax floor (``config.min_parallax_sigmas``), narrowly: its parallax
    reaches ``config.parallax_warning_fraction`` of the floor. The translation may be real but weak against the
    noise estimate (small images, distant backgrounds), and nothing else would tell the user; else "". ``var_px2``
    is the noise variance the fits were scored with (pixels^2). Measured at the 80-sigma floor with given masks: one
    of 18 rendered hand-held rotations warns (0.94 of the floor), no tripod pan; s43 orbit distant 160 px and DAVIS
    bmx-trees, the close calls of the earlier 100-sigma floor (0.88 and 0.97 of it), clear this one."""
    if config.motion != "auto" or best.name == "translating":
        return ""
    floor = config.min_parallax_sigmas * np.sqrt(var_px2)
    rejected = [f for f in fits if f.name == "translating" and f.frames_explained == num_frames
                and config.parallax_warning_fraction * floor <= f.parallax_px < floor and f.score < best.score]
    if not rejected:
        return ""
    r = min(rejected, key=lambda f: f.score)
    return (f"a translating fit scored lower than the chosen {best.name} model ({r.score:.0f} vs {best.score:.0f}) "
            f"but was not eligible: its parallax, {r.parallax_px:.2f} px, is {100 * r.parallax_px / floor:.0f} % of the "
            f"{config.min_parallax_sigmas:.0f}-noise-sigma floor ({floor:.2f} px); if the camera moves, compare with "
            "--config.solver.motion translating")


def solve(obs: Observations, width: int, height: int, config: SolverConfig) -> SolveResult:
    """Self-calibrate cameras, one focal and the H points from observations (default mode).

    The static, rotation-only and translating models are all fitted to every frame (or only the one forced by
    ``config.motion``) and the lowest robust BIC-like score (:func:`score_fits`) wins, near ties going to the
    simpler model (:func:`choose_fit`); translating fits are scored after a screening adjustment, and the winner's
    is then completed."""
    if config.max_keyframes and obs.num_frames > config.max_keyframes:
        return _solve_keyframes(obs, width, height, config)
    if config.motion not in ("auto", "static", "rotation", "translating"):
        raise InputError(f"--config.solver.motion: unknown model {config.motion!r}; use auto, static, rotation or "
                         "translating")
    wanted = ("static", "rotation", "translating") if config.motion == "auto" else (config.motion,)
    timings: dict = {}
    cx, cy = width / 2.0, height / 2.0
    n, h = obs.num_frames, obs.num_points
    tic = time.perf_counter()
    table = frame_table(obs)
    step = max(1, int(round(n / 60)))
    summary = motion_summary(table, width, height, cx, cy, step=step, seed=config.incremental.seed)
    f_h = summary.focal_from_homographies
    fits: list[ModelFit] = []
    if "static" in wanted:
        fits.append(_fit_static(obs, width, config))
    timings["motion_analysis"] = time.perf_counter() - tic
    rotation = None
    if "rotation" in wanted or "translating" in wanted:
        tic = time.perf_counter()
        rotation = _fit_rotation(obs, summary, f_h if f_h is not None else config.focal_factors[0] * width, cx, cy,
                                 config)
        timings["rotation_model"] = time.perf_counter() - tic
        if "rotation" in wanted:
            fits.append(rotation)
    if config.motion == "auto":
        # prune: when the static model beats the rotation model and its residual is tiny against the image (both
        # scale-free), the camera's rotations explain no motion beyond the noise, so no translation is visible
        # either (the size test keeps a failed rotation fit, which inflates the noise estimate, from pruning)
        score_fits(fits, config.outlier_sigmas)
        static_rms = fits[0].summary()["rms_inlier_px"]
        if fits[0].score <= rotation.score and static_rms < config.static_rms_fraction * np.hypot(width, height):
            wanted = ("static", "rotation")
    if "translating" in wanted:
        focals = [f for f in (f_h, rotation.focal_px) if f is not None and 0.05 * width < f < 50 * width]
        focals += [k * width for k in config.focal_factors]
        fits += _translating_fits(obs, focals, rotation, cx, cy, config, timings)
    if not fits:
        raise InputError(f"--config.solver.motion {config.motion}: no {config.motion} reconstruction could be "
                         "started from these tracks; use --config.solver.motion auto")
    var = score_fits(fits, config.outlier_sigmas)
    eligible = _eligible(fits, var, config, obs)

    def complete(top: ModelFit) -> tuple[list[ModelFit], float, list[ModelFit]]:
        """The fits with ``top`` completed (its full adjustment), scored and screened again."""
        tic = time.perf_counter()
        refined = _fit_translating(top.rec, top.valid, obs, config, top.init, top.focal_init, rounds=3,
                                   max_iterations=config.final_iterations)
        refined.extra, refined.completed = top.extra, True
        timings["bundle_adjustment"] = timings.get("bundle_adjustment", 0.0) + time.perf_counter() - tic
        done = [refined if f is top else f for f in fits]
        var = score_fits(done, config.outlier_sigmas)
        return done, var, _eligible(done, var, config, obs)

    screened = [f for f in near_best(eligible, config.close_score_fraction) if f.name == "translating"]
    if screened:  # the preferred near-best screened translating fit, completed, then judged again
        fits, var, eligible = complete(preferred_fit(screened, config.tie_inlier_share_margin))
    best = choose_fit(eligible, config.close_score_fraction, config.tie_inlier_share_margin)
    while best.name == "translating" and not best.completed:  # another screened fit won: complete it too
        fits, var, eligible = complete(best)
        best = choose_fit(eligible, config.close_score_fraction, config.tie_inlier_share_margin)
    per_model = {}
    for f in sorted(eligible, key=lambda f: f.score):
        per_model.setdefault(f.name, f)
    ranked = sorted(per_model.values(), key=lambda f: f.score)
    choice = ", ".join(f"{f.name} {f.score:.0f}" for f in ranked)
    rule = "forced" if config.motion != "auto" else (
        f"lowest score wins; within {config.close_score_fraction:.0%}, the simpler model, then an inlier share "
        f"over {config.tie_inlier_share_margin:.0%} larger")
    why = f"model selection ({rule}): {choice}"
    warning = ""
    if len(ranked) > 1 and ranked[1].score - ranked[0].score < config.close_score_fraction * abs(ranked[0].score):
        warning = (f"{ranked[0].name} and {ranked[1].name} score within {config.close_score_fraction:.0%} "
                   f"({ranked[0].score:.0f} vs {ranked[1].score:.0f}): the motion is ambiguous, {best.name} kept as "
                   "the simpler model; check the result or force a model with --config.solver.motion")
    warning = "; ".join(w for w in (warning, parallax_floor_warning(fits, best, var, config, n)) if w)
    share = float(best.inlier.mean())
    if share < config.min_inlier_share:
        warning = "; ".join(w for w in (warning, (
            f"only {share:.0%} of the track observations fit the chosen {best.name} model: the tracks are "
            "unreliable (too short, or mismatched across large motions); check tracks.png")) if w)
    if best.frames_explained < n:
        warning = "; ".join(w for w in (warning, (
            f"{n - best.frames_explained} frame(s) have fewer than {config.min_frame_inliers} inlier observations "
            "under the chosen model: their poses are not supported by the tracks; check tracks.png")) if w)
    models = [f.summary() for f in fits]
    hypotheses = [{"model": f.name, "focal_init": f.focal_init, "focal_final": f.focal_px, "cost": f.cost}
                  for f in fits if f.name != "static"]
    if best.name == "static":
        return _static_result(obs, width, height, config, _track_motion_px(obs), timings, models=models,
                              why=why, warning=warning)
    tic = time.perf_counter()
    rec, inlier, err = best.rec, best.inlier, best.err
    if best.name == "rotation":
        valid = np.zeros(h, bool)
        valid[np.unique(obs.point)] = True
        # hand-held rotation: translations freed but pulled towards 0, kept when its score (3 more parameters a
        # frame) is lower than the pure rotation's
        held, held_inlier, held_err, _ = _rotation_adjust(rec, obs, valid, config, rounds=1)
        held_score = (float(np.minimum(held_err ** 2 / var, config.outlier_sigmas ** 2).sum())
                      + np.log(2 * len(held_err)) * (best.num_params + 3 * (n - 1)))
        hand_held = held_score < best.score
        if hand_held:
            rec, inlier, err = held, held_inlier, held_err
        valid = np.zeros(h, bool)
        valid[np.unique(obs.point[inlier])] = True
        message = ("rotation-dominant video: rotation-only model" + (", translations then regularised towards 0"
                                                                     if hand_held else "") + f"; {why}")
    else:
        valid = best.valid.copy()
        message = f"translating camera ({best.init}, focal from {best.focal_init:.0f} px); {why}"
    timings["bundle_adjustment"] = timings.get("bundle_adjustment", 0.0) + time.perf_counter() - tic
    valid &= np.bincount(obs.point[inlier], minlength=h) >= 2
    rec = _normalise_gauge(rec, valid)
    points = np.where(valid[:, None], rec.points, 0.0)
    return SolveResult(w2c=make_w2c(rec.R, rec.t), focal_px=float(rec.focal_px), k1=float(rec.k1), cx=cx, cy=cy,
                       points=points, point_valid=valid, obs_error_px=err, obs_inlier=inlier, motion=best.name,
                       message=message, timings_s=timings, hypotheses=hypotheses, models=models, warning=warning)


def _static_result(obs: Observations, width: int, height: int, config: SolverConfig, motion_px: float,
                   timings: dict, models: list | None = None, why: str = "", warning: str = "") -> SolveResult:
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
                       message=(f"static camera: tracks move {motion_px:.2f} px (median first-to-last); poses are the "
                                f"identity and the focal ({focal:.1f} px = {config.static_focal_factor} x width) is "
                                f"unobservable, so it is a nominal value" + (f"; {why}" if why else "")),
                       timings_s=timings, models=models or [], warning=warning)


def _rotation_from_rays(rays_cam: np.ndarray, dirs_world: np.ndarray) -> np.ndarray:
    """World-to-camera rotation ``[3, 3]`` that best turns unit directions ``dirs_world`` ``[K, 3]`` into the unit
    rays ``rays_cam`` ``[K, 3]`` (Kabsch)."""
    u, _, vt = np.linalg.svd(rays_cam.T @ dirs_world)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _register_sparse_frame(part: SolveResult, w2c_start: np.ndarray, uv: np.ndarray,
                           ids: np.ndarray) -> np.ndarray | None:
    """World-to-camera ``[4, 4]`` of one frame from its few observations ``uv`` [k, 2] of points ``ids`` [k] in the
    calibration ``part``, from ``w2c_start`` [4, 4]: PnP (4 points at least) for a translating camera, the rotation
    of its rays (2 at least) for a rotating one; None with too few points."""
    known = part.point_valid[ids]
    uv, ids = uv[known], ids[known]
    rays = np.concatenate([(uv - [part.cx, part.cy]) / part.focal_px, np.ones((len(uv), 1))], 1)  # [k, 3]
    if part.motion == "rotation" and len(ids) >= 2:
        dirs = part.points[ids] / np.linalg.norm(part.points[ids], axis=1, keepdims=True)
        R = _rotation_from_rays(rays / np.linalg.norm(rays, axis=1, keepdims=True), dirs)
        return make_w2c(R[None], np.zeros((1, 3)))[0]
    if part.motion == "translating" and len(ids) >= 4:
        import cv2

        rvec, tvec = cv2.Rodrigues(w2c_start[:3, :3])[0], w2c_start[:3, 3].reshape(3, 1).copy()
        ok, rvec, tvec = cv2.solvePnP(np.ascontiguousarray(part.points[ids]), np.ascontiguousarray(rays[:, :2]),
                                      np.eye(3), None, rvec, tvec, useExtrinsicGuess=True,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        if ok and np.isfinite(tvec).all():
            return make_w2c(cv2.Rodrigues(rvec)[0][None], tvec.reshape(1, 3))[0]
    return None


def solve_sparse_frames(obs: Observations, width: int, height: int, config: SolverConfig, min_points: int,
                        frame_names: list[str] | None = None, source: str = "tracks.npz") -> SolveResult:
    """:func:`solve` on the frames with at least ``min_points`` observations; each other frame is then registered
    on its own points (PnP on the calibrated points when the camera translates, the rotation of its rays when it
    rotates) or, with too few, gets the pose interpolated between its neighbours, and the warning names them. When
    fewer than half the frames (or 3) have enough points, an :class:`InputError` names the poor frames."""
    counts = np.bincount(obs.frame, minlength=obs.num_frames)
    poor = counts < min_points
    names = [frame_names[i] if frame_names is not None else str(i) for i in np.flatnonzero(poor)]
    shown = ", ".join(names[:10]) + (f" and {len(names) - 10} more" if len(names) > 10 else "")
    if not poor.any():
        return solve(obs, width, height, config)
    good = np.flatnonzero(~poor)
    if len(good) < max(3, obs.num_frames / 2):
        raise InputError(f"{source}: {len(names)} frame(s) have fewer than {min_points} tracked structural points "
                         f"({shown}); remove these frames (texture-less or fully masked) or loosen the SPE "
                         "thresholds")
    fmap = -np.ones(obs.num_frames, np.int64)
    fmap[good] = np.arange(len(good))
    in_good = fmap[obs.frame] >= 0
    sub = obs.subset(in_good)
    sub = Observations(fmap[sub.frame], sub.point, sub.uv, len(good), obs.num_points)
    part = solve(sub, width, height, config)
    R, t = np.repeat(np.eye(3)[None], obs.num_frames, 0), np.zeros((obs.num_frames, 3))
    R[good], t[good] = part.w2c[:, :3, :3], part.w2c[:, :3, 3]
    rec = Reconstruction(R, t, part.points, part.focal_px, part.k1, part.cx, part.cy)
    _interpolate_poses(rec, ~poor)
    w2c = make_w2c(rec.R, rec.t)
    registered = []
    for i in np.flatnonzero(poor):
        mine = obs.frame == i
        pose = _register_sparse_frame(part, w2c[i], obs.uv[mine], obs.point[mine])
        if pose is not None:
            w2c[i] = pose
            registered.append(i)
    part.w2c = w2c
    err = np.zeros(len(obs.frame))
    err[in_good] = part.obs_error_px
    inlier = np.zeros(len(obs.frame), bool)
    inlier[in_good] = part.obs_inlier
    rec = Reconstruction(w2c[:, :3, :3], w2c[:, :3, 3], part.points, part.focal_px, part.k1, part.cx, part.cy)
    uv, z = project(rec, obs)
    own = ~in_good & part.point_valid[obs.point]
    err[~in_good] = np.linalg.norm(uv - obs.uv, axis=1)[~in_good]
    inlier[own] = (err[own] < config.outlier_px) & (z[own] > 0)
    how = (f"{len(registered)} registered on their own points, {len(names) - len(registered)} interpolated "
           "between their neighbours" if part.motion != "static" else "static camera: identity poses")
    note = (f"{len(names)} frame(s) have fewer than {min_points} tracked structural points ({shown}): calibrated "
            f"without them, then {how}")
    part.obs_error_px, part.obs_inlier = err, inlier
    part.message = f"{part.message}; {note}"
    part.warning = "; ".join(w for w in (part.warning, note) if w)
    return part
