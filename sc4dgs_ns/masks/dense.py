"""Per-frame pixel motion masks from optical flow checked against calibrated cameras.

For a pixel ``x`` of frame i and a static 3D point at inverse depth ``rho`` (camera i), its image in frame j is
``p(rho) = pi(K (R K^-1 x~ + rho t))`` with ``(R, t)`` the pose of j relative to i: as ``rho`` runs from 0 (at
infinity) to the largest static inverse depth it traces a segment of the image. The background residual of the
flow ``x -> y`` is the distance from ``y`` to that segment (:func:`background_residual_px`): zero for any static
depth, also under a pure rotation (the segment is a point). Each frame is compared with the frames 1, 2, 4, ...
gaps before and after it (the smaller residual of the two directions; the largest over the gaps, a long gap
believed only as far as the shorter one supports it: :func:`combine_gaps`), with each pair's translation direction
refitted to its flow (:func:`refit_translation_direction`; after a first pass, again without the pixels it marked
moving) and, where the two frames' brightness differs (a
lighting or exposure change, :func:`brightness_gain`), the flow computed again, and the appearance checks below
made, with the other frame scaled to match. At the shortest gap, where both directions' flows are
reliable, the residual is also at least a weight x how far the two flows are from one static depth (the distance
includes each flow's miss of its own segment; :func:`depth_consistency_px`: an object moving
along the epipolar lines fits each pair by a wrong depth, but not both by the same one), unless one static depth
matches both frames' appearance about as well as the flows do (:func:`joint_static_photometric_error`: a flow
dragged at an occlusion edge). A region where, in many pixels, a static depth explains
the appearance clearly better than the flow does (:func:`static_photometric_error`) is a flow error and is dropped
(:func:`drop_static_explained`). Regions above the threshold are kept where they persist from frame to frame
(:func:`persistent_regions`), are strong, or hold a seed (flagged tracks, unless the calibration is a rotation),
carried along by the flow from frame to frame, voted over time, snapped to the colour edges
(:func:`refine_boundary`; for the masks written, not more than a few pixels into what fits a static point in every
comparison, :func:`quiet_pixels`) and held through the frames where they vanish, each moved as one piece
(:func:`carry_regions`), for longer where tracks flagged as moving still mark them or their residual stays above a
weak level (:func:`hold_masks`) (:func:`densify_masks`). The snapping and holding run a second time within a
narrower band, and with GrabCut free to go into the quiet pixels, for the masks the calibration uses.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from typing import Callable

import cv2
import numpy as np

from sc4dgs_ns.geometry import pixel_centres
from sc4dgs_ns.masks.config import MaskEstimatorConfig

MIN_Z = 1e-6
SNAP_STATIC_MARGIN_PX = 2
"""How far outside a found mask GrabCut may take pixels whose flow fits a static point (the flow's blur at an
outline, with the flow's last level at the frames' size; twice that per coarser finest level, enlarged frames or
not); beyond it they are left static
(:attr:`MaskEstimatorConfig.snap_static_fraction`)."""


def grey(rgb: np.ndarray) -> np.ndarray:
    """``[H, W, 3]`` uint8 RGB -> ``[H, W]`` uint8 grey."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def dense_flow(grey_a: np.ndarray, grey_b: np.ndarray, finest_scale: int = 0, upsample: int = 1) -> np.ndarray:
    """Optical flow ``[H, W, 2]`` (pixels, x then y) from ``grey_a`` to ``grey_b`` ``[H, W]`` uint8 (OpenCV DIS,
    medium preset), its last pyramid level ``finest_scale`` (0, the default of
    :attr:`MaskEstimatorConfig.flow_finest_scale`: full resolution, where thin near structures keep their own flow;
    the preset's 1: half resolution, upsampled, in about half the time; both of the frames as given to DIS). With
    ``upsample`` > 1 the flow is computed on both frames enlarged by that integer factor (bicubic) and averaged back
    (:func:`shrink_flow`): DIS matches patches of a fixed size in pixels (8, stride 3, at this preset), too coarse
    for thin structures and small objects of a small frame (see :func:`flow_upsample_factor`)."""
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    dis.setFinestScale(finest_scale)
    if upsample == 1:
        return dis.calc(grey_a, grey_b, None)
    h, w = grey_a.shape
    size = (w * upsample, h * upsample)
    flow = dis.calc(cv2.resize(grey_a, size, interpolation=cv2.INTER_CUBIC),
                    cv2.resize(grey_b, size, interpolation=cv2.INTER_CUBIC), None)
    return shrink_flow(flow, upsample)


def shrink_flow(flow: np.ndarray, factor: int) -> np.ndarray:
    """The flow ``[H, W, 2]`` float32 of the original frame from ``flow`` ``[factor H, factor W, 2]`` float32 of the
    frames enlarged ``factor`` x by ``cv2.resize`` (which maps pixel centres: ``x_big = (x + 0.5) factor - 0.5``):
    the mean over each pixel's ``factor`` x ``factor`` block, whose centre is that pixel's, divided by ``factor``."""
    h, w = flow.shape[0] // factor, flow.shape[1] // factor
    return cv2.resize(flow, (w, h), interpolation=cv2.INTER_AREA) / np.float32(factor)


def flow_upsample_factor(h: int, w: int, min_long_side_px: int) -> int:
    """The smallest integer factor by which a ``h`` x ``w`` frame is enlarged for the flow (:func:`dense_flow`) so
    that its long side reaches ``min_long_side_px`` (1: as it is, also for 0)."""
    return max(1, math.ceil(min_long_side_px / max(h, w)))


PIXEL_TO_OPENCV = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
"""Project pixel coordinates (top-left centre at 0.5) -> OpenCV's (top-left centre at 0)."""


def brightness_gain(grey_i: np.ndarray, grey_j: np.ndarray, flow: np.ndarray, reliable: np.ndarray,
                    min_level: float = 16.0, max_level: float = 250.0, min_fraction: float = 0.01,
                    max_ratio: float = 2.0) -> float:
    """How much brighter frame i is than frame j: the median ratio of ``grey_i`` ``[H, W]`` uint8 to ``grey_j``
    at the flow's targets (``flow`` ``[H, W, 2]`` i -> j) over the ``reliable`` ``[H, W]`` pixels where both are
    within ``min_level`` .. ``max_level`` (saturated pixels keep a ratio of 1 whatever the change); 1 where under
    ``min_fraction`` of the frame is left or the ratio is beyond 1 / ``max_ratio`` .. ``max_ratio`` (not a lighting
    change the flow could have matched). Corresponding pixels, so a moving object or new content coming into view
    do not bias it; the flow need only be roughly right (DIS matches mean-normalised patches). One gain for the
    whole frame: a local light change is not modelled."""
    warped = warp_by_flow(grey_j.astype(np.float32), flow)  # [H, W] frame j at the targets
    use = reliable & (grey_i >= min_level) & (grey_i <= max_level) & (warped >= min_level) & (warped <= max_level)
    if use.mean() < min_fraction:
        return 1.0
    ratio = float(np.median(grey_i[use] / warped[use]))
    return ratio if 1.0 / max_ratio <= ratio <= max_ratio else 1.0


