"""Synthetic structural-point tracks with known cameras, shaped like SPE's ``tracks.npz`` (for calibration tests)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from sc4dgs_ns.geometry import intrinsics_matrix, make_w2c, project_points


@dataclass
class SyntheticTracks:
    points_2d: np.ndarray  # [N, tau, 2] pixel-centre convention, -1 empty
    point_ids: np.ndarray  # [N, tau] -1 empty
    num_points: int
    width: int
    height: int
    w2c: np.ndarray  # [N, 4, 4] ground-truth OpenCV world-to-camera
    focal_px: float
    points_3d: np.ndarray  # [H, 3] ground-truth points

    def tracks_dict(self) -> dict:
        n = len(self.w2c)
        return {
            "points_2d": self.points_2d, "point_ids": self.point_ids, "num_points": self.num_points,
            "image_size": np.array([self.width, self.height]),
            "frame_names": np.array([f"{i:05d}" for i in range(n)]),
            "times": np.linspace(0, 1, n, dtype=np.float32),
            "config_json": np.asarray("{}"),  # made by this generator, not by an SpeConfig
        }


def look_at_w2c(centre: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, -1.0, 0.0])) -> np.ndarray:
    """OpenCV ``w2c`` [4, 4] of a camera at ``centre`` looking at ``target`` (world y down)."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(-up, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world
    return make_w2c(R, -R @ centre)


def camera_path(kind: str, num_frames: int, rng: np.random.Generator) -> np.ndarray:
    """Ground-truth ``w2c`` [N, 4, 4] for ``orbit`` (arc around the origin), ``rotate`` (pure yaw) or ``static``."""
    s = np.linspace(0.0, 1.0, num_frames)
    if kind == "orbit":
        angles = np.deg2rad(-30 + 60 * s)
        centres = np.stack([4 * np.sin(angles), -0.3 * np.sin(3 * angles), -4 * np.cos(angles)], 1)
        return np.stack([look_at_w2c(c, np.array([0.0, 0.0, 0.0])) for c in centres])
    if kind == "rotate":
        yaw = np.deg2rad(-35 + 70 * s)
        pitch = np.deg2rad(5 * np.sin(2 * np.pi * s))
        Rs = Rotation.from_euler("yx", np.stack([yaw, pitch], 1)).as_matrix()
        centres = 0.02 * np.stack([s, 0.3 * s, 0 * s], 1)  # a little translation (< 2 % of the depth)
        return np.stack([make_w2c(R.T, -R.T @ c) for R, c in zip(Rs, centres)])
    if kind == "static":
        return np.repeat(np.eye(4)[None], num_frames, 0)
    raise ValueError(kind)


def make_tracks(kind: str = "orbit", num_frames: int = 40, width: int = 320, height: int = 240,
                focal_px: float = 260.0, per_frame: int = 100, noise_px: float = 0.3, outlier_fraction: float = 0.01,
                span: tuple[int, int] = (8, 30), seed: int = 0) -> SyntheticTracks:
    """Random 3D points seen by a GT camera path, each tracked over one contiguous run of frames (as SPE does)."""
    rng = np.random.default_rng(seed)
    w2c = camera_path(kind, num_frames, rng)
    K = intrinsics_matrix(focal_px, focal_px, width / 2, height / 2)
    num_candidates = per_frame * num_frames * 3
    if kind == "orbit":
        pts = rng.uniform([-2, -1.5, -2], [2, 1.5, 2], (num_candidates, 3))
    else:  # points on a far shell around the camera
        dirs = rng.normal(size=(num_candidates, 3))
        dirs[:, 1] *= 0.4
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        pts = dirs * rng.uniform(4, 8, (num_candidates, 1))
    uv, depth = project_points(pts[None], w2c, K)  # [N, P, 2], [N, P]
    inside = (depth > 0.1) & (uv[..., 0] > 1) & (uv[..., 0] < width - 1) & (uv[..., 1] > 1) & (uv[..., 1] < height - 1)
    return _tracks_from_projections(uv, inside, pts, w2c, width, height, focal_px, per_frame, noise_px,
                                    outlier_fraction, span, rng)


