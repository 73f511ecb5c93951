"""Small exact two-camera-path fixtures for the mask tests: static points (near and at infinity) and points moving
on their own, projected by known cameras."""

from __future__ import annotations

import numpy as np

from sc4dgs_ns.geometry import intrinsics_matrix, make_w2c
from sc4dgs_ns.synth.paths import look_at_w2c

WIDTH, HEIGHT, FOCAL = 320, 240, 260.0


def orbit_cameras(num_frames: int, translate: bool = True) -> np.ndarray:
    """w2c [N, 4, 4]: an arc around the origin (or, ``translate=False``, a pan about a fixed centre)."""
    s = np.linspace(-1, 1, num_frames)
    if translate:
        eye = np.stack([3.0 * np.sin(0.25 * s), 0.3 + 0.1 * s, 3.0 * np.cos(0.25 * s)], 1)
        return look_at_w2c(eye, np.zeros_like(eye))
    yaw = 0.3 * s
    rot = np.stack([np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]]) for a in yaw])
    return make_w2c(rot, np.zeros((num_frames, 3)))


def project(w2c: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels [N, P, 2] and depths [N, P] of world points X [N, P, 3] (one set per frame)."""
    K = intrinsics_matrix(FOCAL, FOCAL, WIDTH / 2, HEIGHT / 2)
    cam = np.einsum("nij,npj->npi", w2c[:, :3, :3], X) + w2c[:, None, :3, 3]
    uv = cam[..., :2] / cam[..., 2:] * FOCAL + K[:2, 2]
    return uv, cam[..., 2]


def tracks(num_frames: int = 12, num_static: int = 80, num_far: int = 20, num_moving: int = 15,
           translate: bool = True, noise_px: float = 0.05, seed: int = 0):
    """(point_ids [N, P], points_2d [N, P, 2], moving [P] bool, w2c [N, 4, 4]): every track seen in every frame."""
    rng = np.random.default_rng(seed)
    w2c = orbit_cameras(num_frames, translate)
    mid = w2c[num_frames // 2]
    centre = -mid[:3, :3].T @ mid[:3, 3] + 3.0 * mid[2, :3]  # 3 m ahead of the middle camera
    static = centre + rng.uniform([-1.5, -1, -1.5], [1.5, 1, 1.5], (num_static, 3))
    far = 1e4 * np.concatenate([rng.uniform(-0.3, 0.3, (num_far, 2)), np.ones((num_far, 1))], 1)
    far = far @ mid[:3, :3]  # far ahead of the middle camera
    start = centre + rng.uniform([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5], (num_moving, 3))
    velocity = rng.normal(0, 1, (num_moving, 3))
    velocity *= 0.04 / np.linalg.norm(velocity, axis=1, keepdims=True)  # 4 cm per frame
    moving_xyz = start[None] + np.arange(num_frames)[:, None, None] * velocity[None]
    X = np.concatenate([np.broadcast_to(np.concatenate([static, far]), (num_frames, num_static + num_far, 3)),
                        moving_xyz], 1)
    uv, _ = project(w2c, X)
    uv = uv + rng.normal(0, noise_px, uv.shape)
    num = X.shape[1]
    ids = np.broadcast_to(np.arange(num), (num_frames, num)).astype(np.int32).copy()
    moving = np.arange(num) >= num_static + num_far
    return ids, uv.astype(np.float32), moving, w2c