def pair_flow(grey_i: np.ndarray, grey_j: np.ndarray, homography: np.ndarray | None, fb_threshold_px: float,
              gain: float = 1.0, finest_scale: int = 0, upsample: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Flow ``[H, W, 2]`` from frame i to frame j and where it is reliable ``[H, W]`` bool (forward-backward
    consistent, landing inside frame j).

    With ``homography`` ``[3, 3]`` (project pixels of i -> j, e.g. the camera rotation's ``K R K^-1``) frame j is
    first warped onto frame i by it, so that the flow only has to find what the rotation does not explain (smaller
    displacements, more accurate flow), and the flow returned is the composition. Frame j's values are scaled by
    ``gain`` first (e.g. :func:`brightness_gain`: the flow's refinement assumes constant brightness). ``finest_scale``
    and ``upsample`` as in :func:`dense_flow`.
    """
    h, w = grey_i.shape
    H_cv = np.eye(3) if homography is None else PIXEL_TO_OPENCV @ homography @ np.linalg.inv(PIXEL_TO_OPENCV)
    if gain != 1.0:
        grey_j = np.clip(np.rint(grey_j.astype(np.float32) * gain), 0, 255).astype(np.uint8)
    warped = grey_j if homography is None else cv2.warpPerspective(
        grey_j, H_cv, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    residual_flow = dense_flow(grey_i, warped, finest_scale, upsample)  # [H, W, 2] in frame i's coordinates
    reliable = forward_backward_px(residual_flow, dense_flow(warped, grey_i, finest_scale, upsample)) <= fb_threshold_px
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    start = np.stack([gx + residual_flow[..., 0], gy + residual_flow[..., 1], np.ones_like(gx)], -1) @ H_cv.T
    target = start[..., :2] / np.where(np.abs(start[..., 2:]) < 1e-12, 1e-12, start[..., 2:])  # [H, W, 2]
    inside = (target[..., 0] >= 0) & (target[..., 0] <= w - 1) & (target[..., 1] >= 0) & (target[..., 1] <= h - 1)
    flow = np.stack([target[..., 0] - gx, target[..., 1] - gy], -1).astype(np.float32)
    return flow, reliable & inside


class FlowCache:
    """The flows between frame pairs, computed on first use by ``compute(i, j)`` (-> flow [H, W, 2], reliable
    [H, W], as :func:`pair_flow`) and kept up to ``max_bytes``: beyond it the least recently used pair is dropped
    and computed again when asked for (the same arrays: the flow is deterministic). Callers must not modify them."""

    def __init__(self, compute: Callable[[int, int], tuple[np.ndarray, np.ndarray]], max_bytes: float):
        self._compute, self._max_bytes = compute, max_bytes
        self._pairs: OrderedDict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._bytes = 0
        self.computed = 0  # pairs computed (a brightness-matched pair runs the flow twice), recomputations included

    def __call__(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        if (i, j) in self._pairs:
            self._pairs.move_to_end((i, j))
            return self._pairs[(i, j)]
        value = self._compute(i, j)
        self.computed += 1
        self._pairs[(i, j)] = value
        self._bytes += sum(a.nbytes for a in value)
        while self._bytes > self._max_bytes and len(self._pairs) > 1:
            _, dropped = self._pairs.popitem(last=False)
            self._bytes -= sum(a.nbytes for a in dropped)
        return value


def warp_by_flow(image: np.ndarray, flow: np.ndarray, interpolation: int = cv2.INTER_LINEAR,
                 border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
    """``image`` ``[H, W, ...]`` of frame j sampled at ``x + flow(x)`` (``flow`` ``[H, W, 2]`` from frame i to j):
    frame j's values seen from frame i (``interpolation`` an OpenCV flag, bilinear by default, ``cv2.INTER_NEAREST``
    for labels; outside frame j by the OpenCV ``border`` mode, replicated by default, 0 with
    ``cv2.BORDER_CONSTANT``)."""
    h, w = flow.shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(image, gx + flow[..., 0], gy + flow[..., 1], interpolation, borderMode=border, borderValue=0)


def forward_backward_px(flow_ab: np.ndarray, flow_ba: np.ndarray) -> np.ndarray:
    """``|flow_ab(x) + flow_ba(x + flow_ab(x))|`` ``[H, W]`` (pixels): large where ``x`` is occluded in b."""
    return np.linalg.norm(flow_ab + warp_by_flow(flow_ba, flow_ab), axis=-1)


def static_segment(rays: np.ndarray, R: np.ndarray, t: np.ndarray, max_inverse_depth: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a static point on each of the ``rays`` ``[P, 3]`` of camera i (``K^-1 [u, v, 1]``) can appear in
    camera j (OpenCV ``x_j = R x_i + t``; ``R`` ``[3, 3]``, ``t`` ``[3]``): at inverse depth rho its camera-j
    coordinates are ``base + rho t``. Returns ``base`` ``[P, 3]`` (``R`` x ray, the point at infinity), ``rho_max``
    ``[P]`` (``max_inverse_depth``, lowered where ``t_z < 0`` so the point stays in front of camera j) and
    ``visible`` ``[P]`` bool (the point at infinity is in front of camera j: else nothing static lands there)."""
    base = rays @ R.T
    rho_max = np.full(len(rays), float(max_inverse_depth))
    if t[2] < 0:
        rho_max = np.minimum(rho_max, np.maximum((base[:, 2] - MIN_Z) / -t[2], 0.0))
    return base, rho_max, base[:, 2] > MIN_Z


def pixel_rays(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Rays ``[P, 3]`` (``K^-1 [u, v, 1]``) of the pixel positions ``uv`` ``[P, 2]`` (project pixel convention)."""
    return np.concatenate([uv, np.ones((len(uv), 1))], 1) @ np.linalg.inv(K).T


def background_residual_px(flow: np.ndarray, w2c_i: np.ndarray, w2c_j: np.ndarray, K: np.ndarray,
                           max_inverse_depth: float) -> np.ndarray:
    """Distance ``[H, W]`` (pixels in frame j) from each pixel's flow target to the segment of images a static
    point there could have in frame j (inverse depths 0 .. ``max_inverse_depth``, in front of both cameras).

    Args:
        flow: ``[H, W, 2]`` flow from frame i to frame j. w2c_i, w2c_j: ``[4, 4]`` OpenCV world-to-camera.
        K: ``[3, 3]`` intrinsics (project pixel convention).
    """
    h, w = flow.shape[:2]
    rel = w2c_j @ np.linalg.inv(w2c_i)  # [4, 4] camera i -> camera j
    t = rel[:3, 3]
    uv = pixel_centres(h, w).reshape(-1, 2)  # [HW, 2]
    base, rho_max, visible = static_segment(pixel_rays(uv, K), rel[:3, :3], t, max_inverse_depth)  # [HW, 3], [HW]
    p0 = _project(base, K)  # [HW, 2]
    p1 = _project(base + rho_max[:, None] * t, K)
    y = uv + flow.reshape(-1, 2)
    d = p1 - p0
    s = np.clip(np.einsum("mi,mi->m", y - p0, d) / np.maximum(np.einsum("mi,mi->m", d, d), 1e-12), 0.0, 1.0)
    residual = np.linalg.norm(y - (p0 + s[:, None] * d), axis=1)
    residual[~visible] = np.inf
    return residual.reshape(h, w)


def depth_consistency_px(flow_a: np.ndarray, rel_a: np.ndarray, flow_b: np.ndarray, rel_b: np.ndarray,
                         K: np.ndarray, max_inverse_depth: float, reliable: np.ndarray | None = None,
                         min_parallax_px: float = 0.5, min_pixels: int = 50) -> tuple[np.ndarray, float]:
    """How far ``[H, W]`` (pixels) the flows of frame i to two frames a and b are from one static depth: each
    pixel's inverse depth is read from one flow (the point of its static segment nearest the flow target, see
    :func:`background_residual_px`) and the other flow's target is compared with the image that depth has there;
    the smaller of the two ways. Zero for a static point; for an object moving along the epipolar lines, which
    each pair alone explains by a wrong depth, about how much its motion differs from a static point's. The ratio
    of the two translation lengths is refitted first (the median ratio of the two inverse depths over the
    ``reliable`` ``[H, W]`` pixels with at least ``min_parallax_px`` of parallax in both pairs, if at least
    ``min_pixels`` have it): a calibration from sparse points before a far background gets it only roughly, and
    near static surfaces would then not fit one depth. Returns the distances and that ratio (inverse depth in pair
    b's units per inverse depth in pair a's).

    Args:
        flow_a, flow_b: ``[H, W, 2]`` flows from frame i to frames a and b. rel_a, rel_b: ``[4, 4]`` poses of
            cameras a and b relative to camera i (OpenCV ``x_a = R x_i + t``). K: ``[3, 3]``.
    """
    h, w = flow_a.shape[:2]
    uv = pixel_centres(h, w).reshape(-1, 2)  # [HW, 2]
    x = pixel_rays(uv, K)  # [HW, 3] rays of camera i
    segments = []
    for flow, rel in ((flow_a, rel_a), (flow_b, rel_b)):
        t = rel[:3, 3]
        base, rho_max, visible = static_segment(x, rel[:3, :3], t, max_inverse_depth)  # [HW, 3], [HW], [HW]
        bz = np.maximum(base[:, 2], MIN_Z)
        p0 = _project(base, K)  # [HW, 2] image at infinity
        # image at inverse depth rho: p0 + g(rho) D with g = rho / (bz + rho t_z) and D = (K t)_xy - t_z p0
        D = (K @ t)[:2][None] - t[2] * p0  # [HW, 2]
        y = uv + flow.reshape(-1, 2)
        g = np.einsum("mi,mi->m", y - p0, D) / np.maximum(np.einsum("mi,mi->m", D, D), 1e-12)
        g = np.clip(g, 0.0, rho_max / (bz + rho_max * t[2]))
        rho = g * bz / np.maximum(1.0 - g * t[2], MIN_Z)
        segments.append((p0, D, bz, t[2], y, rho, g * np.linalg.norm(D, axis=1), visible))
    (p0_a, D_a, bz_a, tz_a, y_a, rho_a, par_a, in_a), (p0_b, D_b, bz_b, tz_b, y_b, rho_b, par_b, in_b) = segments
    fit = (par_a >= min_parallax_px) & (par_b >= min_parallax_px)
    if reliable is not None:
        fit &= reliable.reshape(-1)
    ratio = float(np.median(rho_b[fit] / rho_a[fit])) if fit.sum() >= min_pixels else 1.0  # rho_b = ratio rho_a
    rho_in_b, rho_in_a = ratio * rho_a, rho_b / ratio  # each depth in the other pair's units
    predicted_b = p0_b + (rho_in_b / np.maximum(bz_b + rho_in_b * tz_b, MIN_Z))[:, None] * D_b
    predicted_a = p0_a + (rho_in_a / np.maximum(bz_a + rho_in_a * tz_a, MIN_Z))[:, None] * D_a
    error = np.minimum(np.linalg.norm(y_b - predicted_b, axis=1), np.linalg.norm(y_a - predicted_a, axis=1))
    error = np.where(in_a & in_b, np.minimum(np.nan_to_num(error, nan=0.0, posinf=1e6), 1e6), 0.0)
    return error.reshape(h, w), ratio  # 0 where the ray leaves camera a's or b's view (no static image there)


def refit_translation_direction(flow: np.ndarray, reliable: np.ndarray, w2c_i: np.ndarray, w2c_j: np.ndarray,
                                K: np.ndarray, scale_px: float = 0.5, stride: int = 3) -> np.ndarray:
    """Pose ``[4, 4]`` of camera j relative to camera i (OpenCV ``x_j = R x_i + t``): the calibrated rotation and
    translation length of ``w2c_i``, ``w2c_j`` ``[4, 4]``, the translation direction refitted to the flow
    ``[H, W, 2]`` (i -> j, used where ``reliable`` ``[H, W]``, every ``stride`` pixels) by the pixels' distances to
    their epipolar lines under a Cauchy loss of scale ``scale_px`` (moving pixels drop out, far pixels fit any
    direction), started from the calibrated direction and kept only where it lowers that loss. A far background leaves
    the translation direction of a sparse calibration weakly determined (10-20 degrees off on the distant layout,
    bench/RESULTS.md issue 10) while the dense flow of its few near surfaces fixes it. The rotation is kept (refitting
    it too cost IoU on the furnished room). Unchanged where the translation is zero (rotation)."""
    from scipy.optimize import least_squares

    rel = w2c_j @ np.linalg.inv(w2c_i)
    R, t = rel[:3, :3], rel[:3, 3]
    length = float(np.linalg.norm(t))
    h, w = flow.shape[:2]
    uv = pixel_centres(h, w)[::stride, ::stride].reshape(-1, 2)  # [M, 2]
    ok = reliable[::stride, ::stride].reshape(-1)
    if length <= 0 or ok.sum() < 50:
        return rel
    K_inv = np.linalg.inv(K)
    rays_i = np.concatenate([uv[ok], np.ones((int(ok.sum()), 1))], 1) @ K_inv.T @ R.T  # [M, 3] R x_i
    target = uv[ok] + flow[::stride, ::stride].reshape(-1, 2)[ok]
    rays_j = np.concatenate([target, np.ones((len(target), 1))], 1) @ K_inv.T  # [M, 3] x_j (z = 1)
    calibrated = t / length
    basis = np.linalg.svd(calibrated[None])[2][1:]  # [2, 3] orthogonal to the calibrated direction

    def direction(params: np.ndarray) -> np.ndarray:
        d = calibrated + params @ basis
        return d / np.linalg.norm(d)

    def residuals(params: np.ndarray) -> np.ndarray:
        """Distance [M] (pixels) of x_j to its epipolar line t x R x_i."""
        line = np.cross(direction(params), rays_i)  # [M, 3]
        return np.einsum("mi,mi->m", rays_j, line) / np.maximum(np.hypot(line[:, 0], line[:, 1]), 1e-12) * K[0, 0]

    def loss(params: np.ndarray) -> float:
        return float(np.log1p((residuals(params) / scale_px) ** 2).sum())

    fit = least_squares(residuals, np.zeros(2), loss="cauchy", f_scale=scale_px, max_nfev=50)
    if loss(fit.x) >= loss(np.zeros(2)):
        return rel
    out = rel.copy()
    out[:3, 3] = length * direction(fit.x)
    return out


REMAP_ROWS = 30000
"""Rows of one cv2.remap call on a list of windows (OpenCV allows fewer than 2^15)."""


def window_abs_difference(patches_i: np.ndarray, grey_j: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Mean absolute grey difference ``[P]`` between the windows ``patches_i`` ``[P, w^2]`` of frame i
    (:func:`window_patches`) and the same windows of ``grey_j`` ``[H, W]`` float32 around ``targets`` ``[P, 2]``
    (project pixel convention; bilinear, inf where a target leaves frame j)."""
    if len(targets) == 0:
        return np.zeros(0)
    h, w = grey_j.shape
    dx, dy = _window_offsets(patches_i.shape[1])
    xy = (targets - 0.5).astype(np.float32)  # OpenCV pixel convention for remap
    sampled = np.concatenate([  # [P, w^2]; remap takes maps of fewer than 2^15 rows
        cv2.remap(grey_j, xy[k:k + REMAP_ROWS, 0:1] + dx, xy[k:k + REMAP_ROWS, 1:2] + dy, cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE) for k in range(0, len(xy), REMAP_ROWS)])
    difference = np.abs(patches_i - sampled).mean(1)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= w - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= h - 1)
    return np.where(inside, difference, np.inf)


def _window_offsets(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Column and row offsets ``[1, size]`` float32 of a square window of ``size`` pixels (odd side)."""
    half = int(round(np.sqrt(size))) // 2
    dy, dx = np.mgrid[-half:half + 1, -half:half + 1].reshape(2, 1, -1).astype(np.float32)
    return dx, dy


def window_patches(grey: np.ndarray, pixels: np.ndarray, window_px: int) -> np.ndarray:
    """``[P, window_px^2]`` grey values of ``grey`` ``[H, W]`` in the square around each of ``pixels`` ``[P, 2]``
    (integer column, row; border replicated)."""
    h, w = grey.shape
    dx, dy = _window_offsets(window_px * window_px)
    rows = np.clip(pixels[:, 1:2] + dy.astype(np.int64), 0, h - 1)
    cols = np.clip(pixels[:, 0:1] + dx.astype(np.int64), 0, w - 1)
    return grey[rows, cols]


def static_photometric_error(patches_i: np.ndarray, grey_j: np.ndarray, pixels: np.ndarray, w2c_i: np.ndarray,
                             w2c_j: np.ndarray, K: np.ndarray, max_inverse_depth: float, step_px: float = 1.0,
                             max_samples: int = 48) -> np.ndarray:
    """The best appearance match ``[P]`` a static point could give each of ``pixels`` ``[P, 2]`` (integer column,
    row; their windows ``patches_i`` of frame i, :func:`window_patches`) in frame j: the smallest
    :func:`window_abs_difference` over the images of inverse depths 0 .. ``max_inverse_depth`` (in front of both
    cameras), sampled about every ``step_px`` along the segment (at most ``max_samples``). Where the flow is dragged
    at an occlusion edge or along a textureless stripe this is as small as the flow's own match; on a moving object
    no static depth lands on its texture.

    Args:
        grey_j: ``[H, W]`` float32 grey frame j. w2c_i, w2c_j: ``[4, 4]`` OpenCV world-to-camera.
    """
    rel = w2c_j @ np.linalg.inv(w2c_i)  # [4, 4] camera i -> camera j
    t = rel[:3, 3]
    uv = pixels + 0.5  # [P, 2] pixel centres
    base, rho_max, visible = static_segment(pixel_rays(uv, K), rel[:3, :3], t, max_inverse_depth)  # [P, 3], [P]
    length = np.linalg.norm(_project(base + rho_max[:, None] * t, K) - _project(base, K), axis=1)  # [P]
    best = np.full(len(uv), np.inf)
    if not visible.any():
        return best
    samples = int(np.clip(np.ceil(length[visible].max() / step_px) + 1, 2, max_samples))
    for s in np.linspace(0.0, 1.0, samples):
        target = _project(base + (s * rho_max)[:, None] * t, K)
        best = np.minimum(best, window_abs_difference(patches_i, grey_j, target))
    return np.where(visible, best, np.inf)


def joint_static_photometric_error(patches_i: np.ndarray, grey_a: np.ndarray, grey_b: np.ndarray,
                                   pixels: np.ndarray, rel_a: np.ndarray, rel_b: np.ndarray, ratio: float,
                                   K: np.ndarray, max_inverse_depth: float, step_px: float = 1.0,
                                   max_samples: int = 48) -> np.ndarray:
    """The best appearance match ``[P]`` one static point could give each of ``pixels`` ``[P, 2]`` (integer column,
    row; windows ``patches_i``, :func:`window_patches`) in frames a and b at once: the smallest mean of the two
    :func:`window_abs_difference` over inverse depths 0 .. ``max_inverse_depth`` (pair a's units; ``ratio`` x that
    in pair b's, :func:`depth_consistency_px`), sampled evenly in inverse depth about every ``step_px`` along the
    longer of the two segments (at most ``max_samples``).
    Where one flow is dragged at an occlusion edge the true depth matches both frames about as well as the two flows
    do; on an object moving along the epipolar lines no one depth lands on its texture in both.

    Args:
        grey_a, grey_b: ``[H, W]`` float32 grey frames. rel_a, rel_b: ``[4, 4]`` poses of cameras a and b relative
            to camera i (OpenCV).
    """
    uv = pixels + 0.5  # [P, 2] pixel centres
    rays = pixel_rays(uv, K)  # [P, 3]
    views, rho_max, visible = [], np.full(len(uv), float(max_inverse_depth)), np.ones(len(uv), bool)
    for rel, scale in ((rel_a, 1.0), (rel_b, ratio)):  # the far end kept in front of both cameras
        base, rho_max_view, visible_view = static_segment(rays, rel[:3, :3], scale * rel[:3, 3], max_inverse_depth)
        views.append((base, scale * rel[:3, 3]))
        rho_max, visible = np.minimum(rho_max, rho_max_view), visible & visible_view
    best = np.full(len(uv), np.inf)
    if not visible.any():
        return best
    length = max(float(np.linalg.norm(_project(base + rho_max[:, None] * t, K) - _project(base, K), axis=1)[visible]
                       .max()) for base, t in views)
    for s in np.linspace(0.0, 1.0, int(np.clip(np.ceil(length / step_px) + 1, 2, max_samples))):
        errors = [window_abs_difference(patches_i, grey, _project(base + (s * rho_max)[:, None] * t, K))
                  for grey, (base, t) in zip((grey_a, grey_b), views)]
        best = np.minimum(best, 0.5 * (errors[0] + errors[1]))
    return np.where(visible, best, np.inf)


def _project(cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    z = np.maximum(cam[:, 2:], MIN_Z)
    return (cam[:, :2] / z) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def combine_gaps(levels: np.ndarray, growth_cap: float) -> np.ndarray:
    """One residual ``[H, W]`` from the residuals ``levels`` ``[L, H, W]`` (threshold units, 0 where unreliable) at
    the gaps g, 2g, 4g, ...: the largest, each gap counting only up to ``growth_cap`` x the (capped) value of the gap
    before it. A moving pixel's residual grows about linearly with the gap; where the flow fails at a long gap
    alone (a large disocclusion beside a near object) it jumps, and is not believed. So a pixel the shortest gap
    cannot judge (0: unreliable there) gets 0 at every gap: what only a long gap sees is mostly disocclusion."""
    capped = levels[0]
    out = capped
    for level in levels[1:]:
        capped = np.minimum(level, growth_cap * capped)
        out = np.maximum(out, capped)
    return out


def drop_static_explained(scaled: np.ndarray, tested: np.ndarray, better: np.ndarray, weak_fraction: float,
                          max_fraction: float) -> np.ndarray:
    """``scaled`` ``[H, W]`` (residual in threshold units) set to 0 over each connected region above
    ``weak_fraction`` where more than ``max_fraction`` of the tests ``tested`` ``[H, W]`` (count per pixel) found a
    static depth explaining the appearance better than the flow (``better`` ``[H, W]``, count per pixel)."""
    count, labels = cv2.connectedComponents((scaled > weak_fraction).astype(np.uint8), connectivity=8)
    if count <= 1:
        return scaled
    tests = np.bincount(labels.ravel(), weights=tested.ravel(), minlength=count)
    explained = np.bincount(labels.ravel(), weights=better.ravel(), minlength=count)
    drop = explained > max_fraction * np.maximum(tests, 1)
    drop[0] = False
    return np.where(drop[labels], 0.0, scaled).astype(scaled.dtype)


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``[H, W]`` bool with every region not connected to the border through unmasked pixels filled."""
    h, w = mask.shape
    padded = np.zeros((h + 2, w + 2), np.uint8)
    padded[1:-1, 1:-1] = mask
    flood = padded.copy()
    cv2.floodFill(flood, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 2)
    return (flood[1:-1, 1:-1] != 2)


def clean_mask(residual: np.ndarray, known: np.ndarray, threshold_px: float, weak_fraction: float,
               seeds_xy: np.ndarray, min_area_px: float, grow_px: int,
               seed_mask: np.ndarray | None = None) -> np.ndarray:
    """Background residuals ``residual`` ``[H, W]`` (pixels; ``known`` ``[H, W]`` bool where the flow is reliable)
    -> the regions that are moving. Pixels above ``threshold_px``, opened (3x3), are split into connected
    components, each kept if it holds one of ``seeds_xy`` ``[S, 2]`` (flagged tracks on this frame, pixel
    convention; within 2 px) or a pixel of ``seed_mask`` ``[H, W]`` bool (a neighbouring frame's mask carried here)
    or if it is at least ``min_area_px`` large with a median residual of 3x the threshold; then grown by hysteresis
    into the connected pixels above ``weak_fraction`` x the threshold at most ``grow_px`` away; holes filled."""
    kernel = np.ones((3, 3), np.uint8)
    moving = known & (residual > threshold_px)
    opened = cv2.morphologyEx(moving.astype(np.uint8), cv2.MORPH_OPEN, kernel)
    closed = cv2.morphologyEx(opened, cv2.MORPH_CLOSE, kernel)
    count, labels = cv2.connectedComponents(closed, connectivity=8)
    if count <= 1:
        return np.zeros_like(moving, dtype=bool)
    h, w = moving.shape
    seeded = cv2.dilate(_marks(seeds_xy, h, w).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    if seed_mask is not None:
        seeded |= seed_mask
    keep = np.zeros(count, bool)
    keep[np.unique(labels[seeded])] = True
    areas = np.bincount(labels.ravel(), minlength=count)
    for label in np.flatnonzero((areas >= max(min_area_px, 1)) & ~keep):
        if label > 0 and np.median(residual[labels == label]) >= 3 * threshold_px:
            keep[label] = True
    keep[0] = False
    strong = keep[labels]
    near = cv2.dilate(strong.astype(np.uint8), _disk(grow_px)).astype(bool)
    weak = (known & near & (residual > weak_fraction * threshold_px)) | strong
    return fill_holes(_regions_holding(weak, strong))


def candidate_regions(scaled: np.ndarray, known: np.ndarray, min_area_px: float, min_median: float) -> np.ndarray:
    """``[H, W]`` bool: the connected regions of ``scaled`` ``[H, W]`` (background residual in units of its
    threshold, reliable where ``known``) above 1, opened (3x3), at least ``min_area_px`` large and with a median of
    at least ``min_median``."""
    kernel = np.ones((3, 3), np.uint8)
    above = cv2.morphologyEx((known & (scaled > 1.0)).astype(np.uint8), cv2.MORPH_OPEN, kernel)
    count, labels, areas, _ = cv2.connectedComponentsWithStats(above, connectivity=8)
    keep = np.zeros(count, bool)
    for label in np.flatnonzero(areas[:, cv2.CC_STAT_AREA] >= max(min_area_px, 1)):
        if label > 0 and np.median(scaled[labels == label]) >= min_median:
            keep[label] = True
    return keep[labels]


def persistent_regions(scaled: np.ndarray, known: np.ndarray, steps: list[int], flow, config: MaskEstimatorConfig,
                       frame_px: int, unjudged: np.ndarray | None = None) -> np.ndarray:
    """Evidence accumulated over time ``[N, H, W]`` bool: the candidate regions (:func:`candidate_regions`) of each
    frame that the flow carries onto a candidate region of the frames ``steps`` before and after it, in at least
    ``persistence_fraction`` of them (a moving object stays a candidate from frame to frame; a flow error at an
    occlusion edge comes and goes).

    Args:
        scaled, known: ``[N, H, W]`` residual in threshold units and where it is reliable.
        flow: ``flow(i, j)`` -> ``[H, W, 2]`` flow from frame i to frame j.
        unjudged: ``[N]`` bool, frames with no residual (misfit ones): not counted among the frames before and after.
    """
    n = len(scaled)
    out = np.zeros(scaled.shape, bool)
    if config.persistence_fraction <= 0:
        return out
    min_area_px = config.min_area_fraction * frame_px
    candidates = [candidate_regions(scaled[i], known[i], min_area_px, config.persistence_min_median)
                  for i in range(n)]
    for i in range(n):
        if not candidates[i].any():
            continue
        count, labels = cv2.connectedComponents(candidates[i].astype(np.uint8), connectivity=8)
        support, available = np.zeros(count), 0
        for j in [i + s for s in steps] + [i - s for s in steps]:
            if 0 <= j < n and not (unjudged is not None and unjudged[j]):
                available += 1
                carried = warp_by_flow(candidates[j].astype(np.float32), flow(i, j)) >= 0.5
                overlap = np.bincount(labels[carried], minlength=count) / np.maximum(np.bincount(labels.ravel()), 1)
                support += overlap >= 0.3
        keep = support >= config.persistence_fraction * max(available, 1)
        keep[0] = False
        out[i] = keep[labels]
    return out


def hold_masks(raw: np.ndarray, persistent: np.ndarray, flow, gap: int, hold_frames: int, refine=None,
               backing: np.ndarray | None = None, residual: np.ndarray | None = None, known: np.ndarray | None = None,
               weak_fraction: float = 0.0, weak_contrast: float = 1.0, ring_px: int = 9) -> np.ndarray:
    """``raw`` ``[N, H, W]`` bool with its confirmed regions (those holding a pixel of ``persistent``) carried
    by the flow ``gap`` frames at a time, forward and backward, into the frames where they are not found (``raw``
    covers less than half of the carried region), for at most ``hold_frames`` frames: an object that slows down
    (or turns) stops showing against the background for a while but is still there. Each region is carried as one
    piece (:func:`carry_regions`). A carried region that holds a pixel of ``backing`` ``[N, H, W]`` bool (e.g. the
    sightings of tracks flagged as moving) and no pixel of ``raw`` on that frame is held as if found there: its
    count of frames restarts (where ``raw`` finds part of it, the backing would keep its old positions, a trail,
    alive); so does one that stands out of ``residual`` ``[N, H, W]`` (background residual in units of its threshold,
    reliable where ``known`` ``[N, H, W]`` bool, everywhere if None) by :func:`regions_standing_out`
    (``weak_fraction`` > 0; ``weak_contrast``, ``ring_px``): the object still moves, too slowly for the threshold.
    ``flow(i, j)`` -> ``[H, W, 2]`` from frame i to frame j."""
    n, h, w = raw.shape
    everywhere = np.ones((h, w), bool)  # the reliable pixels where ``known`` is not given
    out = raw.copy()
    confirmed = np.stack([_regions_holding(raw[i], persistent[i]) for i in range(n)])
    for order, back in ((range(n), -gap), (range(n - 1, -1, -1), gap)):
        held, shown = np.zeros_like(raw), np.zeros_like(raw)  # what is carried on, what is output
        age = np.full((n, h, w), np.inf, np.float32)  # frames since the region was last found
        for i in order:
            held[i], age[i] = confirmed[i], np.where(confirmed[i], 0.0, np.inf)
            j = i + back
            if 0 <= j < n and held[j].any():
                f = flow(i, j)
                carried, carried_age = carry_regions(held[j], age[j], f)
                carried_age += gap
                if backing is not None:  # backed where the object is not found at all (else it would trail)
                    backed = _regions_holding(carried, backing[i]) & ~_regions_holding(carried, raw[i])
                    carried_age = np.where(backed, 0.0, carried_age)
                if residual is not None and weak_fraction > 0:
                    reliable = everywhere if known is None else known[i]
                    carried_age = np.where(regions_standing_out(carried, residual[i], reliable, weak_fraction,
                                                                weak_contrast, ring_px), 0.0, carried_age)
                carried &= carried_age <= hold_frames
                count, labels = cv2.connectedComponents(carried.astype(np.uint8), connectivity=8)
                areas = np.bincount(labels.ravel(), minlength=count)
                found = np.bincount(labels[raw[i] & carried], minlength=count) >= 0.5 * areas
                found[0] = True  # regions found again on frame i: raw covers half of them (no trail behind)
                again = _regions_holding(raw[i], carried & found[labels])  # their regions on frame i, confirmed
                held[i] |= again
                shrunk = np.zeros(count, bool)  # found again, but smaller than carried: the union, found too
                inside = np.bincount(labels[held[i]], minlength=count)
                shrunk[found & (inside < 0.7 * areas)] = True
                shrunk[0] = False
                carried = ~found[labels]
                added = carried | shrunk[labels]
                shown[i] = held[i] | (refine(i, added) if refine is not None and added.any() else added)
                held[i] |= carried  # carried on unrefined: snapping each frame anew would let a held region creep
                age[i] = np.where(again, 0.0, np.where(carried, carried_age, age[i]))
            else:
                shown[i] = held[i]
        out |= shown
    return out


def carry_regions(held: np.ndarray, age: np.ndarray, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The regions ``held`` ``[H, W]`` bool of frame j, each moved as one piece into frame i by the median of the
    flow ``flow`` ``[H, W, 2]`` (frame i -> j) over its inner pixels (those of frame i the flow takes onto it, eroded
    by one pixel where any remain), its ``age`` ``[H, W]`` moved along (per pixel: a part added later, e.g. the object
    found again beside its old outline, does not renew the older part). Returns (regions ``[H, W]`` bool, their age
    ``[H, W]``, inf elsewhere). At an object's outline the flow follows the background for a pixel or two: a region
    carried pixel by pixel over many frames slides off a slow object and leaves a trail. The shift is fractional,
    sampled bilinearly and thresholded at 0.5 (bench/RESULTS.md issue 10: moving in whole pixels with the remainder
    carried on cost IoU on the panel): a region shifted by under 0.5 px along one axis stays put, and a diagonal
    sub-pixel shift wears its trailing corner away a little on every carry."""
    h, w = held.shape
    out, out_age = np.zeros_like(held), np.full((h, w), np.inf, np.float32)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(held.astype(np.uint8), connectivity=8)
    # [H, W] the label each pixel of frame i lands on (0 outside frame j)
    landed = warp_by_flow(labels.astype(np.float32), flow, cv2.INTER_NEAREST, cv2.BORDER_CONSTANT)
    kernel = np.ones((3, 3), np.uint8)
    inner = np.where(cv2.erode(landed, kernel) == cv2.dilate(landed, kernel), landed, 0)  # [H, W] 3x3 all one label
    flow_inner, has_inner = _label_medians(inner, flow, count)  # [count, 2], [count]
    flow_onto, has_onto = _label_medians(landed, flow, count)
    for label in np.flatnonzero(has_onto[1:]) + 1:
        dx, dy = flow_inner[label] if has_inner[label] else flow_onto[label]
        x0, y0, box_w, box_h = stats[label, :4]  # the region's bounding box, grown by the shift: the crop it moves in
        pad = int(np.ceil(max(abs(dx), abs(dy)))) + 2
        r0, r1, c0, c1 = max(y0 - pad, 0), min(y0 + box_h + pad, h), max(x0 - pad, 0), min(x0 + box_w + pad, w)
        region = labels[r0:r1, c0:c1] == label
        shift = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
        size = (c1 - c0, r1 - r0)
        moved = cv2.warpAffine(region.astype(np.float32), shift, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT) >= 0.5
        moved_age = cv2.warpAffine(np.where(region, age[r0:r1, c0:c1], np.inf).astype(np.float32), shift, size,
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                   borderValue=np.inf)
        moved_age = np.where(np.isfinite(moved_age), moved_age, age[r0:r1, c0:c1][region].min())  # added by rounding
        out[r0:r1, c0:c1] |= moved
        out_age[r0:r1, c0:c1][moved] = np.minimum(out_age[r0:r1, c0:c1][moved], moved_age[moved])
    return out, out_age


def _label_medians(labels: np.ndarray, values: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Median ``[count, C]`` of ``values`` ``[H, W, C]`` over the pixels of each label of ``labels`` ``[H, W]``
    (0 .. count - 1; label 0 is skipped) and whether the label has any pixel ``[count]``."""
    flat = labels.reshape(-1).astype(np.int64)
    pixels = np.flatnonzero(flat > 0)
    pixels = pixels[np.argsort(flat[pixels], kind="stable")]  # grouped by label
    bounds = np.searchsorted(flat[pixels], np.arange(count + 1))  # [count + 1] start of each label's group
    values = values.reshape(len(flat), -1)
    medians = np.zeros((count, values.shape[1]), values.dtype)
    has = bounds[1:] > bounds[:-1]
    for label in np.flatnonzero(has):
        medians[label] = np.median(values[pixels[bounds[label]:bounds[label + 1]]], axis=0)
    return medians, has


def regions_standing_out(mask: np.ndarray, values: np.ndarray, known: np.ndarray, level: float, contrast: float,
                         ring_px: int) -> np.ndarray:
    """``[H, W]`` bool: the connected regions of ``mask`` ``[H, W]`` bool whose median of ``values`` ``[H, W]`` is
    at least ``level`` and at least ``contrast`` x the median over their surround (the pixels 3 to ``ring_px`` away,
    outside ``mask``, where ``known`` ``[H, W]`` bool says ``values`` is reliable): a slow object stands out of the
    static background around it, while a flow error at an occlusion edge raises the residual of its surround as
    well. A region with no reliable surround (e.g. all occluded) cannot show that contrast: its surround counts as
    one at ``level``, so it stands out only with a median of ``contrast`` x ``level``."""
    h, w = mask.shape
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    radius = max(ring_px, 3)
    outer, near = _disk(radius), _disk(2)
    keep = np.zeros(count, bool)
    for label in range(1, count):
        x0, y0, box_w, box_h = stats[label, :4]  # the region's bounding box and its surround
        r0, r1 = max(y0 - radius, 0), min(y0 + box_h + radius, h)
        c0, c1 = max(x0 - radius, 0), min(x0 + box_w + radius, w)
        region = labels[r0:r1, c0:c1] == label
        inside = float(np.median(values[r0:r1, c0:c1][region]))
        if inside < level:
            continue
        region_u8 = region.astype(np.uint8)
        ring = cv2.dilate(region_u8, outer).astype(bool) & ~cv2.dilate(region_u8, near).astype(bool)
        ring &= ~mask[r0:r1, c0:c1] & known[r0:r1, c0:c1]
        ring_values = values[r0:r1, c0:c1][ring]
        keep[label] = inside >= contrast * (float(np.median(ring_values)) if len(ring_values) else level)
    return keep[labels]


def _regions_holding(mask: np.ndarray, marks: np.ndarray) -> np.ndarray:
    """``[H, W]`` bool: the connected regions of ``mask`` ``[H, W]`` bool that hold a pixel of ``marks``."""
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(count, bool)
    keep[np.unique(labels[mask & marks])] = True
    keep[0] = False
    return keep[labels]


def _marks(xy: np.ndarray, h: int, w: int) -> np.ndarray:
    """``[H, W]`` bool: the pixels holding the points ``xy`` ``[S, 2]`` (pixel convention) that are inside."""
    out = np.zeros((h, w), bool)
    cols, rows = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    out[rows[inside], cols[inside]] = True
    return out


def _disk(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def refine_boundary(rgb: np.ndarray, mask: np.ndarray, band_px: int, iterations: int = 3,
                    static: np.ndarray | None = None) -> np.ndarray:
    """``mask`` ``[H, W]`` bool snapped to the colour edges of ``rgb`` ``[H, W, 3]`` uint8 (OpenCV GrabCut): the
    mask eroded by ``band_px // 2`` is surely moving, the pixels more than ``band_px`` outside it surely static, and
    so are those of ``static`` ``[H, W]`` bool outside it; between them GrabCut decides from colour models of both
    sides (the flow blurs an object's outline by a few pixels). Runs on the bounding box of the band plus a margin
    of static pixels. GrabCut's k-means draws from OpenCV's per-thread RNG, which is reset to its initial state
    first: the result depends on the inputs alone, not on what ran before in the process."""
    if mask.sum() < 16 or band_px < 1:
        return mask
    h, w = mask.shape
    ring = cv2.dilate(mask.astype(np.uint8), _disk(band_px)).astype(bool)
    rows, cols = np.flatnonzero(ring.any(1)), np.flatnonzero(ring.any(0))
    margin = 3 * band_px
    r0, r1 = max(rows[0] - margin, 0), min(rows[-1] + margin + 1, h)
    c0, c1 = max(cols[0] - margin, 0), min(cols[-1] + margin + 1, w)
    crop = mask[r0:r1, c0:c1]
    labels = np.full(crop.shape, cv2.GC_BGD, np.uint8)
    labels[ring[r0:r1, c0:c1]] = cv2.GC_PR_BGD
    if static is not None:
        labels[static[r0:r1, c0:c1] & ~crop] = cv2.GC_BGD
    labels[crop] = cv2.GC_PR_FGD
    labels[cv2.erode(crop.astype(np.uint8), _disk(max(band_px // 2, 1))).astype(bool)] = cv2.GC_FGD
    if not (labels == cv2.GC_BGD).any() or not (labels == cv2.GC_FGD).any():
        return mask
    background, foreground = np.zeros((1, 65)), np.zeros((1, 65))
    bgr = np.ascontiguousarray(rgb[r0:r1, c0:c1, ::-1])
    cv2.setRNGSeed(0)  # 0 restores the initial state of cv::RNG
    cv2.grabCut(bgr, labels, None, background, foreground, iterations, cv2.GC_INIT_WITH_MASK)
    out = np.zeros_like(mask)
    out[r0:r1, c0:c1] = (labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD)
    return out


def quiet_pixels(comparisons: list[np.ndarray], known: np.ndarray, fraction: float) -> np.ndarray:
    """``[H, W]`` bool: the pixels reliable in some comparison (``known`` ``[H, W]`` bool) whose background residual
    stays under ``fraction`` in every one of ``comparisons`` (each ``[H, W]``, in threshold units; 0 where that
    comparison's flow is unreliable, so it does not count; inf where no static point could be seen there): their
    flow fits a static point whichever frame they are compared with."""
    if not comparisons:
        return np.zeros(known.shape, bool)
    return known & (np.max(np.stack(comparisons), axis=0) < fraction)


def refit_passes(config: MaskEstimatorConfig) -> int:
    """How many times :func:`densify_masks` computes the masks again after its first pass: each such pass refits the
    translation directions without the previous pass's masks, so none without :attr:`MaskEstimatorConfig.
    refit_translation`."""
    return config.refit_exclusion_passes if config.refit_translation else 0


def densify_masks(rgb: np.ndarray, w2c: np.ndarray, K: np.ndarray, max_inverse_depth: np.ndarray,
                  moving_xy: list[np.ndarray], config: MaskEstimatorConfig, progress=None,
                  misfit: np.ndarray | None = None) -> tuple[np.ndarray, dict, np.ndarray]:
    """Pixel motion masks of a video.

    Args:
        rgb: ``[N, H, W, 3]`` uint8 frames. w2c: ``[N, 4, 4]`` calibrated OpenCV world-to-camera. K: ``[3, 3]``.
        max_inverse_depth: ``[N]`` largest inverse depth a static point may have in each frame (camera units).
        moving_xy: per frame ``[S_i, 2]`` pixels of the tracks flagged as moving (pixel convention): they back
            the regions carried by ``hold_track_backing``, and with ``track_seeds`` they seed a moving region on
            their frame or on a frame at most ``flow_gap_frames`` away; regions are also kept where they persist or
            have a strong residual.
        progress: optional callable called once per frame and pass (:func:`refit_passes` + 1 passes; also for the
            frames of a pass skipped as a repeat).
        misfit: ``[N]`` bool, the frames whose calibrated pose is not trusted (:func:`sc4dgs_ns.masks.estimate.
            misfit_shares`): their residuals are unknown (counted as occluded in the stats), their masks are the
            neighbouring frames' carried along the flow, and no frame is compared with them; ignored where every
            frame is misfit.

    Returns:
        (masks ``[N, H, W]`` bool, True = moving; stats: threshold per frame, the share of occluded pixels, how many
        passes ran: ``dense_passes``, and how many frames a later pass took from the pass before: ``reused_frames``;
        the masks for the calibration ``[N, H, W]`` bool: the same, snapped within ``calibration_band_fraction``
        and into the quiet pixels too, as the second pass's refits leave out).
    """
    n, h, w = rgb.shape[:3]
    greys = [grey(f) for f in rgb]
    if n < 2:
        empty = np.zeros((n, h, w), bool)
        if progress is not None:
            for _ in range(n * (refit_passes(config) + 1)):
                progress()
        return empty, {"flow_threshold_px_median": float("nan"), "occluded_fraction_mean": 1.0}, empty
    gap = max(1, min(config.flow_gap_frames, n // 2))  # every frame has a partner gap frames away
    misfit = np.zeros(n, bool) if misfit is None or np.all(misfit) else np.asarray(misfit, bool)

    def homography(i: int, j: int) -> np.ndarray | None:
        rotation = (w2c[j] @ np.linalg.inv(w2c[i]))[:3, :3]
        return K @ rotation @ np.linalg.inv(K) if config.rotation_compensated else None

    gains: dict[tuple[int, int], float] = {}  # frame j's brightness scale towards frame i, set with the flow
    upsample = flow_upsample_factor(h, w, config.flow_min_long_side_px)

    def compute_flow(i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        homography_ij = homography(i, j)
        f_ij, reliable = pair_flow(greys[i], greys[j], homography_ij, config.flow_fb_threshold_px,
                                   finest_scale=config.flow_finest_scale, upsample=upsample)
        gains[(i, j)] = 1.0
        if config.gain_tolerance > 0:
            g = brightness_gain(greys[i], greys[j], f_ij, reliable)
            if abs(g - 1.0) > config.gain_tolerance:  # a lighting or exposure change: the flow again, compensated
                gains[(i, j)] = g
                f_ij, reliable = pair_flow(greys[i], greys[j], homography_ij, config.flow_fb_threshold_px, g,
                                           config.flow_finest_scale, upsample)
        return f_ij, reliable

    def matched(i: int, j: int) -> np.ndarray:
        """``[H, W]`` float32 frame j at frame i's brightness (as its flow saw it, clipped at 255)."""
        g = gains[(i, j)]
        return greys_float[j] if g == 1.0 else np.minimum(greys_float[j] * np.float32(g), np.float32(255))

    flow = FlowCache(compute_flow, config.flow_memory_gb * 1e9)

    greys_float = ([g.astype(np.float32) for g in greys]
                   if config.static_region_fraction > 0 or config.depth_consistency_weight > 0 else [])

    def static_better(i: int, j: int, f_ij: np.ndarray, residual: np.ndarray, w2c_i: np.ndarray,
                      w2c_j: np.ndarray, region: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where ``residual`` [H, W] is above half the smallest threshold inside ``region`` [H, W] bool (tested
        [H, W] bool), whether some static depth matches frame j's appearance better than ``static_match_ratio`` x
        the flow ``f_ij`` does [H, W]."""
        tested = region & (residual > 0.5 * config.min_flow_residual_px)
        better = np.zeros_like(tested)
        rows, cols = np.nonzero(tested)
        if len(rows):
            pixels = np.stack([cols, rows], 1)
            patches_i = window_patches(greys_float[i], pixels, config.static_match_window_px)
            grey_j = matched(i, j)
            by_flow = window_abs_difference(patches_i, grey_j, pixels + 0.5 + f_ij[rows, cols])
            by_static = static_photometric_error(patches_i, grey_j, pixels, w2c_i, w2c_j, K,
                                                 float(max_inverse_depth[i]))
            better[rows, cols] = by_static < config.static_match_ratio * by_flow
        return tested, better

    def residual_at(i: int, step: int, use_consistency: bool, refit_excluded: np.ndarray | None
                    ) -> tuple[np.ndarray, np.ndarray, list[tuple]]:
        """Background residual [H, W] of frame i against the frames ``step`` before and after it (the smaller of
        the reliable ones: a static pixel next to a moving object is covered in at most one of them, where the flow
        is dragged along; 0 where none), where one was reliable [H, W], and per compared frame j what
        :func:`static_better` needs: (j, flow, residual where reliable, the pair's two poses)."""
        best = np.full((h, w), np.inf)
        pairs, pairs_reliable = [], []
        for j in (i - step, i + step):
            if 0 <= j < n and not misfit[j]:
                f_ij, reliable = flow(i, j)
                w2c_i, w2c_j = w2c[i], w2c[j]
                if config.refit_translation:
                    fit_on = reliable if refit_excluded is None else reliable & ~refit_excluded
                    w2c_i, w2c_j = np.eye(4), refit_translation_direction(f_ij, fit_on, w2c[i], w2c[j], K)
                r = background_residual_px(f_ij, w2c_i, w2c_j, K, float(max_inverse_depth[i]))
                pairs.append((j, f_ij, np.where(reliable, r, 0.0), w2c_i, w2c_j))
                best = np.where(reliable, np.minimum(best, np.minimum(r, 1e6)), best)
                pairs_reliable.append(reliable)
        known = np.isfinite(best)
        if use_consistency and config.depth_consistency_weight > 0 and len(pairs) == 2:
            (j_a, f_a, _, wi_a, wj_a), (j_b, f_b, _, wi_b, wj_b) = pairs
            both = pairs_reliable[0] & pairs_reliable[1]
            rel_a, rel_b = wj_a @ np.linalg.inv(wi_a), wj_b @ np.linalg.inv(wi_b)
            consistency, ratio = depth_consistency_px(f_a, rel_a, f_b, rel_b, K, float(max_inverse_depth[i]), both)
            weighted = np.where(both, config.depth_consistency_weight * consistency, 0.0)
            rows, cols = np.nonzero((weighted > 0.5 * config.min_flow_residual_px) & (weighted > best))
            if len(rows):  # believed only where no one static depth matches both frames about as well as the flows
                pixels = np.stack([cols, rows], 1)
                patches_i = window_patches(greys_float[i], pixels, config.static_match_window_px)
                grey_a, grey_b = matched(i, j_a), matched(i, j_b)
                by_flows = 0.5 * sum(window_abs_difference(patches_i, grey, pixels + 0.5 + f[rows, cols])
                                     for grey, f in ((grey_a, f_a), (grey_b, f_b)))
                by_static = joint_static_photometric_error(patches_i, grey_a, grey_b, pixels,
                                                           rel_a, rel_b, ratio, K, float(max_inverse_depth[i]))
                explained = np.zeros((h, w), bool)
                explained[rows, cols] = by_static <= config.consistency_match_ratio * by_flows
                weighted[explained] = 0.0
            best = np.where(known, np.maximum(best, weighted), best)
        return np.where(known, best, 0.0), known, pairs

    grow_px = max(1, int(round(config.grow_fraction * np.hypot(h, w))))

    steps = [gap * 2 ** k for k in range(config.flow_gap_levels) if gap * 2 ** k < n]

    # scaled, known [N, H, W]; thresholds per frame; quiet [N, H, W] bool
    Residuals = tuple[np.ndarray, np.ndarray, list[list[float]], np.ndarray]

    def masks_from(refit_excluded: np.ndarray | None, previous: Residuals | None = None
                   ) -> tuple[Residuals, int, Callable[[float, bool], np.ndarray]]:
        """The residuals (scaled [N, H, W] float32, known [N, H, W] bool, per frame its thresholds, quiet
        [N, H, W] bool: :func:`quiet_pixels`), how many frames took theirs from ``previous`` and the masks' final
        step (snapping, holding; at any band, computed once per setting), with the translation refits leaving out
        ``refit_excluded`` [N, H, W] bool (None: nothing). A frame with nothing to leave out takes its residuals
        from ``previous`` (an earlier pass's residuals): its refits, and so everything up to its residual, would be
        the same."""
        scaled = np.zeros((n, h, w), np.float32)  # residual in units of its threshold, the largest over the gaps
        known = np.zeros((n, h, w), bool)
        quiet = np.zeros((n, h, w), bool)
        thresholds: list[list[float]] = [[] for _ in range(n)]
        reused = 0
        for i in range(n):
            reuse = previous is not None and refit_excluded is not None and not refit_excluded[i].any()
            if misfit[i] or reuse:
                if not misfit[i]:
                    scaled[i], known[i], thresholds[i], quiet[i] = (part[i] for part in previous)
                    reused += 1
                if progress is not None:
                    progress()
                continue
            levels, pairs = [], []
            comparisons = []  # [H, W] each pair's residual and each gap's (with the depth consistency)
            for level, step in enumerate(steps):
                residual, reliable, pairs_step = residual_at(i, step, level < config.depth_consistency_levels,
                                                         None if refit_excluded is None else refit_excluded[i])
                pairs += pairs_step
                sigma = 1.4826 * float(np.median(residual[reliable])) if reliable.any() else 0.0
                threshold = max(config.min_flow_residual_px, config.flow_sigmas * sigma)
                levels.append(np.where(reliable, residual / threshold, 0.0))
                comparisons += [residual_ij / threshold for _, _, residual_ij, _, _ in pairs_step] + [levels[-1]]
                known[i] |= reliable
                thresholds[i].append(threshold)
            scaled[i] = combine_gaps(np.stack(levels), config.gap_growth_cap)
            quiet[i] = quiet_pixels(comparisons, known[i], config.snap_static_fraction)
            if config.static_region_fraction > 0:  # tested only inside the regions drop_static_explained judges
                region = scaled[i] > config.weak_fraction
                tested, better = np.zeros((h, w), np.int32), np.zeros((h, w), np.int32)
                for j, f_ij, residual_ij, w2c_i, w2c_j in pairs:
                    tested_ij, better_ij = static_better(i, j, f_ij, residual_ij, w2c_i, w2c_j, region)
                    tested += tested_ij
                    better += better_ij
                scaled[i] = drop_static_explained(scaled[i], tested, better, config.weak_fraction,
                                                  config.static_region_fraction)
            if progress is not None:
                progress()
        erode = np.ones((5, 5), np.uint8)
        persistent = persistent_regions(scaled, known, steps, lambda i, j: flow(i, j)[0], config, h * w, misfit)
        raw = np.zeros((n, h, w), bool)
        carry = max(1, min(config.carry_gap_frames, n - 1))
        for sweep, back in ((range(n), -carry), (range(n - 1, -1, -1), carry)):  # forward, then backward
            for i in sweep:  # also seeded by the mask of the frame carry before (after), carried by the flow
                carried = persistent[i].copy()
                j = i + back
                if 0 <= j < n and raw[j].any():
                    warped = warp_by_flow(raw[j].astype(np.float32), flow(i, j)[0]) >= 0.5
                    carried |= cv2.erode(warped.astype(np.uint8), erode).astype(bool)
                if misfit[i]:  # nothing to judge: the neighbour's mask carried here
                    raw[i] |= carried
                    continue
                nearby = np.concatenate([moving_xy[k] for k in range(max(0, i - gap), min(n, i + gap + 1))]
                                        ) if config.track_seeds else np.zeros((0, 2))
                raw[i] |= clean_mask(scaled[i], known[i], 1.0, config.weak_fraction, nearby.reshape(-1, 2),
                                     config.min_area_fraction * h * w, grow_px, carried)
        masks = raw
        if config.temporal_window and n > 1:
            masks = np.zeros_like(raw)
            for i in range(n):
                votes = [raw[i].astype(np.float32)]
                for j in (i - carry, i + carry):
                    if 0 <= j < n:
                        votes.append(warp_by_flow(raw[j].astype(np.float32), flow(i, j)[0]))
                masks[i] = np.mean(votes, axis=0) >= 0.5
        voted = masks

        @functools.cache
        def finish(band_fraction: float, keep_quiet_out: bool, /) -> np.ndarray:
            """The voted masks snapped to the colour edges within ``band_fraction`` of the diagonal (with
            ``keep_quiet_out`` not more than :data:`SNAP_STATIC_MARGIN_PX` into the quiet pixels), held, grown."""
            out = voted
            band_px = max(1, int(round(band_fraction * np.hypot(h, w))))
            if band_fraction > 0:
                margin = _disk(SNAP_STATIC_MARGIN_PX * 2 ** config.flow_finest_scale)
                out = np.stack([refine_boundary(rgb[i], out[i], band_px, static=quiet[i] & ~cv2.dilate(
                    out[i].astype(np.uint8), margin).astype(bool) if keep_quiet_out else None) for i in range(n)])
            if config.hold_frames > 0:
                refine = (lambda i, m: refine_boundary(rgb[i], m, band_px)) if band_fraction > 0 else None
                backing = (np.stack([_marks(moving_xy[i], h, w) for i in range(n)]) if config.hold_track_backing
                           else None)
                out = hold_masks(out, persistent, lambda i, j: flow(i, j)[0], carry, config.hold_frames, refine,
                                 backing, scaled, known, config.hold_weak_fraction, config.hold_weak_contrast,
                                 grow_px)
            if config.dilation_px > 0:
                out = np.stack([cv2.dilate(m.astype(np.uint8), _disk(config.dilation_px)).astype(bool) for m in out])
            return out

        return (scaled, known, thresholds, quiet), reused, finish

    residuals, _, finish = masks_from(None)
    passes, reused = 1, 0
    for k in range(refit_passes(config)):
        excluded = np.stack([cv2.dilate(m.astype(np.uint8), _disk(grow_px)).astype(bool)
                             for m in finish(config.boundary_band_fraction, False)])
        if not excluded[~misfit].any():  # nothing to leave out where a frame is judged: a repeat of this pass
            if progress is not None:
                for _ in range(n * (refit_passes(config) - k)):
                    progress()
            break
        residuals, reused_now, finish = masks_from(excluded, residuals)
        passes, reused = passes + 1, reused + reused_now
    calibration_masks = finish(config.calibration_band_fraction, False)
    # the written masks only keep out of the quiet pixels: the refits and the calibration keep the wider ones
    masks = finish(config.boundary_band_fraction, config.snap_static_fraction > 0)
    scaled, known, thresholds, _ = residuals
    return masks, {"flow_threshold_px_median": float(np.median([t for frame in thresholds for t in frame])),
                   "occluded_fraction_mean": float(1 - known.mean()), "flows_computed": flow.computed,
                   "gain_matched_pairs": sum(g != 1.0 for g in gains.values()), "misfit_frames": int(misfit.sum()),
                   "dense_passes": passes, "reused_frames": reused}, calibration_masks
