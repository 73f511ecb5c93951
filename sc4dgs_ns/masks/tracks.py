"""Which structural-point tracks move independently of the camera.

Two tests, both robust to a minority of moving tracks:

* :func:`epipolar_scores`: frame pairs ``gap`` apart, each fitted with a fundamental matrix and a homography
  (OpenCV MAGSAC); the homography is used where it explains as many tracks (rotation, planar scene, where the
  fundamental matrix is degenerate). A track's score is its median residual over the pairs.
* :func:`reprojection_scores`: given calibrated cameras, each track's RMS reprojection error after triangulating it
  from all its sightings, or as a point at infinity, whichever fits better (a distant background is static).

:func:`flag_outliers` turns scores into flags against a robust noise level of the whole set.
"""

from __future__ import annotations

import cv2
import numpy as np

from sc4dgs_ns.calib.initialise import triangulate

MIN_PAIR_POINTS = 15
"""Fewest shared tracks for a frame pair to be fitted."""


def _sightings(point_ids: np.ndarray, points_2d: np.ndarray) -> list[dict[int, np.ndarray]]:
    """Per frame: {point id: pixel [2]}."""
    return [{int(p): xy for p, xy in zip(ids[ids >= 0], pts[ids >= 0])} for ids, pts in zip(point_ids, points_2d)]


