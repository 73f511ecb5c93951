"""Small exact fixtures for the mask tests: camera paths (an arc, a pan, a hand-held pan), static points (near and at
infinity) and points moving on their own, projected by known cameras."""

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


def hand_held_pan(num_frames: int = 20, sway_m: float = 0.04) -> np.ndarray:
    """w2c [N, 4, 4]: a 0.3 rad pan about a centre that sways ``sway_m`` sideways over the video."""
    yaw = np.linspace(-0.15, 0.15, num_frames)
    rot = np.stack([np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]]) for a in yaw])
    zeros = np.zeros(num_frames)
    centres = np.stack([np.linspace(-sway_m / 2, sway_m / 2, num_frames), zeros, zeros], 1)
    return make_w2c(rot, -np.einsum("nij,nj->ni", rot, centres))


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


def planes_video(num_frames: int = 10, width: int = 96, height: int = 72, focal_px: float = 80.0,
                 background_depth: float = 40.0, near_depth: float = 3.0, mover_depth: float = 4.0,
                 mover_step: float = 0.1, mover_size_m: float = 1.0, seed: int = 0) -> dict:
    """A camera translating sideways (x) before three textured fronto-parallel rectangles, ray cast: a background
    wall at ``background_depth``, a near static slab at ``near_depth`` (left of centre) and a square at
    ``mover_depth`` (its side ``mover_size_m``, from (0.2, -1.2) right and down at frame 0) that moves down by
    ``mover_step`` per frame, across the horizontal epipolar lines. Returns a dict: rgb [N, H, W, 3] uint8, w2c
    [N, 4, 4], K [3, 3], the boolean masks [N, H, W] of the slab and of the mover (where each is the nearest
    surface), the slab's (x, y) box, the depths, and the mover's world shift per frame [N, 3]."""
    import cv2

    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (512, 512)).astype(np.float32), (0, 0), 1.2)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX)
    K = intrinsics_matrix(focal_px, focal_px, width / 2, height / 2)
    centres = np.stack([np.linspace(-0.3, 0.3, num_frames), np.zeros(num_frames), np.zeros(num_frames)], 1)
    w2c = make_w2c(np.broadcast_to(np.eye(3), (num_frames, 3, 3)).copy(), -centres)
    slab = (np.array([-0.9, -0.6]), np.array([-0.1, 0.6]))  # x, y extent at near_depth
    uv = np.stack(np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5), -1)  # [H, W, 2]
    rays = (uv - K[:2, 2]) / focal_px  # [H, W, 2] x/z, y/z
    rgb, slab_masks, mover_masks = [], [], []
    for i, c in enumerate(centres):
        low = np.array([0.2, -1.2 + mover_step * i])  # the square's corner nearest the top left
        mover = (low, low + mover_size_m)
        value = np.zeros((height, width), np.float32)
        depth = np.full((height, width), np.inf)
        masks = {}
        for name, z, box, offset in (("background", background_depth, None, 0.0), ("slab", near_depth, slab, 150.0),
                                     ("mover", mover_depth, mover, 300.0)):
            xy = c[:2] + rays * z  # [H, W, 2] world x, y where the ray meets the plane z
            if box is None:
                hit = np.ones((height, width), bool)
            else:
                hit = ((xy >= box[0]) & (xy <= box[1])).all(-1)
                xy = xy - box[0]  # the texture moves with the rectangle
            hit &= z < depth
            tex_xy = (xy * focal_px / (z if box is None else near_depth) + offset + 100.0).astype(np.float32)
            sampled = cv2.remap(texture, tex_xy[..., 0], tex_xy[..., 1], cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REFLECT)
            value = np.where(hit, sampled, value)
            depth = np.where(hit, z, depth)
            masks[name] = hit
        slab_masks.append(masks["slab"] & ~masks["mover"])
        mover_masks.append(masks["mover"])
        rgb.append(np.repeat(np.clip(value, 0, 255).astype(np.uint8)[..., None], 3, -1))
    return {"rgb": np.stack(rgb), "w2c": w2c, "K": K, "slab_masks": np.stack(slab_masks),
            "mover_masks": np.stack(mover_masks), "slab": slab, "near_depth": near_depth,
            "background_depth": background_depth, "mover_depth": mover_depth,
            "mover_shift": np.arange(num_frames)[:, None] * np.array([0.0, mover_step, 0.0])}
