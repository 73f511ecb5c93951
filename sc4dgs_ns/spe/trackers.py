"""Point trackers behind one protocol (CoTracker's shapes): pyramidal Lucas-Kanade refined by an affine patch fit,
with a forward-backward check (CPU, default), and CoTracker exported to ONNX, run by onnxruntime with windowing for
long videos."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Optional, Protocol

import cv2
import numpy as np

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.geometry import from_opencv_pixels, to_opencv_pixels
from sc4dgs_ns.spe.config import SpeConfig


class Tracker(Protocol):
    """Tracks query points through a video."""

    def track(self, frames_rgb: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Track points forward from their query frames.

        Args:
            frames_rgb: ``[T, H, W, 3]`` uint8 video.
            queries: ``[Q, 3]`` (frame index, x, y), x and y in the project pixel convention (pixel centre at +0.5).

        Returns:
            tracks ``[T, Q, 2]`` float32 (x, y) and visible ``[T, Q]`` bool; both are meaningful only for frames at or
            after each query's frame (earlier frames hold the query position, not visible).
        """
        ...


def _check_queries(frames_rgb: np.ndarray, queries: np.ndarray) -> np.ndarray:
    if frames_rgb.ndim != 4 or frames_rgb.shape[-1] != 3:
        raise ValueError(f"frames_rgb must be [T, H, W, 3], got {frames_rgb.shape}")
    if queries.ndim != 2 or queries.shape[1] != 3:
        raise ValueError(f"queries must be [Q, 3] (t, x, y), got {queries.shape}")
    frame_index = np.rint(queries[:, 0]).astype(np.int64)  # [Q]
    if len(frame_index) and (frame_index.min() < 0 or frame_index.max() >= len(frames_rgb)):
        raise ValueError(f"query frames must be in [0, {len(frames_rgb)}), "
                         f"got {frame_index.min()}..{frame_index.max()}")
    return frame_index


def _inside(xy: np.ndarray, width: int, height: int) -> np.ndarray:
    """``[P]`` bool: points ``[P, 2]`` (project convention) inside the image area [0, W) x [0, H)."""
    return (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)


def patch_offsets(radius_px: int) -> np.ndarray:
    """Integer offsets ``[S, 2]`` (dx, dy) of a ``(2r + 1)^2`` square patch, row-major."""
    d = np.arange(-radius_px, radius_px + 1, dtype=np.float32)
    dy, dx = np.meshgrid(d, d, indexing="ij")
    return np.stack([dx.ravel(), dy.ravel()], axis=-1)


