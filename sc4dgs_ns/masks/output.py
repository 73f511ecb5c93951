"""Write a calibration's motion masks (given, or estimated: those for the training):
``<output>/masks/<frame name>.png`` (uint8, 0 = static, 255 =
moving; the format ``sc4dgs_ns.frames`` reads as a scene's ``masks/``) and the contact sheet ``<output>/masks.png``
(frames with the moving area tinted)."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from sc4dgs_ns.io_utils import atomic_dir, atomic_path
from sc4dgs_ns.masks.config import MASKS_DIR, MASKS_SHEET

TINT_RGB = np.array([255, 0, 0], np.float32)


def mask_iou(pred: np.ndarray, ref: np.ndarray) -> float:
    """Intersection over union of two bool mask stacks ``[N, H, W]`` over all their pixels (1 when both are
    empty)."""
    union = np.logical_or(pred, ref).sum()
    return float(np.logical_and(pred, ref).sum() / union) if union else 1.0


def tinted(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Frame ``[H, W, 3]`` uint8 with the pixels of ``mask`` ``[H, W]`` bool blended 40 % towards red."""
    out = rgb.copy()
    out[mask] = (0.6 * rgb[mask] + 0.4 * TINT_RGB).astype(np.uint8)
    return out


def masks_contact_sheet(rgb: np.ndarray, masks: np.ndarray, names: Sequence[str], max_frames: int = 12,
                        columns: int = 4, max_width_px: int = 1600) -> np.ndarray:
    """Evenly spaced frames ``rgb`` ``[N, H, W, 3]`` with ``masks`` ``[N, H, W]`` tinted, labelled with their
    name and moving share, in a grid ``[rows * h, columns * w, 3]`` uint8."""
    from sc4dgs_ns.spe.visualise import labelled_grid

    return labelled_grid(len(rgb), rgb.shape[2], rgb.shape[1], lambda i: tinted(rgb[i], masks[i]),
                         lambda i: f"{names[i]}  {100 * masks[i].mean():.1f} % moving", max_frames, columns,
                         max_width_px)


def write_masks(output_dir: Path, rgb: np.ndarray, masks: np.ndarray, names: Sequence[str]) -> list[str]:
    """Write ``masks`` ``[N, H, W]`` bool as ``<output_dir>/masks/<name>.png`` (the folder replaced as a whole,
    atomically) and the contact sheet ``masks.png``; returns the written paths relative to ``output_dir``."""
    output_dir = Path(output_dir)
    with atomic_dir(output_dir / MASKS_DIR) as tmp:
        for name, mask in zip(names, masks):
            if not cv2.imwrite(str(tmp / f"{name}.png"), np.where(mask, 255, 0).astype(np.uint8)):
                raise OSError(f"{output_dir / MASKS_DIR / name}.png: could not write the mask")
    with atomic_path(output_dir / MASKS_SHEET) as tmp:
        sheet = masks_contact_sheet(rgb, masks, names)
        if not cv2.imwrite(str(tmp), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
            raise OSError(f"{output_dir / MASKS_SHEET}: could not write the contact sheet")
    return [f"{MASKS_DIR}/{name}.png" for name in names] + [MASKS_SHEET]


def remove_masks(output_dir: Path) -> None:
    """Remove the masks of an earlier run from ``output_dir`` (a run without masks leaves none behind)."""
    shutil.rmtree(Path(output_dir) / MASKS_DIR, ignore_errors=True)
    (Path(output_dir) / MASKS_SHEET).unlink(missing_ok=True)
