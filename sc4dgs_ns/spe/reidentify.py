"""Re-identification of lost structural points: before SPE issues new 3D ids on a frame, points lost a few frames
earlier (occluded, or dropped by the tracker's checks) are looked for again, so that one 3D point keeps one id.

For the lost points last seen on frame ``j`` and the points tracked through both ``j`` and the current frame ``i``:

1. predict each lost point on ``i`` with the homography ``j -> i`` of the shared points (exact under rotation, within
   the parallax otherwise; the search radius grows with the shared points' residuals to it);
2. refine the prediction by pyramidal Lucas-Kanade from that start, and track it back to ``j`` (forward-backward);
3. fit the patch of its first sighting there (affine warp, as the Lucas-Kanade tracker does on every frame), so that
   it is found where it first was, not where the tracker had drifted to;
4. accept it when that patch still matches (normalised cross-correlation at least the tracker's), the fit stayed
   near the flow, and it lies on the epipolar line of its sighting on ``j`` (fundamental matrix of the shared points,
   RANSAC) and on that of its first sighting when enough points are shared with that frame too.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sc4dgs_ns.geometry import from_opencv_pixels, to_opencv_pixels
from sc4dgs_ns.spe.trackers import patch_offsets, refine_affine, sample_patches


@dataclass
class ReidOptions:
    """Thresholds of the re-identification (see :class:`sc4dgs_ns.spe.config.SpeConfig`, ``reid_*``)."""

    min_shared: int = 20  # fewest points tracked through both frames to fit the homography / fundamental matrix
    epipolar_px: float = 1.0  # largest distance to the epipolar line(s) (pixels)
    min_ncc: float = 0.95  # smallest correlation of the fitted patch with the first sighting's
    max_refine_shift_px: float = 1.0  # largest move of the patch fit away from the flow (pixels)
    min_radius_px: float = 3.0  # search radius around the homography prediction, at least
    max_radius_px: float = 40.0  # ... and at most
    window_px: int = 21  # Lucas-Kanade window and patch size (pixels, odd)
    pyramid_levels: int = 3
    fb_threshold_px: float = 1.0  # forward-backward round-trip tolerance (pixels)


@dataclass
class Sightings:
    """Pixels of some points on one earlier frame and of the points shared by that frame and the current one."""

    grey: np.ndarray  # [H, W] uint8 the earlier frame
    xy: np.ndarray  # [L, 2] the lost points on it (project pixel convention)
    shared_then: np.ndarray  # [S, 2] shared points on the earlier frame
    shared_now: np.ndarray  # [S, 2] the same points on the current frame


def epipolar_distance_px(F: np.ndarray, xy_then: np.ndarray, xy_now: np.ndarray) -> np.ndarray:
    """Distance [P] of ``xy_now`` [P, 2] to the epipolar lines ``F x_then`` of ``xy_then`` [P, 2] (pixels; F maps
    OpenCV pixels of the earlier frame to lines on the current one)."""
    a = np.concatenate([to_opencv_pixels(xy_then), np.ones((len(xy_then), 1))], 1)  # [P, 3]
    b = np.concatenate([to_opencv_pixels(xy_now), np.ones((len(xy_now), 1))], 1)
    lines = a @ F.T  # [P, 3]
    return np.abs((lines * b).sum(1)) / np.maximum(np.linalg.norm(lines[:, :2], axis=1), 1e-12)


def _fundamental(then: np.ndarray, now: np.ndarray, threshold_px: float) -> np.ndarray | None:
    """RANSAC fundamental matrix [3, 3] between pixel sets [S, 2] (project convention), or None."""
    F, _ = cv2.findFundamentalMat(to_opencv_pixels(then).astype(np.float64), to_opencv_pixels(now).astype(np.float64),
                                  cv2.FM_RANSAC, threshold_px, 0.999)
    return F if F is not None and F.shape == (3, 3) else None


def grey_and_gradients(grey: np.ndarray) -> np.ndarray:
    """``[H, W, 3]`` float32 grey image, d/dx, d/dy of a uint8 grey frame (as the Lucas-Kanade tracker uses)."""
    grey_f = grey.astype(np.float32)
    grads = [cv2.Sobel(grey_f, cv2.CV_32F, dx, 1 - dx, ksize=1, scale=0.5) for dx in (1, 0)]
    return np.ascontiguousarray(np.stack([grey_f, *grads], axis=-1))


def patch_window(window_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets [S, 2] and Gaussian weights [S] of the tracker's patch of ``window_px`` pixels."""
    offsets = patch_offsets(window_px // 2)
    sigma = window_px / 4
    return offsets, np.exp(-(offsets ** 2).sum(-1) / (2 * sigma * sigma)).astype(np.float64)


def first_patches(grey: np.ndarray, xy: np.ndarray, window_px: int) -> np.ndarray:
    """Patches [P, S] of the points ``xy`` [P, 2] (project convention) on the frame ``grey`` where they were first
    seen (the templates of step 3)."""
    offsets, _ = patch_window(window_px)
    affine = np.repeat(np.eye(2)[None], len(xy), 0)
    return sample_patches(grey_and_gradients(grey), to_opencv_pixels(xy), affine, offsets)[..., 0]


def on_epipolar_lines(sight: Sightings, xy_now: np.ndarray, options: ReidOptions) -> np.ndarray:
    """[P] bool: points ``xy_now`` [P, 2] on the current frame lie on the epipolar lines of their sightings
    ``sight.xy`` [P, 2] on an earlier frame (True for all when too few points are shared with it to tell)."""
    if len(sight.shared_then) < options.min_shared:
        return np.ones(len(xy_now), bool)
    F = _fundamental(sight.shared_then, sight.shared_now, options.epipolar_px)
    if F is None:
        return np.ones(len(xy_now), bool)
    return epipolar_distance_px(F, sight.xy, xy_now) <= options.epipolar_px


def reidentify(last: Sightings, templates: np.ndarray, grey_now: np.ndarray, options: ReidOptions,
               grads_now: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Positions [L, 2] on the current frame ``grey_now`` of the points lost after ``last`` and whether each was
    found [L] bool (steps 1-4 of the module docstring, without the first-sighting check: :func:`on_epipolar_lines`);
    ``templates`` [L, S] are their :func:`first_patches`, ``grads_now`` the :func:`grey_and_gradients` of the
    current frame (computed when None)."""
    lost = len(last.xy)
    found = np.zeros(lost, bool)
    xy_now = np.zeros((lost, 2))
    if lost == 0 or len(last.shared_then) < options.min_shared:
        return xy_now, found
    H, _ = cv2.findHomography(to_opencv_pixels(last.shared_then), to_opencv_pixels(last.shared_now), cv2.RANSAC, 2.0)
    if H is None:
        return xy_now, found

    def transfer(xy: np.ndarray) -> np.ndarray:
        return from_opencv_pixels(cv2.perspectiveTransform(to_opencv_pixels(xy).reshape(-1, 1, 2), H).reshape(-1, 2))

    residual = np.linalg.norm(transfer(last.shared_then) - last.shared_now, axis=1)
    radius = float(np.clip(2 * np.percentile(residual, 90), options.min_radius_px, options.max_radius_px))
    predicted = transfer(last.xy)  # [L, 2]
    height, width = grey_now.shape
    margin = options.window_px / 2
    inside = ((predicted[:, 0] > margin) & (predicted[:, 0] < width - margin) & (predicted[:, 1] > margin)
              & (predicted[:, 1] < height - margin))
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        return xy_now, found
    lk = dict(winSize=(options.window_px, options.window_px), maxLevel=options.pyramid_levels,
              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01))
    start = to_opencv_pixels(last.xy[idx]).astype(np.float32).reshape(-1, 1, 2)
    guess = to_opencv_pixels(predicted[idx]).astype(np.float32).reshape(-1, 1, 2)
    fwd, ok_f, _ = cv2.calcOpticalFlowPyrLK(last.grey, grey_now, start, guess.copy(),
                                            flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    back, ok_b, _ = cv2.calcOpticalFlowPyrLK(grey_now, last.grey, fwd, start.copy(),
                                             flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
    moved = from_opencv_pixels(fwd.reshape(-1, 2).astype(np.float64))
    ok = ok_f.ravel().astype(bool) & ok_b.ravel().astype(bool)
    ok &= np.linalg.norm(back.reshape(-1, 2) - start.reshape(-1, 2), axis=1) <= options.fb_threshold_px
    ok &= np.linalg.norm(moved - predicted[idx], axis=1) <= radius
    offsets, weights = patch_window(options.window_px)
    flow_cv = to_opencv_pixels(moved)
    grads_now = grey_and_gradients(grey_now) if grads_now is None else grads_now
    fitted_cv, _, ncc = refine_affine(grads_now, templates[idx], flow_cv,
                                      np.repeat(np.eye(2)[None], len(idx), 0), offsets, weights)
    ok &= (ncc >= options.min_ncc) & (np.linalg.norm(fitted_cv - flow_cv, axis=1) <= options.max_refine_shift_px)
    moved = from_opencv_pixels(fitted_cv)
    ok &= (moved[:, 0] >= margin) & (moved[:, 0] < width - margin) & (moved[:, 1] >= margin)
    ok &= moved[:, 1] < height - margin
    if ok.any():
        F = _fundamental(last.shared_then, last.shared_now, options.epipolar_px)
        ok &= F is not None and epipolar_distance_px(F, last.xy[idx], moved) <= options.epipolar_px
    found[idx], xy_now[idx] = ok, moved
    return xy_now, found