def sample_patches(image: np.ndarray, centres_cv: np.ndarray, affine: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Bilinear samples ``[P, S(, C)]`` of ``image`` ``[H, W(, C)]`` float32 at ``centre + affine @ offset``
    (OpenCV pixels; ``centres_cv`` ``[P, 2]``, ``affine`` ``[P, 2, 2]``, ``offsets`` ``[S, 2]``); outside the image
    the border repeats. OpenCV interpolates at 1/32 pixel steps."""
    ux, uy = offsets[None, :, 0], offsets[None, :, 1]  # [1, S]
    map_x = (centres_cv[:, :1] + affine[:, 0, :1] * ux + affine[:, 0, 1:] * uy).astype(np.float32)  # [P, S]
    map_y = (centres_cv[:, 1:] + affine[:, 1, :1] * ux + affine[:, 1, 1:] * uy).astype(np.float32)
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def refine_affine(image_and_grads: np.ndarray, template: np.ndarray, centres_cv: np.ndarray, affine: np.ndarray,
                  offsets: np.ndarray, weights: np.ndarray, prior_strength: float = 1.0, iterations: int = 8,
                  tolerance_px: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton fit of each point's affine patch warp (with gain and bias) to its template.

    Minimises over centre c, warp A, gain a and bias b:
    ``sum_s w_s (I(c + A u_s) - a T_s - b)^2 + prior_strength * sum_k H_kk (A_k - A0_k)^2``; the prior (relative to
    the data curvature H_kk of each entry of A at the start) keeps A near its value on the previous frame, so that a
    patch whose structure cannot pin down an affine warp still gets its translation right.

    Args:
        image_and_grads: ``[H, W, 3]`` float32 grey image, d/dx, d/dy.
        template: ``[P, S]`` template samples at the offsets ``[S, 2]`` around each point in its query frame.
        centres_cv: ``[P, 2]`` initial centres (OpenCV pixels); affine: ``[P, 2, 2]`` initial warps A0.
        weights: ``[S]`` window weights.

    Returns:
        centres ``[P, 2]``, affine ``[P, 2, 2]``, weighted normalised cross-correlation ``[P]`` of the fit.
    """
    num = len(centres_cv)
    centres, affine = centres_cv.astype(np.float64).copy(), affine.astype(np.float64).copy()
    affine0 = affine.copy()
    photometric = np.tile([1.0, 0.0], (num, 1))  # [P, 2] gain, bias
    ux, uy = offsets[None, :, 0].astype(np.float64), offsets[None, :, 1].astype(np.float64)  # [1, S]
    prior = np.zeros((num, 8))
    active = np.ones(num, dtype=bool)
    for iteration in range(iterations):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        samples = sample_patches(image_and_grads, centres[idx], affine[idx], offsets).astype(np.float64)
        img, gx, gy = samples[..., 0], samples[..., 1], samples[..., 2]  # [p, S] each
        t = template[idx].astype(np.float64)
        residual = img - photometric[idx, :1] * t - photometric[idx, 1:]  # [p, S]
        jac = np.stack([gx, gy, gx * ux, gx * uy, gy * ux, gy * uy, -t, -np.ones_like(t)], axis=-1)  # [p, S, 8]
        wj_t = (jac * weights[None, :, None]).transpose(0, 2, 1)  # [p, 8, S]
        hess = wj_t @ jac  # [p, 8, 8]
        if iteration == 0:
            prior[:, 2:6] = prior_strength * np.diagonal(hess, axis1=1, axis2=2)[:, 2:6]
        lam = prior[idx]  # [p, 8]
        deviation = np.zeros((idx.size, 8))
        deviation[:, 2:6] = (affine[idx] - affine0[idx]).reshape(-1, 4)
        grad = (wj_t @ residual[..., None])[..., 0] + lam * deviation  # [p, 8]
        damping = 1e-6 * np.trace(hess, axis1=1, axis2=2)[:, None] + 1e-9
        step = -np.linalg.solve(hess + (lam + damping)[:, :, None] * np.eye(8)[None], grad[..., None])[..., 0]
        centres[idx] += step[:, :2]
        affine[idx] += step[:, 2:6].reshape(-1, 2, 2)
        photometric[idx] += step[:, 6:]
        active[idx] = np.abs(step[:, :2]).max(axis=-1) > tolerance_px
    img = sample_patches(image_and_grads, centres, affine, offsets)[..., 0].astype(np.float64)
    return centres, affine, _weighted_ncc(img, template.astype(np.float64), weights)


def _weighted_ncc(a: np.ndarray, b: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted normalised cross-correlation of rows ``[P, S]`` -> ``[P]`` (0 where a row is flat)."""
    w = weights[None] / weights.sum()
    da = a - (a * w).sum(axis=1, keepdims=True)
    db = b - (b * w).sum(axis=1, keepdims=True)
    denom = np.sqrt((w * da * da).sum(axis=1) * (w * db * db).sum(axis=1))
    return np.where(denom > 1e-9, (w * da * db).sum(axis=1) / np.maximum(denom, 1e-9), 0.0)


class FrameMotion:
    """Homographies between frames from SIFT matches (OpenCV; Lowe's ratio test, RANSAC), with the features of the
    frames met so far kept by content: the global motion that seeds Lucas-Kanade across displacements its pyramid
    cannot reach (one frame per camera position, fast pans)."""

    def __init__(self, ratio: float = 0.8, ransac_px: float = 3.0, min_matches: int = 12, keep: int = 64) -> None:
        self.ratio, self.ransac_px, self.min_matches, self.keep = ratio, ransac_px, min_matches, keep
        self.sift = cv2.SIFT_create()
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)
        self.features: dict[bytes, tuple[np.ndarray, Optional[np.ndarray]]] = {}

    def _features(self, grey: np.ndarray) -> tuple[np.ndarray, Optional[np.ndarray]]:
        key = hashlib.blake2b(grey.tobytes(), digest_size=16).digest()
        if key not in self.features:
            if len(self.features) >= self.keep:
                self.features.pop(next(iter(self.features)))
            keypoints, descriptors = self.sift.detectAndCompute(grey, None)
            self.features[key] = (np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2), descriptors)
        return self.features[key]

    def homography(self, grey0: np.ndarray, grey1: np.ndarray) -> Optional[np.ndarray]:
        """``[3, 3]`` OpenCV-pixel homography from ``grey0`` to ``grey1`` ``[H, W]`` uint8, or None (too few
        matches)."""
        xy0, d0 = self._features(grey0)
        xy1, d1 = self._features(grey1)
        if d0 is None or d1 is None or len(d0) < self.min_matches or len(d1) < 2:
            return None
        pairs = [m for m in self.matcher.knnMatch(d0, d1, k=2)
                 if len(m) == 2 and m[0].distance < self.ratio * m[1].distance]
        if len(pairs) < self.min_matches:
            return None
        src = xy0[[m[0].queryIdx for m in pairs]]
        dst = xy1[[m[0].trainIdx for m in pairs]]
        H, inliers = cv2.findHomography(src, dst, cv2.RANSAC, self.ransac_px)
        if H is None or int(inliers.sum()) < self.min_matches:
            return None
        return H


def homography_jacobian(H: np.ndarray, xy_cv: np.ndarray) -> np.ndarray:
    """``[P, 2, 2]`` derivative of the homography ``H`` ``[3, 3]`` at the points ``[P, 2]`` (OpenCV pixels)."""
    p = np.concatenate([xy_cv, np.ones((len(xy_cv), 1))], 1) @ H.T  # [P, 3]
    w = p[:, 2:3]
    return (H[None, :2, :2] - (p[:, :2, None] / w[..., None]) * H[None, 2:3, :2]) / w[..., None]


class LucasKanadeTracker:
    """Pyramidal Lucas-Kanade (OpenCV) from frame to frame, each step refined by fitting an affine warp of the
    point's patch from its query frame (Shi-Tomasi style), which removes the drift and the bias that a plain
    translation model picks up when the patch rotates or scales.

    When a step keeps fewer than ``guided_below`` of its points (a displacement beyond the pyramid's reach), all of
    them are tracked again from the position and warp that the homography of SIFT matches between the two frames
    predicts (:class:`FrameMotion`), with the same checks: the few that the plain flow kept across such a motion are
    often false matches on repeated texture.

    A point is invisible from its query frame on when its patch does not constrain both directions (a plain edge or a
    flat area: smaller structure-tensor eigenvalue below ``min_eigen`` or below ``min_corner_ratio`` times the larger);
    it is dropped, and stays invisible from then on, when its forward-backward round trip misses by more than
    ``fb_threshold_px``, the fitted patch no longer matches (NCC below ``min_ncc``, or the fit moves more than
    ``max_refine_shift_px`` from the flow), or it leaves the image.
    """

    def __init__(self, window_px: int = 21, pyramid_levels: int = 3, fb_threshold_px: float = 1.0,
                 min_corner_ratio: float = 0.15, min_eigen: float = 4.0, min_ncc: float = 0.95,
                 affine_prior: float = 1.0, max_refine_shift_px: float = 1.0, max_iterations: int = 30,
                 epsilon_px: float = 0.01, guided_below: float = 0.5) -> None:
        self.window_px = window_px
        self.pyramid_levels = pyramid_levels
        self.fb_threshold_px = fb_threshold_px
        self.min_corner_ratio = min_corner_ratio
        self.min_eigen = min_eigen
        self.min_ncc = min_ncc
        self.affine_prior = affine_prior
        self.max_refine_shift_px = max_refine_shift_px
        self.criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, max_iterations, epsilon_px)
        self.guided_below = guided_below
        self.motion = FrameMotion() if guided_below > 0 else None
        self.offsets = patch_offsets(window_px // 2)  # [S, 2]
        sigma = window_px / 4
        self.weights = np.exp(-(self.offsets ** 2).sum(-1) / (2 * sigma * sigma)).astype(np.float64)  # [S]

    def _trackable(self, grad_x: np.ndarray, grad_y: np.ndarray) -> np.ndarray:
        """``[P]`` bool: patches whose gradients ``[P, S]`` constrain both directions (not a plain edge or flat)."""
        w = self.weights[None] / self.weights.sum()
        gxx, gxy, gyy = (w * grad_x * grad_x).sum(1), (w * grad_x * grad_y).sum(1), (w * grad_y * grad_y).sum(1)
        half_trace, det = (gxx + gyy) / 2, gxx * gyy - gxy * gxy
        spread = np.sqrt(np.maximum(half_trace ** 2 - det, 0.0))
        eig_min, eig_max = half_trace - spread, half_trace + spread  # [P] structure tensor eigenvalues
        return (eig_min >= self.min_eigen) & (eig_min >= self.min_corner_ratio * eig_max)

    def _flow(self, grey0: np.ndarray, grey1: np.ndarray, xy_cv: np.ndarray,
              guess_cv: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV-convention points ``[P, 2]`` in ``grey0`` -> positions ``[P, 2]`` in ``grey1`` and ok ``[P]``
        (starting from ``guess_cv`` ``[P, 2]`` when given)."""
        guess = None if guess_cv is None else guess_cv.reshape(-1, 1, 2).astype(np.float32).copy()
        moved, status, _ = cv2.calcOpticalFlowPyrLK(
            grey0, grey1, xy_cv.reshape(-1, 1, 2).astype(np.float32), guess,
            winSize=(self.window_px, self.window_px), maxLevel=self.pyramid_levels, criteria=self.criteria,
            flags=0 if guess is None else cv2.OPTFLOW_USE_INITIAL_FLOW)
        return moved.reshape(-1, 2), status.reshape(-1).astype(bool)

    def _step(self, grey0: np.ndarray, grey1: np.ndarray, image1: np.ndarray, template: np.ndarray,
              start_cv: np.ndarray, affine: np.ndarray, H: Optional[np.ndarray] = None):
        """One frame step of points ``[P, 2]`` (OpenCV pixels) with warps ``[P, 2, 2]``: flow (from the homography
        ``H``'s prediction when given), forward-backward check, patch fit -> positions, warps, ok ``[P]``."""
        guess = back_guess = None
        if H is not None:
            guess = cv2.perspectiveTransform(start_cv.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
            affine = homography_jacobian(H, start_cv) @ affine
        fwd, ok_fwd = self._flow(grey0, grey1, start_cv, guess)
        if H is not None:
            back_guess = cv2.perspectiveTransform(fwd.reshape(-1, 1, 2).astype(np.float64),
                                                  np.linalg.inv(H)).reshape(-1, 2)
        back, ok_back = self._flow(grey1, grey0, fwd, back_guess)
        ok = ok_fwd & ok_back & (np.linalg.norm(back - start_cv, axis=-1) <= self.fb_threshold_px)
        refined, refined_affine, ncc = refine_affine(image1, template, fwd, affine, self.offsets, self.weights,
                                                     self.affine_prior)
        ok &= (ncc >= self.min_ncc) & (np.linalg.norm(refined - fwd, axis=-1) <= self.max_refine_shift_px)
        return refined, refined_affine, ok

    def track(self, frames_rgb: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        frame_index = _check_queries(frames_rgb, queries)
        num_frames, height, width = frames_rgb.shape[:3]
        num_queries = len(queries)
        pos = queries[:, 1:3].astype(np.float32).copy()  # [Q, 2] current position, project convention
        tracks = np.repeat(pos[None], num_frames, axis=0)  # [T, Q, 2]
        visible = np.zeros((num_frames, num_queries), dtype=bool)  # [T, Q]
        if num_queries == 0:
            return tracks, visible
        alive = np.zeros(num_queries, dtype=bool)  # [Q]
        affine = np.repeat(np.eye(2)[None], num_queries, axis=0)  # [Q, 2, 2] patch warp since the query frame
        template = np.zeros((num_queries, len(self.offsets)), dtype=np.float32)  # [Q, S]
        cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

        def frame(t: int) -> tuple[np.ndarray, np.ndarray]:
            """Frame t as uint8 grey ``[H, W]`` and float32 (grey, d/dx, d/dy) ``[H, W, 3]``."""
            if t not in cache:
                grey = cv2.cvtColor(frames_rgb[t], cv2.COLOR_RGB2GRAY)
                grey_f = grey.astype(np.float32)
                grads = [cv2.Sobel(grey_f, cv2.CV_32F, dx, 1 - dx, ksize=1, scale=0.5) for dx in (1, 0)]
                cache[t] = (grey, np.ascontiguousarray(np.stack([grey_f, *grads], axis=-1)))
            return cache[t]

        for t in range(int(frame_index.min()), num_frames):
            starting = np.nonzero(frame_index == t)[0]
            if starting.size:
                samples = sample_patches(frame(t)[1], to_opencv_pixels(pos[starting]), affine[starting],
                                         self.offsets)  # [P, S, 3]
                template[starting] = samples[..., 0]
                trackable = self._trackable(samples[..., 1], samples[..., 2])
                alive[starting] = _inside(pos[starting], width, height) & trackable
            visible[t] = alive
            started = frame_index <= t
            tracks[t, started] = pos[started]
            idx = np.nonzero(alive)[0]
            if t == num_frames - 1 or (idx.size == 0 and not (frame_index > t).any()):
                tracks[t:, started] = pos[started]  # dead points stay where they were last seen
                break
            if idx.size == 0:
                continue
            start_cv = to_opencv_pixels(pos[idx])
            (grey0, _), (grey1, image1) = frame(t), frame(t + 1)
            refined, refined_affine, ok = self._step(grey0, grey1, image1, template[idx], start_cv, affine[idx])
            if self.motion is not None and ok.mean() < self.guided_below:
                H = self.motion.homography(grey0, grey1)
                if H is not None:  # the plain flow's survivors may be false matches on repeated texture: redo all
                    refined, refined_affine, ok = self._step(grey0, grey1, image1, template[idx], start_cv,
                                                             affine[idx], H)
            moved = from_opencv_pixels(refined).astype(np.float32)
            ok &= _inside(moved, width, height)
            pos[idx[ok]] = moved[ok]
            affine[idx[ok]] = refined_affine[ok]
            alive[idx[~ok]] = False
            cache.pop(t - 1, None)
        return tracks, visible


ONNX_INPUTS = {"video": 5, "queries": 3}  # name -> rank: video [1, T, 3, H, W] float32 0..255, queries [1, Q, 3]
ONNX_OUTPUTS = {"tracks": 4, "visibility": 3}  # tracks [1, T, Q, 2], visibility [1, T, Q] (bool or probability)


class OnnxCoTracker:
    """CoTracker exported to ONNX (signature in docs/cotracker_onnx.md), run by onnxruntime on CUDA when available.

    The model sees the video in windows of ``window`` frames that overlap by ``overlap`` frames; a point still visible
    inside the overlap is re-queried there at its last visible position, which chains tracks across windows. Model
    coordinates follow CoTracker (pixel centres at integers); frames are resized when the model has a fixed size.
    """

    def __init__(self, model_path: Path, window: Optional[int] = None, overlap: int = 4,
                 providers: Optional[list[str]] = None) -> None:
        import onnxruntime as ort

        model_path = Path(model_path)
        if not model_path.is_file():
            raise InputError(f"{model_path}: CoTracker ONNX model not found; export one (docs/cotracker_onnx.md) "
                             "or use --tracker lucas-kanade")
        if providers is None:
            available = ort.get_available_providers()
            providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]
        try:
            self.session = ort.InferenceSession(str(model_path), providers=providers)
        except Exception as exc:  # onnxruntime raises its own types for protobuf and graph errors
            reason = str(exc).splitlines()[0][:160]
            raise InputError(f"{model_path}: not a loadable ONNX model ({reason}); re-export it") from None
        inputs = {i.name: i.shape for i in self.session.get_inputs()}
        outputs = {o.name: o.shape for o in self.session.get_outputs()}
        for kind, got, want in (("inputs", inputs, ONNX_INPUTS), ("outputs", outputs, ONNX_OUTPUTS)):
            if set(got) != set(want) or any(len(got[name]) != rank for name, rank in want.items()):
                expected = ", ".join(f"{n} (rank {r})" for n, r in want.items())
                found = ", ".join(f"{n} {s}" for n, s in got.items())
                raise InputError(f"{model_path}: wrong ONNX signature: {kind} must be {expected}, found {found}; "
                                 "see docs/cotracker_onnx.md")
        video_shape = inputs["video"]
        fixed_window = video_shape[1] if isinstance(video_shape[1], int) else None
        if window is not None and fixed_window is not None and window != fixed_window:
            raise InputError(f"--onnx-window={window}: {model_path} has a fixed window of {fixed_window} frames")
        self.window = window if window is not None else fixed_window
        self.fixed_window = fixed_window is not None
        if self.window is not None and not 1 <= overlap < self.window:
            raise InputError(f"--onnx-overlap={overlap}: must be in [1, window={self.window})")
        self.overlap = overlap
        fixed_size = all(isinstance(d, int) for d in video_shape[3:5])
        self.model_hw = (int(video_shape[3]), int(video_shape[4])) if fixed_size else None

    def _run(self, chunk: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One window: ``[L, H, W, 3]`` uint8 + ``[Q, 3]`` model-space queries -> ``[L, Q, 2]``, ``[L, Q]`` bool."""
        length = len(chunk)
        if self.model_hw is not None and chunk.shape[1:3] != self.model_hw:
            chunk = np.stack([cv2.resize(f, self.model_hw[::-1], interpolation=cv2.INTER_AREA) for f in chunk])
        if self.fixed_window and length < self.window:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], self.window - length, axis=0)])
        video = np.ascontiguousarray(chunk.transpose(0, 3, 1, 2)[None], dtype=np.float32)  # [1, L, 3, H, W]
        tracks, visibility = self.session.run(
            ["tracks", "visibility"], {"video": video, "queries": queries[None].astype(np.float32)})
        return tracks[0, :length].astype(np.float32), np.asarray(visibility[0, :length]).astype(np.float32) > 0.5

    def track(self, frames_rgb: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        frame_index = _check_queries(frames_rgb, queries)
        num_frames, height, width = frames_rgb.shape[:3]
        scale = np.ones(2) if self.model_hw is None else np.array([self.model_hw[1] / width,
                                                                   self.model_hw[0] / height])
        tracks = np.repeat(queries[None, :, 1:3].astype(np.float32), num_frames, axis=0)  # [T, Q, 2]
        visible = np.zeros((num_frames, len(queries)), dtype=bool)  # [T, Q]
        current_frame = frame_index.copy()  # [Q] frame where each point is (re-)queried
        current_xy = queries[:, 1:3].astype(np.float64).copy()  # [Q, 2] project convention
        active = np.ones(len(queries), dtype=bool)  # [Q] still being chained
        window = self.window or num_frames
        start = int(frame_index.min()) if len(queries) else num_frames
        while start < num_frames:
            end = min(start + window, num_frames)
            sel = np.nonzero(active & (current_frame >= start) & (current_frame < end))[0]
            if sel.size == 0:
                pending = active & (current_frame >= end)
                if not pending.any():
                    break
                start = int(current_frame[pending].min())
                continue
            model_queries = np.concatenate([(current_frame[sel] - start)[:, None],
                                            to_opencv_pixels(current_xy[sel] * scale)], axis=1)
            chunk_tracks, chunk_visible = self._run(frames_rgb[start:end], model_queries)
            chunk_tracks = from_opencv_pixels(chunk_tracks) / scale  # [L, S, 2] project convention
            after = np.arange(start, end)[:, None] >= current_frame[sel][None]  # [L, S]
            rows = slice(start, end)
            tracks[rows, sel] = np.where(after[..., None], chunk_tracks, tracks[rows, sel])
            visible[rows, sel] = np.where(after, chunk_visible, visible[rows, sel])
            if end == num_frames:
                break
            next_start = max(start + 1, end - self.overlap)
            seen = chunk_visible & after  # [L, S]
            last_seen = np.where(seen.any(axis=0), end - 1 - np.argmax(seen[::-1], axis=0), -1)  # [S] absolute
            chained = last_seen >= next_start
            current_frame[sel[chained]] = last_seen[chained]
            current_xy[sel[chained]] = chunk_tracks[last_seen[chained] - start, np.nonzero(chained)[0]]
            active[sel[~chained]] = False
            start = next_start
        return tracks, visible


def make_tracker(config: SpeConfig) -> Tracker:
    """The tracker that ``config.tracker`` names."""
    if config.tracker == "cotracker-onnx":
        if config.onnx_model is None:
            raise InputError("--onnx-model: needed with --tracker cotracker-onnx; give the exported CoTracker .onnx")
        return OnnxCoTracker(config.onnx_model, window=config.onnx_window, overlap=config.onnx_overlap)
    return LucasKanadeTracker(window_px=config.lk_window_px, pyramid_levels=config.lk_pyramid_levels,
                              fb_threshold_px=config.fb_threshold_px, min_corner_ratio=config.lk_min_corner_ratio,
                              min_ncc=config.lk_min_ncc, guided_below=config.lk_guided_below)