def _tracks_from_projections(uv: np.ndarray, visible: np.ndarray, pts: np.ndarray, w2c: np.ndarray, width: int,
                             height: int, focal_px: float, per_frame: int, noise_px: float, outlier_fraction: float,
                             span: tuple[int, int], rng: np.random.Generator) -> SyntheticTracks:
    """Tracks of candidate points ``pts`` [P, 3] projected at ``uv`` [N, P, 2] where ``visible`` [N, P]: each one
    tracked over one contiguous run of random length, thinned to about ``per_frame`` per frame, with noise and
    outliers."""
    num_frames, num_candidates = visible.shape
    inside = visible
    starts = rng.integers(-span[1] // 2, num_frames, num_candidates)
    lengths = rng.integers(span[0], span[1] + 1, num_candidates)
    frame_idx = np.arange(num_frames)[:, None]
    alive = (frame_idx >= starts) & (frame_idx < starts + lengths) & inside
    # keep a point only if visible over its whole run (contiguous), then thin to ~per_frame per frame
    run_ok = alive.sum(0) >= np.minimum(span[0], num_frames) // 2
    alive &= run_ok
    density = alive.sum(1).mean()
    keep = rng.random(num_candidates) < min(1.0, per_frame / max(density, 1))
    alive &= keep
    used = np.flatnonzero(alive.any(0))
    alive, uv, pts = alive[:, used], uv[:, used], pts[used]
    tau = int(alive.sum(1).max())
    points_2d = -np.ones((num_frames, tau, 2), np.float32)
    point_ids = -np.ones((num_frames, tau), np.int32)
    for i in range(num_frames):
        ids = np.flatnonzero(alive[i])
        obs = uv[i, ids] + rng.normal(0, noise_px, (len(ids), 2))
        outliers = rng.random(len(ids)) < outlier_fraction
        obs[outliers] += rng.uniform(-30, 30, (int(outliers.sum()), 2))
        slots = rng.permutation(tau)[: len(ids)]
        points_2d[i, slots] = np.clip(obs, 0.01, [width - 0.01, height - 0.01])
        point_ids[i, slots] = ids
    return SyntheticTracks(points_2d, point_ids, len(used), width, height, w2c, focal_px, pts)


def scene_tracks(config, per_frame: int = 100, noise_px: float = 0.3, outlier_fraction: float = 0.01,
                 span: tuple[int, int] = (8, 30), seed: int = 0) -> SyntheticTracks:
    """Tracks of points on the static surfaces of an ``sc4dgs-synth`` scene (``config``: SynthConfig): candidates
    are ray-cast from pixels of every few frames and kept in the frames where they are in view and not occluded."""
    from sc4dgs_ns.synth.layout import build_static_scene
    from sc4dgs_ns.synth.paths import camera_path as synth_camera_path
    from sc4dgs_ns.synth.scene import ObjectsFrame, pixel_rays, trace

    rng = np.random.default_rng(seed)
    n, width, height = config.resolved_num_frames(), config.width, config.height
    focal = config.resolved_focal_px()
    K = intrinsics_matrix(focal, focal, width / 2, height / 2)
    scene = build_static_scene(config, np.random.default_rng([config.seed, 0]))
    w2c = synth_camera_path(config.preset, n)
    none = ObjectsFrame(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)),
                        np.zeros((0, 3)), scene.texture)
    seeds = np.unique(np.linspace(0, n - 1, min(n, 12)).round().astype(int))
    pts = []
    for i in seeds:
        uv = rng.uniform([1, 1], [width - 1, height - 1], (per_frame * 40 // len(seeds) + 50, 2))
        origin, dirs = pixel_rays(w2c[i], K, uv)
        t, kind, _ = trace(scene, none, origin, dirs)
        hit = np.isfinite(t) & (kind >= 0) & (kind <= 2)
        pts.append(origin + t[hit, None] * dirs[hit])
    pts = np.concatenate(pts)
    uv, depth = project_points(pts[None], w2c, K)  # [N, P, 2], [N, P]
    visible = (depth > 0.1) & (uv[..., 0] > 1) & (uv[..., 0] < width - 1) & (uv[..., 1] > 1) & (uv[..., 1] < height - 1)
    for i in range(n):  # occlusion: the ray to the point must hit nothing closer
        idx = np.flatnonzero(visible[i])
        origin, dirs = pixel_rays(w2c[i], K, uv[i, idx])
        t, _, _ = trace(scene, none, origin, dirs)
        visible[i, idx] = t > depth[i, idx] * (1 - 1e-4) - 1e-6
    return _tracks_from_projections(uv, visible, pts, w2c, width, height, focal, per_frame, noise_px,
                                    outlier_fraction, span, rng)
