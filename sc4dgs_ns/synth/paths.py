"""Smooth camera paths of the presets (look-at cameras, OpenCV ``w2c``; world y up, scene centre near the origin)."""

from __future__ import annotations

import numpy as np

from sc4dgs_ns.geometry import make_w2c

SCENE_TARGET = np.array([0.0, -0.2, 0.0])
"""Point the orbiting cameras look at (middle of the moving objects' region)."""


def look_at_w2c(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 1.0, 0.0])) -> np.ndarray:
    """OpenCV ``w2c`` ``[N, 4, 4]`` of cameras at ``eye`` ``[N, 3]`` looking at ``target`` ``[N, 3]`` with no roll
    (camera x right, y down in the image, z forward)."""
    forward = target - eye
    forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right, axis=-1, keepdims=True)
    down = np.cross(forward, right)
    rot = np.stack([right, down, forward], axis=-2)  # [N, 3, 3] rows are the camera axes in world
    return make_w2c(rot, -np.einsum("nij,nj->ni", rot, eye))


def camera_path(preset: str, num_frames: int) -> np.ndarray:
    """``w2c`` ``[N, 4, 4]`` of a preset's path over ``num_frames`` frames.

    * orbit: 30 degree arc of radius 3.6 m around the scene centre, height rising and falling by 0.15 m.
    * rotate: yaw sweeps 72 degrees and pitch 16 degrees while the centre moves 4 cm in all.
    * static: one fixed camera.
    * long: 100 degree arc whose radius (3.2-4.2 m) and height (0.15-0.75 m) vary, with a drifting target.
    * rig: cameras evenly spaced on a 4.8 m sideways line 3.6 m from the scene centre, heights and aim points
      staggered by a few centimetres to decimetres (a hand-placed multi-camera rig), one frame per camera.
    * pan: a tripod pan, the centre fixed: yaw sweeps 60 degrees and pitch 10 degrees (pure rotation).
    * slow_orbit: the orbit's radius and height over a 16 degree arc (at 120 frames and focal 0.8 x 320 px, about
      half a pixel per frame).
    """
    s = np.linspace(0.0, 1.0, num_frames)  # [N] path parameter
    if preset == "orbit":
        theta = np.deg2rad(-15.0 + 30.0 * s)
        eye = np.stack([3.6 * np.sin(theta), 0.45 + 0.15 * np.sin(np.pi * s), 3.6 * np.cos(theta)], axis=1)
        target = np.broadcast_to(SCENE_TARGET, eye.shape)
    elif preset == "rotate":
        eye = np.stack([0.3 + 0.02 * np.sin(2 * np.pi * s), 0.3 + 0.01 * np.cos(2 * np.pi * s),
                        np.full_like(s, 3.0)], axis=1)
        yaw = np.deg2rad(-36.0 + 72.0 * s)
        pitch = np.deg2rad(-4.0 + 8.0 * np.sin(2 * np.pi * s))
        forward = np.stack([np.sin(yaw) * np.cos(pitch), np.sin(pitch), -np.cos(yaw) * np.cos(pitch)], axis=1)
        target = eye + forward
    elif preset == "static":
        eye = np.broadcast_to(np.array([0.6, 0.5, 3.6]), (num_frames, 3)).copy()
        target = np.broadcast_to(SCENE_TARGET, eye.shape)
    elif preset == "long":
        theta = np.deg2rad(-50.0 + 100.0 * s)
        radius = 3.7 + 0.5 * np.sin(3 * np.pi * s)
        eye = np.stack([radius * np.sin(theta), 0.45 + 0.3 * np.sin(2 * np.pi * s), radius * np.cos(theta)], axis=1)
        target = SCENE_TARGET + np.stack([0.4 * np.sin(2 * np.pi * s), np.zeros_like(s), 0.3 * np.sin(np.pi * s)],
                                         axis=1)
    elif preset == "rig":
        k = np.arange(num_frames)
        eye = np.stack([-2.4 + 4.8 * s, 0.45 + 0.08 * np.sin(2.3 * k), np.full_like(s, 3.6) + 0.1 * np.cos(1.7 * k)],
                       axis=1)
        target = SCENE_TARGET + np.stack([0.3 * np.sin(1.3 * k), 0.15 * np.cos(2.9 * k), np.zeros_like(s)], axis=1)
    elif preset == "pan":
        eye = np.broadcast_to(np.array([0.3, 0.3, 3.0]), (num_frames, 3)).copy()
        yaw = np.deg2rad(-30.0 + 60.0 * s)
        pitch = np.deg2rad(-5.0 + 10.0 * np.sin(np.pi * s))
        forward = np.stack([np.sin(yaw) * np.cos(pitch), np.sin(pitch), -np.cos(yaw) * np.cos(pitch)], axis=1)
        target = eye + forward
    elif preset == "slow_orbit":
        theta = np.deg2rad(-8.0 + 16.0 * s)
        eye = np.stack([3.6 * np.sin(theta), 0.45 + 0.02 * np.sin(np.pi * s), 3.6 * np.cos(theta)], axis=1)
        target = np.broadcast_to(SCENE_TARGET, eye.shape)
    else:
        raise ValueError(f"unknown preset {preset!r}")
    return look_at_w2c(eye, np.asarray(target, dtype=np.float64))


def shake(w2c: np.ndarray, std_m: float, rng: np.random.Generator) -> np.ndarray:
    """Move each camera centre of ``w2c`` ``[N, 4, 4]`` by a random offset (std ``std_m`` metres per axis), keeping
    its rotation."""
    offsets = rng.normal(0.0, std_m, (len(w2c), 3))  # [N, 3] world
    out = w2c.copy()
    out[:, :3, 3] -= np.einsum("nij,nj->ni", w2c[:, :3, :3], offsets)
    return out