def sampson_px(F: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sampson distance [M] (pixels) of matches ``a`` -> ``b`` [M, 2] to the fundamental matrix ``F`` [3, 3]."""
    ah = np.concatenate([a, np.ones((len(a), 1))], 1)  # [M, 3]
    bh = np.concatenate([b, np.ones((len(b), 1))], 1)
    Fa, Ftb = ah @ F.T, bh @ F  # [M, 3]
    num = np.einsum("mi,mi->m", bh, Fa)
    den = Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Ftb[:, 0] ** 2 + Ftb[:, 1] ** 2
    return np.abs(num) / np.sqrt(np.maximum(den, 1e-18))


def transfer_px(H: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Transfer error [M] (pixels) of matches ``a`` -> ``b`` [M, 2] under the homography ``H`` [3, 3]."""
    ah = np.concatenate([a, np.ones((len(a), 1))], 1) @ H.T  # [M, 3]
    return np.linalg.norm(ah[:, :2] / np.where(np.abs(ah[:, 2:]) < 1e-12, 1e-12, ah[:, 2:]) - b, axis=1)


def _model_or_none(estimator, *args, **kwargs) -> np.ndarray | None:
    """The model an OpenCV robust estimator (``findFundamentalMat``, ``findHomography``) returns, or None where it
    finds none: OpenCV 4.10's USAC also fails an internal assertion on some degenerate point sets (seen on a
    synthetic crossing-object scene, s26 orbit room cross) instead of returning no model."""
    try:
        return estimator(*args, **kwargs)[0]
    except cv2.error:
        return None


def pair_residuals(a: np.ndarray, b: np.ndarray, inlier_px: float = 1.0) -> np.ndarray:
    """Residual [M] (pixels) of each match ``a`` -> ``b`` [M, 2] to the two-view geometry of the pair: the
    homography's transfer error where the homography keeps at least 95 % of the fundamental matrix's inliers, else
    the Sampson distance (NaN when neither can be fitted)."""
    F = _model_or_none(cv2.findFundamentalMat, a, b, cv2.USAC_MAGSAC, inlier_px, 0.999, 2000)
    H = _model_or_none(cv2.findHomography, a, b, cv2.USAC_MAGSAC, 2 * inlier_px, maxIters=2000, confidence=0.999)
    r_h = transfer_px(H, a, b) if H is not None else None
    r_f = sampson_px(F[:3], a, b) if F is not None and F.shape[0] >= 3 else None
    if r_h is None and r_f is None:
        return np.full(len(a), np.nan)
    if r_f is None or (r_h is not None and (r_h < 2 * inlier_px).sum() >= 0.95 * (r_f < inlier_px).sum()):
        return r_h
    return r_f


def epipolar_scores(point_ids: np.ndarray, points_2d: np.ndarray, num_points: int, gap: int) -> np.ndarray:
    """Median two-view residual [H] (pixels) of each track over the frame pairs (i, i + gap) that share at least
    :data:`MIN_PAIR_POINTS` tracks; NaN for a track in no such pair.

    Args:
        point_ids: [N, tau] track id per slot (-1 = empty). points_2d: [N, tau, 2] pixels.
    """
    cv2.setRNGSeed(0)
    seen = _sightings(point_ids, points_2d)
    gap = max(1, min(gap, len(seen) - 1))
    residuals: list[list[float]] = [[] for _ in range(num_points)]
    for i in range(len(seen) - gap):
        shared = sorted(seen[i].keys() & seen[i + gap].keys())
        if len(shared) < MIN_PAIR_POINTS:
            continue
        a = np.array([seen[i][p] for p in shared], np.float64)  # [M, 2]
        b = np.array([seen[i + gap][p] for p in shared], np.float64)
        for p, r in zip(shared, pair_residuals(a, b)):
            if np.isfinite(r):
                residuals[p].append(float(r))
    return np.array([np.median(r) if r else np.nan for r in residuals])


def triangulate_tracks(point_ids: np.ndarray, points_2d: np.ndarray, num_points: int, w2c: np.ndarray,
                       focal_px: float, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every track triangulated from all its sightings under the cameras ``w2c`` [N, 4, 4] (OpenCV) and the pinhole
    (focal_px, cx, cy): (points [H, 3] world, NaN for a track seen once; their RMS reprojection error [H] (pixels,
    inf where the point is behind a view that sees it, NaN for a track seen once); the RMS error [H] of the best
    point at infinity (pixels, NaN for a track seen once)).

    Args:
        point_ids: [N, tau] track id per slot (-1 = empty). points_2d: [N, tau, 2] pixels.
    """
    frame, slot = np.nonzero(point_ids >= 0)
    pid = point_ids[frame, slot]
    order = np.argsort(pid, kind="stable")
    frame, pid, uv = frame[order], pid[order], points_2d[frame[order], slot[order]].astype(np.float64)
    counts = np.bincount(pid, minlength=num_points)
    views = int(counts.max()) if len(counts) else 0
    points = np.full((num_points, 3), np.nan)
    err_tri, err_far = np.full(num_points, np.nan), np.full(num_points, np.nan)
    ids = np.flatnonzero(counts >= 2)
    if views < 2 or len(ids) == 0:
        return points, err_tri, err_far
    start = np.concatenate([[0], np.cumsum(counts)])[:-1]
    k = np.arange(len(pid)) - start[pid]  # [M] view slot within its track
    rays = np.zeros((num_points, views, 2))
    frames = np.zeros((num_points, views), np.int64)
    vis = np.zeros((num_points, views), bool)
    rays[pid, k], frames[pid, k], vis[pid, k] = (uv - [cx, cy]) / focal_px, frame, True
    rays, frames, vis = rays[ids], frames[ids], vis[ids]
    R, t = w2c[frames, :3, :3], w2c[frames, :3, 3]  # [P, V, 3, 3], [P, V, 3]
    X = triangulate(rays, R, t, vis)  # [P, 3]
    cam = np.einsum("pvij,pj->pvi", R, X) + t  # [P, V, 3]
    finite = np.isfinite(X).all(1)
    points[ids] = X
    err_tri[ids] = np.where(finite, _rms_px(cam, rays, vis, focal_px), np.inf)
    bearings = np.concatenate([rays, np.ones_like(rays[..., :1])], -1)
    bearings /= np.linalg.norm(bearings, axis=-1, keepdims=True)
    direction = np.einsum("pvji,pvj->pi", R, bearings * vis[..., None])  # [P, 3] mean world direction
    direction /= np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)
    err_far[ids] = _rms_px(np.einsum("pvij,pj->pvi", R, direction), rays, vis, focal_px)
    return points, err_tri, err_far


def parallax_inverse_depths(point_ids: np.ndarray, points_2d: np.ndarray, num_points: int, w2c: np.ndarray,
                            focal_px: float, cx: float, cy: float) -> np.ndarray:
    """The inverse depth [H] (camera units, NaN for a track seen once or only from its reference view's camera
    centre) each track's own parallax shows under the cameras ``w2c`` [N, 4, 4] (OpenCV) and the pinhole
    (focal_px, cx, cy): its sightings' distances from where the camera rotation alone takes its middle sighting,
    regressed (through 0) on ``focal_px`` x the length of the translation between the two views. A rotation-dominant
    calibration's points do not measure their depths (their translations are held near 0, a point's depth follows
    only from parallax above the noise); this does, without trusting the translations' directions (a regularised
    hand-held model's are weak). Two biases, both left in: the distance is never negative, so the noise reads as
    parallax (far tracks come out nearer: a larger static range, fewer false motion flags); and a translation along
    the viewing direction moves a pixel near the image centre less than its length says (such tracks come out
    farther).

    Args:
        point_ids: [N, tau] track id per slot (-1 = empty). points_2d: [N, tau, 2] pixels.
    """
    frame, slot = np.nonzero(point_ids >= 0)
    pid = point_ids[frame, slot]
    order = np.lexsort((frame, pid))
    frame, pid, uv = frame[order], pid[order], points_2d[frame[order], slot[order]].astype(np.float64)
    counts = np.bincount(pid, minlength=num_points)
    start = np.concatenate([[0], np.cumsum(counts)])[:-1]
    ref = (start + counts // 2)[pid]  # [M] each sighting's track's middle sighting
    R, t = w2c[:, :3, :3], w2c[:, :3, 3]
    R_rel = R[frame] @ np.transpose(R[frame[ref]], (0, 2, 1))  # [M, 3, 3] reference view -> this view
    t_rel = t[frame] - np.einsum("mij,mj->mi", R_rel, t[frame[ref]])  # [M, 3]
    ray = np.concatenate([(uv[ref] - [cx, cy]) / focal_px, np.ones((len(uv), 1))], 1)  # [M, 3]
    rotated = np.einsum("mij,mj->mi", R_rel, ray)
    z = np.where(np.abs(rotated[:, 2:]) < 1e-12, 1e-12, rotated[:, 2:])
    transferred = rotated[:, :2] / z * focal_px + [cx, cy]
    error = np.linalg.norm(uv - transferred, axis=1)  # [M] pixels
    baseline = focal_px * np.linalg.norm(t_rel, axis=1)  # [M] pixels per unit inverse depth
    numerator = np.bincount(pid, weights=error * baseline, minlength=num_points)
    denominator = np.bincount(pid, weights=baseline ** 2, minlength=num_points)
    return np.where((counts >= 2) & (denominator > 0), numerator / np.maximum(denominator, 1e-300), np.nan)


def reprojection_scores(point_ids: np.ndarray, points_2d: np.ndarray, num_points: int, w2c: np.ndarray,
                        focal_px: float, cx: float, cy: float) -> np.ndarray:
    """RMS reprojection error [H] (pixels) of every track under the cameras ``w2c`` [N, 4, 4] (OpenCV) and the
    pinhole (focal_px, cx, cy): the smaller of a point triangulated from all its sightings (in front of every view)
    and the best point at infinity (:func:`triangulate_tracks`); NaN for a track seen once."""
    _, err_tri, err_far = triangulate_tracks(point_ids, points_2d, num_points, w2c, focal_px, cx, cy)
    return np.fmin(err_tri, err_far)


def _rms_px(cam: np.ndarray, rays: np.ndarray, vis: np.ndarray, focal_px: float) -> np.ndarray:
    """RMS over the visible views [P] of the pixel distance between camera points ``cam`` [P, V, 3] (behind the
    camera: infinite error) and the observed normalised ``rays`` [P, V, 2]."""
    z = cam[..., 2:]
    proj = cam[..., :2] / np.where(np.abs(z) < 1e-12, 1e-12, z)
    err2 = np.where(vis, np.sum((proj - rays) ** 2, -1) * focal_px ** 2, 0.0)
    err2 = np.where(vis & (cam[..., 2] <= 0), np.inf, err2)
    return np.sqrt(err2.sum(1) / np.maximum(vis.sum(1), 1))


def flag_outliers(scores: np.ndarray, sigmas: float, min_px: float, reference: np.ndarray | None = None
                  ) -> tuple[np.ndarray, float]:
    """(flags [H] bool: ``scores`` [H] above the threshold, threshold in pixels). The threshold is
    ``max(min_px, sigmas x 1.4826 x median)`` of the finite scores of ``reference`` [H] bool (default all): the
    median of mostly static tracks is their noise level. NaN scores are never flagged."""
    pool = scores[np.isfinite(scores) & (reference if reference is not None else True)]
    sigma = 1.4826 * float(np.median(pool)) if len(pool) else 0.0
    threshold = max(min_px, sigmas * sigma)
    return np.nan_to_num(scores, nan=0.0) > threshold, threshold
