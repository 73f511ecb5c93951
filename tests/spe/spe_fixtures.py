"""Small hand-made videos for the SPE tests."""

from __future__ import annotations

import cv2
import numpy as np


def blob_texture(height: int, width: int, seed: int = 0, num_shapes: int = 300) -> np.ndarray:
    """A textured RGB image ``[H, W, 3]`` uint8 of random discs and boxes (plenty of corners), lightly blurred."""
    rng = np.random.default_rng(seed)
    img = np.full((height, width, 3), 128, dtype=np.uint8)
    for _ in range(num_shapes):
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), int(rng.integers(3, 15)), color, -1, cv2.LINE_AA)
        else:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(4, 25)), y + int(rng.integers(4, 25))), color, -1)
    return cv2.GaussianBlur(img, (0, 0), 1.0)


def translated_video(num_frames: int, height: int, width: int, step_xy: tuple[float, float],
                     seed: int = 0) -> np.ndarray:
    """``[T, H, W, 3]`` frames of a texture moving by ``step_xy`` pixels per frame (cubic sub-pixel warps)."""
    big = blob_texture(height + 80, width + 80, seed, num_shapes=int(300 * (height + 80) * (width + 80) / 76800))
    frames = []
    for t in range(num_frames):
        shift = np.float32([[1, 0, step_xy[0] * t - 40], [0, 1, step_xy[1] * t - 40]])
        frames.append(cv2.warpAffine(big, shift, (width, height), flags=cv2.INTER_CUBIC))
    return np.stack(frames)
