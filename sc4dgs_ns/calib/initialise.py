"""Initial cameras, points and focal hypotheses from 2D tracks, before the global bundle adjustment.

* :func:`tracks_to_observations` turns ``tracks.npz`` arrays into one row per (frame, point) sighting and rejects
  frames that cannot be calibrated (too few tracked points) with an :class:`InputError` naming them.
* :func:`motion_summary` chains inter-frame homographies and estimates the focal from them (``H ~ K R K^-1`` under
  rotation): the start of the rotation-only model (the camera model itself is chosen by fitting, in solve.py).
* :func:`initialise_incremental` (translating video): essential-matrix initial pair, sequential PnP registration
  along the video, multi-view triangulation and periodic bundle adjustment, for one focal hypothesis.
* :func:`initialise_rotation` (rotation-dominant video): rotations chained from homographies, points as far
  directions, refined by a rotation-only bundle adjustment.
* :func:`translations_from_rotations`: every translation and point at once, linear, for known rotations and focal
  (a restart for a translating fit whose translations stalled on the way from zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import minimize_scalar

from sc4dgs_ns.calib.config import IncrementalOptions
from sc4dgs_ns.calib.optimise import BundleOptions, Observations, Reconstruction, bundle_adjust
from sc4dgs_ns.errors import InputError


def tracks_to_observations(points_2d: np.ndarray, point_ids: np.ndarray, num_points: int,
                           frame_names: list[str] | None = None, min_points_per_frame: int = 8,
                           source: str = "tracks.npz") -> Observations:
    """``points_2d`` [N, tau, 2] + ``point_ids`` [N, tau] (-1 = empty) -> :class:`Observations`.

    Raises :class:`InputError` naming the frames with fewer than ``min_points_per_frame`` valid sightings.
    """
    points_2d = np.asarray(points_2d, dtype=np.float64)
    point_ids = np.asarray(point_ids)
    if points_2d.ndim != 3 or points_2d.shape[-1] != 2 or point_ids.shape != points_2d.shape[:2]:
        raise InputError(f"{source}: points_2d must be [N, tau, 2] and point_ids [N, tau] "
                         f"(got {points_2d.shape} and {point_ids.shape}); re-run SPE")
    valid = (point_ids >= 0) & np.isfinite(points_2d).all(-1) & (points_2d >= 0).all(-1)
    if (point_ids[valid] >= num_points).any():
        raise InputError(f"{source}: point_ids exceed num_points={num_points}; re-run SPE")
    n = len(point_ids)
    counts = valid.sum(1)
    bad = np.flatnonzero(counts < min_points_per_frame)
    if len(bad):
        names = [frame_names[i] if frame_names is not None else str(i) for i in bad]
        shown = ", ".join(names[:10]) + (f" and {len(names) - 10} more" if len(names) > 10 else "")
        raise InputError(f"{source}: {len(bad)} frame(s) have fewer than {min_points_per_frame} tracked structural "
                         f"points ({shown}); remove these frames (texture-less or fully masked) or loosen the SPE "
                         "thresholds")
    frame = np.nonzero(valid)[0]
    return Observations(frame=frame, point=point_ids[valid].astype(np.int64), uv=points_2d[valid],
                        num_frames=n, num_points=int(num_points))


def frame_table(obs: Observations) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame: (point ids [k] sorted, uv [k, 2])."""
    order = np.lexsort((obs.point, obs.frame))
    frame, point, uv = obs.frame[order], obs.point[order], obs.uv[order]
    splits = np.searchsorted(frame, np.arange(obs.num_frames + 1))
    return [(point[a:b], uv[a:b]) for a, b in zip(splits[:-1], splits[1:])]


