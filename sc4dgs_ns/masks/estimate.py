"""Estimate the motion masks of a video without learned weights: SPE without masks, tracks flagged as moving by
two-view geometry, then by the calibration's own reprojection errors (calibrate on the confident-static tracks,
flag what the cameras do not explain, repeat), then densified to pixel masks by optical flow checked against the
calibrated cameras (:mod:`sc4dgs_ns.masks.dense`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.geometry import intrinsics_matrix
from sc4dgs_ns.masks.dense import densify_masks, refit_passes
from sc4dgs_ns.masks.tracks import (epipolar_scores, flag_outliers, parallax_inverse_depths, reprojection_scores,
                                    triangulate_tracks)

if TYPE_CHECKING:
    from sc4dgs_ns.calib.solve import SolveResult
    from sc4dgs_ns.masks.config import MaskEstimatorConfig
    from sc4dgs_ns.calib.config import CalibrationConfig
    from sc4dgs_ns.frames import Frames


@dataclass
class EstimatedMasks:
    masks: np.ndarray  # [N, H, W] bool, True = moving
    moving_tracks: np.ndarray  # [H_tracks] bool: tracks of the unmasked SPE flagged as moving
    stats: dict = field(default_factory=dict)
    calibration_masks: np.ndarray | None = None  # [N, H, W] bool: the masks for the calibration (None: ``masks``)


def drop_tracks(tracks: dict, drop: np.ndarray) -> tuple[dict, np.ndarray]:
    """``tracks`` (arrays of tracks.npz) without the tracks ``drop`` [H] bool, ids renumbered compactly; also the
    old id of each new one [H']."""
    kept = np.flatnonzero(~drop)
    new_id = np.full(len(drop) + 1, -1, np.int64)  # index -1 (empty slot) maps to -1
    new_id[kept] = np.arange(len(kept))
    ids = new_id[tracks["point_ids"]]
    points_2d = np.where((ids >= 0)[..., None], tracks["points_2d"], -1.0).astype(np.float32)
    return dict(tracks, point_ids=ids.astype(np.int32), points_2d=points_2d, num_points=len(kept)), kept


def max_inverse_depths(w2c: np.ndarray, points: np.ndarray, factor: float) -> np.ndarray:
    """Per frame [N]: ``factor`` / the 0.5th-percentile depth of the static points ``points`` [P, 3] in front of the
    camera (0 where none: only points at infinity are static there)."""
    cam = np.einsum("nij,pj->npi", w2c[:, :3, :3], points) + w2c[:, None, :3, 3]  # [N, P, 3]
    out = np.zeros(len(w2c))
    for i, z in enumerate(cam[..., 2]):
        z = z[z > 0]
        if len(z):
            out[i] = factor / max(float(np.percentile(z, 0.5)), 1e-9)
    return out


def calibrate_without(tracks: dict, drop: np.ndarray, config: CalibrationConfig
                       ) -> tuple[SolveResult, np.ndarray, np.ndarray]:
    """Calibrate ``tracks`` (``H`` of them) without the tracks ``drop`` [H] bool (default solver, trying
    :attr:`MaskEstimatorConfig.intermediate_extra_starts` extra translating starts). Returns (the result, the ids
    of the tracks it used [H'], the reprojection score of every track [H])."""
    from sc4dgs_ns.calib.pipeline import solve_tracks

    static_tracks, kept = drop_tracks(tracks, drop)
    settings = config.masks_estimator
    solver = replace(config.solver, extra_translating_starts=settings.intermediate_extra_starts,
                     extra_start_share_margin=settings.intermediate_share_margin)
    try:
        result, _ = solve_tracks(static_tracks, replace(config, mode="default", solver=solver),
                                 source="motion-mask estimation")
    except InputError as exc:
        raise InputError(f"{exc} [after removing {int(drop.sum())} tracks flagged as moving by the motion-mask "
                         "estimation; give masks/ or pass --config.masks none]") from None
    errors = reprojection_scores(tracks["point_ids"], tracks["points_2d"], int(tracks["num_points"]), result.w2c,
                                 result.focal_px, result.cx, result.cy)
    return result, kept, errors


def used_tracks(calibration: tuple, num_tracks: int) -> np.ndarray:
    """[H] bool: the tracks whose points a calibration (:func:`calibrate_without`'s triple) kept valid."""
    result, kept, _ = calibration
    used = np.zeros(num_tracks, bool)
    used[kept[result.point_valid]] = True
    return used


def error_ratio(a: tuple, b: tuple, tracks: np.ndarray) -> float:
    """How many times worse the calibration ``a`` explains the tracks ``tracks`` [H] bool than ``b`` does (both
    :func:`calibrate_without` triples; the median reprojection scores over the tracks scored by both); NaN where
    there is none."""
    both = tracks & np.isfinite(a[2]) & np.isfinite(b[2])
    if not both.any():
        return float("nan")
    return float(np.median(a[2][both]) / max(float(np.median(b[2][both])), 1e-12))


def check_with_confident_tracks(tracks: dict, moving: np.ndarray, two_view: np.ndarray, first: tuple,
                                config: CalibrationConfig) -> tuple[tuple, dict]:
    """The first calibration ``first`` (:func:`calibrate_without` of the tracks not ``moving`` [H]), or the one on
    the confident-static tracks alone (two-view residual ``two_view`` [H] at most
    :attr:`MaskEstimatorConfig.confident_quantile` of the unflagged tracks') where ``first`` explains those
    tracks :attr:`MaskEstimatorConfig.confident_error_ratio` times worse than it: the other tracks then bend the
    cameras (a moving object before a plane, which the two-view screening cannot flag). Returns (the calibration
    to go on with, stats)."""
    settings = config.masks_estimator
    pool = ~moving & np.isfinite(two_view)
    if settings.confident_quantile <= 0 or not pool.any():
        return first, {}
    confident = pool & (two_view <= np.quantile(two_view[pool], settings.confident_quantile))
    try:
        second = calibrate_without(tracks, ~confident, config)
    except InputError:  # too few confident tracks to calibrate on: nothing to check against
        return first, {"confident_tracks": int(confident.sum()), "confident_calibration": "failed"}
    ratio = error_ratio(first, second, used_tracks(second, len(moving)))
    if not np.isfinite(ratio):
        return first, {"confident_tracks": int(confident.sum()), "confident_calibration": "no common tracks"}
    replaced = ratio > settings.confident_error_ratio
    return (second if replaced else first), {"confident_tracks": int(confident.sum()), "confident_error_ratio": ratio,
                                             "confident_calibration": "used" if replaced else "agrees"}


def flag_moving_tracks(tracks: dict, config: CalibrationConfig, timings: dict | None = None
                       ) -> tuple[np.ndarray, SolveResult, np.ndarray, dict]:
    """The tracks (arrays of tracks.npz, ``H`` of them) that move independently of the camera: two-view screening,
    then ``calibration_rounds`` calibrations on the others, the first checked against the confident-static tracks
    (:func:`check_with_confident_tracks`), each later one kept only where it explains the tracks both used at most
    :attr:`MaskEstimatorConfig.round_error_ratio` times worse than the one before. Returns (moving [H] bool, the
    last calibration kept, the ids of the tracks it used [H'] (its point i is track ``kept[i]``), stats);
    ``timings`` gets the seconds."""
    settings = config.masks_estimator
    timings = timings if timings is not None else {}
    tic = time.perf_counter()
    num_tracks = int(tracks["num_points"])
    scores = epipolar_scores(tracks["point_ids"], tracks["points_2d"], num_tracks, settings.epipolar_gap_frames)
    moving, epipolar_threshold = flag_outliers(scores, settings.epipolar_sigmas, settings.epipolar_min_px)
    stats = {"num_tracks": num_tracks, "epipolar_flagged": int(moving.sum()),
             "epipolar_threshold_px": epipolar_threshold, "rounds": []}
    timings["epipolar"] = time.perf_counter() - tic
    tic = time.perf_counter()
    calibration, check = check_with_confident_tracks(tracks, moving, scores,
                                                     calibrate_without(tracks, moving, config), config)
    stats.update(check)
    for round_index in range(settings.calibration_rounds):
        result, kept, errors = calibration
        reference = used_tracks(calibration, num_tracks)
        flagged, threshold = flag_outliers(errors, settings.residual_sigmas, settings.min_residual_px, reference)
        stats["rounds"].append({"flagged": int(flagged.sum()), "threshold_px": threshold,
                                "motion": result.motion, "focal_px": result.focal_px})
        if np.array_equal(flagged, moving):
            break
        moving = flagged
        if round_index + 1 == settings.calibration_rounds:
            break
        candidate = calibrate_without(tracks, moving, config)
        ratio = error_ratio(candidate, calibration, reference & used_tracks(candidate, num_tracks))
        stats["rounds"][-1]["next_error_ratio"] = ratio if np.isfinite(ratio) else None  # None: no common track
        if ratio > settings.round_error_ratio:  # the next round fell into another basin: keep this one
            stats["rounds"][-1]["next_rejected"] = True
            break
        calibration = candidate
    timings["calibrate"] = time.perf_counter() - tic
    return moving, result, kept, stats


def static_range_points(tracks: dict, moving: np.ndarray, result: SolveResult, kept: np.ndarray,
                        threshold_px: float, settings: MaskEstimatorConfig) -> tuple[np.ndarray, int]:
    """The points [P, 3] (world) that set the static depth range of the dense stage, and how many of them are
    flagged tracks: the calibration ``result``'s valid points of the tracks ``kept`` not flagged in ``moving`` [H],
    and the flagged tracks consistent with a static point (:attr:`MaskEstimatorConfig.range_track_error_factor`;
    ``threshold_px`` is the flagging threshold)."""
    static_points = result.points[result.point_valid & ~moving[kept]]  # [P, 3] world
    if settings.range_track_error_factor <= 0 or not moving.any():
        return static_points, 0
    ids, num_tracks = tracks["point_ids"], int(tracks["num_points"])
    points, err_tri, _ = triangulate_tracks(ids, tracks["points_2d"], num_tracks, result.w2c, result.focal_px,
                                            result.cx, result.cy)
    views = np.bincount(ids[ids >= 0], minlength=num_tracks)  # [H]
    consistent = (moving & (views >= settings.range_track_min_views)
                  & (np.nan_to_num(err_tri, nan=np.inf) <= settings.range_track_error_factor * threshold_px))
    return np.concatenate([static_points, points[consistent]]), int(consistent.sum())


def rotation_max_inverse_depths(tracks: dict, moving: np.ndarray, result: SolveResult,
                                settings: MaskEstimatorConfig) -> np.ndarray:
    """Per frame [N], under a rotation-dominant calibration ``result``: ``rotation_parallax_factor`` x the
    99.5th percentile of the inverse depths that the parallax of the tracks not flagged in ``moving`` [H] and seen
    at least ``range_track_min_views`` times shows (:func:`parallax_inverse_depths`; 0 when no such track has a
    baseline). Such a calibration's points do not measure depth: on a rotate scene the nearest of them was 19x
    nearer than their median, stretching the static segment over a slow object's motion (bench/RESULTS.md issue
    10); the parallax of a short track is mostly noise over a small baseline. Tracks the calibration left out as
    outliers but that are not flagged count too. The same for every frame: the camera centre hardly moves."""
    ids = tracks["point_ids"]
    num_tracks = int(tracks["num_points"])
    rho = parallax_inverse_depths(ids, tracks["points_2d"], num_tracks, result.w2c, result.focal_px, result.cx,
                                  result.cy)
    views = np.bincount(ids[ids >= 0], minlength=num_tracks)
    rho = rho[~moving & np.isfinite(rho) & (views >= settings.range_track_min_views)]
    nearest = float(np.percentile(rho, 99.5)) if len(rho) else 0.0
    return np.full(len(result.w2c), settings.rotation_parallax_factor * nearest)


def misfit_shares(tracks: dict, kept: np.ndarray, result: SolveResult, tolerance_px: float) -> np.ndarray:
    """Per frame ``[N]``, the share of its sightings of the calibration's valid points (the tracks ``kept`` [H'] it
    was solved on, point i = track ``kept[i]``) that lie more than ``tolerance_px`` from their points' images or
    behind the camera (pinhole ``result.focal_px``, ``cx``, ``cy``; NaN, never misfit, with fewer than 6 sightings).
    A robust bundle adjustment that leaves one frame's pose off keeps it by treating that frame's few near points as
    outliers (s41 distant: 11 % on its frame 0; at most 3.1 % on every frame of 96 other scenes). Tracks flagged as
    moving after that calibration count too: the flagging marks those near static tracks moving by that very misfit
    (without them s41's frame 0 shows nothing); a mover the calibration absorbed can then mark its frames misfit,
    whose masks come from their neighbours."""
    point_of_track = np.full(int(tracks["num_points"]) + 1, -1, np.int64)  # index -1 (empty slot) maps to -1
    point_of_track[kept] = np.arange(len(kept))
    shares = np.full(len(result.w2c), np.nan)
    for i, pose in enumerate(result.w2c):
        ids = tracks["point_ids"][i]
        points = point_of_track[np.where(ids >= 0, ids, -1)]
        use = points >= 0
        use[use] = result.point_valid[points[use]]
        if use.sum() < 6:
            continue
        cam = result.points[points[use]] @ pose[:3, :3].T + pose[:3, 3]  # [S, 3]
        image = cam[:, :2] / np.maximum(cam[:, 2:], 1e-9) * result.focal_px + [result.cx, result.cy]
        miss = np.linalg.norm(image - tracks["points_2d"][i][use], axis=1)
        shares[i] = float(((cam[:, 2] <= 0) | (miss > tolerance_px)).mean())
    return shares


def dense_masks(rgb: np.ndarray, tracks: dict, moving: np.ndarray, result: SolveResult, kept: np.ndarray,
                settings: MaskEstimatorConfig, threshold_px: float, progress=None
                ) -> tuple[np.ndarray, dict, np.ndarray]:
    """Pixel masks [N, H, W] bool of the frames ``rgb`` [N, H, W, 3] from the calibration ``result`` of the static
    tracks ``kept`` and the flagged ``moving`` [H] tracks (:func:`flag_moving_tracks`, whose flagging threshold is
    ``threshold_px``), the dense stats and the masks for the calibration [N, H, W] bool (:func:`sc4dgs_ns.masks.
    dense.densify_masks`; no track seeds under a rotation-dominant calibration)."""
    K = intrinsics_matrix(result.focal_px, result.focal_px, result.cx, result.cy)
    if result.motion == "rotation":
        rho_max, range_flagged = rotation_max_inverse_depths(tracks, moving, result, settings), 0
        settings = replace(settings, track_seeds=False)  # the parallax of near static structure flags its tracks
    else:
        range_points, range_flagged = static_range_points(tracks, moving, result, kept, threshold_px, settings)
        rho_max = max_inverse_depths(result.w2c, range_points, settings.max_inverse_depth_factor)
    moving_xy = [tracks["points_2d"][i][(tracks["point_ids"][i] >= 0) & moving[np.maximum(tracks["point_ids"][i], 0)]]
                 for i in range(len(rgb))]
    misfit = misfit_shares(tracks, kept, result, 3 * threshold_px) > settings.max_misfit_fraction
    masks, stats, calibration_masks = densify_masks(rgb, result.w2c, K, rho_max, moving_xy, settings,
                                                    progress=progress, misfit=misfit)
    return masks, dict(stats, range_flagged_tracks=range_flagged), calibration_masks


def estimate_masks(frames: Frames, config: CalibrationConfig, progress: bool = False) -> EstimatedMasks:
    """Motion masks of ``frames`` (its own masks are ignored) with the settings ``config.masks_estimator``; SPE and
    the intermediate calibrations use ``config.spe`` and ``config.solver``."""
    from sc4dgs_ns.calib.pipeline import tracks_dict
    from sc4dgs_ns.spe.extract import extract_structural_points

    settings = config.masks_estimator
    timings: dict = {}
    tic = time.perf_counter()
    unmasked = replace(frames, masks=None)
    tracks = tracks_dict(extract_structural_points(unmasked, config.spe, progress=progress))
    timings["spe"] = time.perf_counter() - tic
    moving, result, kept, stats = flag_moving_tracks(tracks, config, timings)
    threshold_px = stats["rounds"][-1]["threshold_px"]
    tic = time.perf_counter()
    if progress:
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task("motion masks (optical flow)", total=len(frames) * (1 + refit_passes(settings)))
            masks, dense_stats, calibration_masks = dense_masks(frames.rgb, tracks, moving, result, kept, settings,
                                                                threshold_px, progress=lambda: bar.advance(task))
    else:
        masks, dense_stats, calibration_masks = dense_masks(frames.rgb, tracks, moving, result, kept, settings,
                                                            threshold_px)
    timings["dense"] = time.perf_counter() - tic
    stats.update(dense_stats, moving_tracks=int(moving.sum()), timings_s=timings)
    return EstimatedMasks(masks=masks, moving_tracks=moving, stats=stats, calibration_masks=calibration_masks)