def common(table, i: int, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points seen in frames i and j: ids [k], uv_i [k, 2], uv_j [k, 2]."""
    ids, ia, ja = np.intersect1d(table[i][0], table[j][0], assume_unique=True, return_indices=True)
    return ids, table[i][1][ia], table[j][1][ja]


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """Closest rotation [3, 3] to ``M`` [3, 3] (Frobenius)."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1, 1, -1]) @ Vt
    return R


def _rotation_residual(H: np.ndarray, f: float) -> float:
    """How far ``K^-1 H K`` (pixels centred on the principal point) is from a rotation, for focal ``f``."""
    K = np.diag([f, f, 1.0])
    M = np.linalg.inv(K) @ H @ K
    d = np.cbrt(np.linalg.det(M))
    if abs(d) < 1e-12:
        return 10.0
    M = M / d
    return float(np.linalg.norm(M - nearest_rotation(M)))


@dataclass
class MotionSummary:
    """How the camera moves, measured on the tracks (no calibration needed)."""

    pairs: list[tuple[int, int]]  # frame pairs with a homography
    homographies: list[np.ndarray]  # [3, 3] each, on pixels centred on the principal point, i -> j
    homography_inlier_ratio: float  # median fraction of matches explained by the homographies
    median_motion_px: float  # median over pairs of the median track displacement
    max_motion_px: float  # largest per-pair median displacement over the video
    focal_from_homographies: float | None  # rotation-model focal estimate (None when the motion gives none)


def motion_summary(table, width: int, height: int, cx: float, cy: float, step: int = 1,
                   threshold_px: float = 1.5, seed: int = 0) -> MotionSummary:
    """Homographies between frames ``step`` apart along the video and a rotation-model focal estimate."""
    cv2.setRNGSeed(seed)
    n = len(table)
    pairs, Hs, ratios, motions = [], [], [], []
    for i in range(0, n - 1, max(step, 1)):
        j = min(i + max(step, 1), n - 1)
        _, a, b = common(table, i, j)
        if len(a) < 8:
            continue
        a0, b0 = a - [cx, cy], b - [cx, cy]
        motions.append(float(np.median(np.linalg.norm(b - a, axis=1))))
        H, mask = cv2.findHomography(a0, b0, cv2.RANSAC, threshold_px, maxIters=500, confidence=0.999)
        if H is None:
            continue
        pairs.append((i, j))
        Hs.append(H)
        ratios.append(float(mask.mean()))
    focal = None
    rotating = [H for H in Hs if np.linalg.norm(H / H[2, 2] - np.eye(3)) > 1e-3]
    if rotating:
        def cost(log_f: float) -> float:
            return float(np.mean([_rotation_residual(H, np.exp(log_f)) for H in rotating]))

        diag = float(np.hypot(width, height))
        grid = np.log(np.geomspace(0.2 * diag, 5 * diag, 40))
        best = grid[int(np.argmin([cost(g) for g in grid]))]
        res = minimize_scalar(cost, bounds=(best - 0.1, best + 0.1), method="bounded")
        focal = float(np.exp(res.x))
    return MotionSummary(pairs, Hs, float(np.median(ratios)) if ratios else 0.0,
                         float(np.median(motions)) if motions else 0.0, float(np.max(motions)) if motions else 0.0,
                         focal)


def triangulate(rays: np.ndarray, R: np.ndarray, t: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear multi-view triangulation of P points from normalised image coordinates.

    Args:
        rays: [P, V, 2] normalised coordinates ((u - cx) / f, (v - cy) / f) per point and view.
        R, t: [P, V, 3, 3], [P, V, 3] world-to-camera of each view.
        valid: [P, V] which views see the point (others are ignored).

    Returns:
        [P, 3] world points.
    """
    Pm = np.concatenate([R, t[..., None]], -1)  # [P, V, 3, 4]
    rows_x = rays[..., 0:1] * Pm[..., 2, :] - Pm[..., 0, :]
    rows_y = rays[..., 1:2] * Pm[..., 2, :] - Pm[..., 1, :]
    A = np.concatenate([rows_x, rows_y], 1) * np.concatenate([valid, valid], 1)[..., None]  # [P, 2V, 4]
    _, _, Vt = np.linalg.svd(A, full_matrices=False)
    X = Vt[:, -1]
    return X[:, :3] / np.where(np.abs(X[:, 3:]) < 1e-12, 1e-12, X[:, 3:])


def _angles_deg(R: np.ndarray, t: np.ndarray, X: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Largest angle [P] between the rays of each point's valid views (degrees)."""
    centres = -np.einsum("pvji,pvj->pvi", R, t)  # [P, V, 3]
    d = X[:, None] - centres
    d /= np.linalg.norm(d, axis=-1, keepdims=True) + 1e-12
    cos = np.einsum("pvi,pwi->pvw", d, d)
    cos = np.where(valid[:, :, None] & valid[:, None, :], cos, 1.0)
    return np.degrees(np.arccos(np.clip(cos.min((1, 2)), -1, 1)))


def _subset_ba(rec: Reconstruction, obs: Observations, frames: np.ndarray, points: np.ndarray,
               options: BundleOptions) -> Reconstruction:
    """Bundle-adjust only ``frames`` [n] bool and ``points`` [H] bool (others untouched)."""
    keep = frames[obs.frame] & points[obs.point]
    sub = obs.subset(keep)
    fidx, pidx = np.flatnonzero(frames), np.flatnonzero(points)
    fmap, pmap = -np.ones(len(frames), np.int64), -np.ones(len(points), np.int64)
    fmap[fidx], pmap[pidx] = np.arange(len(fidx)), np.arange(len(pidx))
    sub = Observations(fmap[sub.frame], pmap[sub.point], sub.uv, len(fidx), len(pidx))
    local = Reconstruction(rec.R[fidx], rec.t[fidx], rec.points[pidx], rec.focal_px, rec.k1, rec.cx, rec.cy)
    out, _ = bundle_adjust(local, sub, options)
    rec = rec.copy()
    rec.R[fidx], rec.t[fidx], rec.points[pidx], rec.focal_px, rec.k1 = out.R, out.t, out.points, out.focal_px, out.k1
    return rec


def choose_initial_pair(table, focal: float, cx: float, cy: float, options: IncrementalOptions):
    """Best-scoring pair (inliers x capped parallax) with its relative pose; None when no pair has parallax."""
    n = len(table)
    step = max(1, n // 40)
    best, best_score = None, 0.0
    for a in sorted({0, n // 4, n // 2}):
        for b in range(a + step, n, step):
            ids, ua, ub = common(table, a, b)
            if len(ids) < options.min_common:
                break
            na, nb = (ua - [cx, cy]) / focal, (ub - [cx, cy]) / focal
            E, mask = cv2.findEssentialMat(na, nb, np.eye(3), cv2.RANSAC, 0.999, 1.0 / focal)
            if E is None or E.shape != (3, 3):
                continue
            _, R, t, mask = cv2.recoverPose(E, na, nb, np.eye(3), mask=mask)
            inl = mask.ravel() > 0
            if inl.sum() < options.min_common // 2:
                continue
            Rs = np.stack([np.eye(3), R])[None].repeat(inl.sum(), 0)
            ts = np.stack([np.zeros(3), t.ravel()])[None].repeat(inl.sum(), 0)
            rays = np.stack([na[inl], nb[inl]], 1)
            valid = np.ones((inl.sum(), 2), bool)
            X = triangulate(rays, Rs, ts, valid)
            angle = float(np.median(_angles_deg(Rs, ts, X, valid)))
            score = inl.sum() * min(angle, options.target_angle_deg)
            if score > best_score:
                best, best_score = (a, b, R, t.ravel(), angle), score
    return best


def initialise_incremental(obs: Observations, focal: float, cx: float, cy: float,
                           options: IncrementalOptions, refine_focal: bool = True):
    """Cameras + points for one focal hypothesis by sequential registration; None if no initial pair exists.

    Returns ``(reconstruction, registered [N] bool, triangulated [H] bool, initial-pair parallax in degrees)``.
    """
    cv2.setRNGSeed(options.seed)
    table = frame_table(obs)
    n, h = obs.num_frames, obs.num_points
    pair = choose_initial_pair(table, focal, cx, cy, options)
    if pair is None:
        return None
    a, b, R_ab, t_ab, angle = pair
    R = np.repeat(np.eye(3)[None], n, 0)
    t = np.zeros((n, 3))
    R[b], t[b] = R_ab, t_ab
    rec = Reconstruction(R, t, np.zeros((h, 3)), focal, 0.0, cx, cy)
    registered = np.zeros(n, bool)
    registered[[a, b]] = True
    triangulated = np.zeros(h, bool)
    obs_by_point = point_table(obs)
    _triangulate_new(rec, obs_by_point, np.unique(np.concatenate([table[a][0], table[b][0]])), registered,
                     triangulated, options)
    ba = BundleOptions(refine_focal=refine_focal, max_iterations=options.ba_iterations, loss="huber",
                       loss_scale_px=2.0)
    rec = _subset_ba(rec, obs, registered, triangulated, ba)
    last_ba = 2
    order = list(range(b + 1, n)) + list(range(a - 1, -1, -1)) + list(range(a + 1, b))
    pending = []
    for i in order:
        if not register_frame(rec, table, i, registered, triangulated, options):
            pending.append(i)
            continue
        registered[i] = True
        _triangulate_new(rec, obs_by_point, table[i][0], registered, triangulated, options)
        if registered.sum() >= options.ba_growth * last_ba:
            rec = _subset_ba(rec, obs, registered, triangulated, ba)
            last_ba = int(registered.sum())
    for i in pending:  # second chance once more points exist; else the nearest registered pose
        if register_frame(rec, table, i, registered, triangulated, options):
            registered[i] = True
            _triangulate_new(rec, obs_by_point, table[i][0], registered, triangulated, options)
    for i in np.flatnonzero(~registered):
        j = np.flatnonzero(registered)[np.argmin(np.abs(np.flatnonzero(registered) - i))]
        rec.R[i], rec.t[i] = rec.R[j], rec.t[j]
    rec = _subset_ba(rec, obs, np.ones(n, bool), triangulated, ba)
    return rec, registered, triangulated, angle


def point_table(obs: Observations) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per point: (frames [k], uv [k, 2])."""
    order = np.argsort(obs.point, kind="stable")
    point, frame, uv = obs.point[order], obs.frame[order], obs.uv[order]
    splits = np.searchsorted(point, np.arange(obs.num_points + 1))
    return [(frame[a:b], uv[a:b]) for a, b in zip(splits[:-1], splits[1:])]


def register_frame(rec: Reconstruction, table, i: int, registered: np.ndarray, triangulated: np.ndarray,
              options: IncrementalOptions) -> bool:
    """PnP-RANSAC of frame ``i`` on the triangulated points it sees (pose written into ``rec``)."""
    ids, uv = table[i]
    known = triangulated[ids]
    if known.sum() < 6:
        return False
    f = rec.focal_px
    img = (uv[known] - [rec.cx, rec.cy]) / f
    obj = rec.points[ids[known]]
    reg = np.flatnonzero(registered)
    j = reg[np.argmin(np.abs(reg - i))]
    rvec, _ = cv2.Rodrigues(rec.R[j])
    tvec = rec.t[j].copy().reshape(3, 1)
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(obj, img, np.eye(3), None, rvec, tvec, useExtrinsicGuess=True,
                                                 iterationsCount=200, reprojectionError=options.pnp_threshold_px / f,
                                                 confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or inliers is None or len(inliers) < 6:
        return False
    inl = inliers.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], np.eye(3), None, rvec, tvec)
    rec.R[i] = cv2.Rodrigues(rvec)[0]
    rec.t[i] = tvec.ravel()
    return True


def _triangulate_new(rec: Reconstruction, obs_by_point, candidates: np.ndarray, registered: np.ndarray,
                     triangulated: np.ndarray, options: IncrementalOptions) -> None:
    """Triangulate the untriangulated ``candidates`` seen by >= 2 registered frames (written into ``rec``)."""
    cand = [p for p in candidates if not triangulated[p] and registered[obs_by_point[p][0]].sum() >= 2]
    if not cand:
        return
    views = [obs_by_point[p][0][registered[obs_by_point[p][0]]] for p in cand]
    uvs = [obs_by_point[p][1][registered[obs_by_point[p][0]]] for p in cand]
    v_max = max(len(v) for v in views)
    P = len(cand)
    frames = np.zeros((P, v_max), np.int64)
    rays = np.zeros((P, v_max, 2))
    valid = np.zeros((P, v_max), bool)
    for k, (v, uv) in enumerate(zip(views, uvs)):
        frames[k, : len(v)], rays[k, : len(v)], valid[k, : len(v)] = v, (uv - [rec.cx, rec.cy]) / rec.focal_px, True
    R, t = rec.R[frames], rec.t[frames]
    X = triangulate(rays, R, t, valid)
    cam = np.einsum("pvij,pj->pvi", R, X) + t
    z = cam[..., 2]
    proj = cam[..., :2] / np.where(np.abs(z) < 1e-9, 1e-9, z)[..., None]
    err = np.linalg.norm(proj - rays, axis=-1) * rec.focal_px
    good = (np.where(valid, z, 1.0) > 0).all(1) & (np.where(valid, err, 0.0) < options.max_reprojection_px).all(1)
    good &= _angles_deg(R, t, X, valid) >= options.min_triangulation_angle_deg
    ids = np.asarray(cand)[good]
    rec.points[ids] = X[good]
    triangulated[ids] = True


def initialise_rotation(obs: Observations, summary: MotionSummary, focal: float, cx: float, cy: float,
                        iterations: int = 30) -> Reconstruction:
    """Rotation-only model: rotations chained from the homographies, points along their mean viewing ray at unit
    depth, then a rotation-only bundle adjustment of rotations, directions and the focal."""
    n = obs.num_frames
    K = np.diag([focal, focal, 1.0])
    Kinv = np.linalg.inv(K)
    R = np.repeat(np.eye(3)[None], n, 0)
    rel = {i: (j, nearest_rotation(Kinv @ H @ K)) for (i, j), H in zip(summary.pairs, summary.homographies)}
    for i in range(1, n):
        prev = max((k for k in rel if rel[k][0] == i), default=None)
        R[i] = rel[prev][1] @ R[prev] if prev is not None else R[i - 1]
    rays = np.concatenate([(obs.uv - [cx, cy]) / focal, np.ones((len(obs.uv), 1))], 1)
    world = np.einsum("mji,mj->mi", R[obs.frame], rays / np.linalg.norm(rays, axis=1, keepdims=True))
    dirs = np.zeros((obs.num_points, 3))
    np.add.at(dirs, obs.point, world)
    norm = np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs = np.where(norm > 0, dirs / np.maximum(norm, 1e-12), [0.0, 0.0, 1.0])
    rec = Reconstruction(R, np.zeros((n, 3)), dirs, focal, 0.0, cx, cy)
    rec, _ = bundle_adjust(rec, obs, BundleOptions(refine_translation=False, max_iterations=iterations,
                                                   loss="huber", loss_scale_px=2.0))
    return rec


def translations_from_rotations(R: np.ndarray, focal_px: float, cx: float, cy: float, obs: Observations,
                                keep: np.ndarray, iterations: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Translations and points for known world-to-camera rotations, all at once, by linear least squares.

    Each sighting (u, v) of point X in frame i asks ``p = R_i X + t_i`` to lie on its viewing ray: ``p_x - x p_z =
    0`` and ``p_y - y p_z = 0`` with ``(x, y) = ((u - cx) / f, (v - cy) / f)``. The points are eliminated per point
    (Schur complement), frame 0's translation is fixed at 0 (the gauge) and the rest is the eigenvector of the least
    eigenvalue (unit norm: the scale), its sign the one that puts most sightings in front of their cameras. The
    residuals are depth x reprojection error, so ``iterations`` rounds reweight each sighting by 1 / its depth.

    Args:
        R: [N, 3, 3] world-to-camera rotations.
        focal_px, cx, cy: intrinsics (pixels, pixel-centre convention).
        obs: the sightings.
        keep: [M] bool, the sightings used (e.g. a fit's inliers).
        iterations: solves, each reweighting by the depths of the one before.

    Returns:
        (t [N, 3] world-to-camera translations, points [H, 3]; 0 for points without a kept sighting).
    """
    n, h = obs.num_frames, obs.num_points
    frame, point, uv = obs.frame[keep], obs.point[keep], obs.uv[keep]
    x, y = (uv[:, 0] - cx) / focal_px, (uv[:, 1] - cy) / focal_px
    one, zero = np.ones_like(x), np.zeros_like(x)
    A0 = np.stack([np.stack([one, zero, -x], 1), np.stack([zero, one, -y], 1)], 1)  # [M, 2, 3]
    order = np.argsort(point, kind="stable")
    starts = np.searchsorted(point[order], np.arange(h + 1))
    count = np.diff(starts)[point[order]]  # [M] sightings of each sorted sighting's point
    left = np.repeat(order, count)  # every (sighting, sighting of the same point) pair
    offset = np.arange(len(left)) - np.repeat(np.cumsum(count) - count, count)
    right = order[np.repeat(starts[point[order]], count) + offset]
    R_seen = R[frame]  # [M, 3, 3]
    weight = np.ones(len(frame))
    t, points = np.zeros((n, 3)), np.zeros((h, 3))
    for _ in range(iterations):
        A = A0 * weight[:, None, None]
        AR = np.einsum("mkc,mcd->mkd", A, R_seen)  # [M, 2, 3] the rows' coefficients of the point
        C = np.einsum("mkc,mkd->mcd", AR, A)  # [M, 3, 3] point-translation coupling
        Txx = np.zeros((h, 3, 3))
        np.add.at(Txx, point, np.einsum("mkc,mkd->mcd", AR, AR))
        ridge = 1e-9 * np.trace(Txx, axis1=1, axis2=2)[:, None, None] * np.eye(3) + 1e-12 * np.eye(3)
        Txx_inv = np.linalg.inv(Txx + ridge)  # [H, 3, 3]
        S = np.zeros((n, 3, n, 3))
        np.add.at(S, (frame, slice(None), frame), np.einsum("mkc,mkd->mcd", A, A))
        pair = np.einsum("pcd,pce,pef->pdf", C[left], Txx_inv[point[left]], C[right])  # [pairs, 3, 3]
        np.add.at(S, (frame[left], slice(None), frame[right]), -pair)
        S = S.reshape(3 * n, 3 * n)[3:, 3:]
        _, vectors = np.linalg.eigh(0.5 * (S + S.T))
        t = np.concatenate([np.zeros(3), vectors[:, 0]]).reshape(n, 3)
        coupling = np.zeros((h, 3))
        np.add.at(coupling, point, np.einsum("mcd,md->mc", C, t[frame]))
        points = -np.einsum("hcd,hd->hc", Txx_inv, coupling)
        depth = np.einsum("mij,mj->mi", R_seen, points[point])[:, 2] + t[frame, 2]
        if (depth > 0).mean() < 0.5:
            t, points, depth = -t, -points, -depth
        weight = 1.0 / np.maximum(np.abs(depth), max(float(np.percentile(np.abs(depth), 5)), 1e-12))
    return t, points
