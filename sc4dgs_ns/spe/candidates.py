"""Structural point candidates of one frame: Canny edges ∩ local maxima of the summed RGB gradient magnitude,
outside the (dilated) motion mask and away from the image border."""

from __future__ import annotations

from typing import Optional

import cv2
import numpy as np

from sc4dgs_ns.geometry import from_opencv_pixels


def gradient_magnitude(rgb: np.ndarray) -> np.ndarray:
    """Per-channel Sobel gradient magnitude summed over R, G, B: ``[H, W, 3]`` uint8 -> ``[H, W]`` float32."""
    img = rgb.astype(np.float32)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)  # [H, W, 3]
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    return np.sqrt(gx * gx + gy * gy).sum(axis=-1)


def local_maxima(values: np.ndarray, window: int) -> np.ndarray:
    """``[H, W]`` bool: pixels equal to the maximum of their ``window x window`` neighbourhood and above zero."""
    kernel = np.ones((window, window), dtype=np.uint8)
    window_max = cv2.dilate(values, kernel, borderType=cv2.BORDER_REPLICATE)  # a grey dilation is a maximum filter
    return (values >= window_max) & (values > 0)


def dilate_mask(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Grow a bool mask ``[H, W]`` by a disc of ``radius_px`` pixels."""
    if radius_px <= 0:
        return mask.astype(bool)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


def contrast_thresholds(rgb: np.ndarray, quantile: float, ratio: float) -> tuple[float, float]:
    """Canny thresholds (low, high) relative to a frame's contrast: high = the ``quantile`` of the grey image's
    gradient magnitude as Canny measures it (L1 norm of the 3 x 3 Sobel), low = ``ratio`` x high."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    magnitude = np.abs(cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)) + np.abs(cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3))
    high = float(np.quantile(magnitude, quantile))
    return ratio * high, high


def structural_candidates(
    rgb: np.ndarray,
    moving: Optional[np.ndarray],
    canny_low: float,
    canny_high: float,
    window: int,
    border_px: int,
) -> np.ndarray:
    """Candidate structural points of one frame.

    Args:
        rgb: ``[H, W, 3]`` uint8 frame.
        moving: ``[H, W]`` bool motion mask, already dilated (True = moving; no candidate there), or None.
        canny_low, canny_high: Canny thresholds on the grey frame.
        window: maximum-filter window W (odd).
        border_px: candidates closer than this to the border are dropped.

    Returns:
        ``[M, 2]`` float32 (x, y) pixel centres in the project convention (top-left pixel centre at 0.5).
    """
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    edges = cv2.Canny(grey, canny_low, canny_high) > 0  # [H, W]
    keep = edges & local_maxima(gradient_magnitude(rgb), window)
    if moving is not None:
        keep &= ~moving
    if border_px > 0:
        keep[:border_px], keep[-border_px:], keep[:, :border_px], keep[:, -border_px:] = False, False, False, False
    rows, cols = np.nonzero(keep)
    return from_opencv_pixels(np.stack([cols, rows], axis=-1).astype(np.float32))  # [M, 2]


def corner_candidates(rgb: np.ndarray, moving: Optional[np.ndarray], quality: float, block_px: int,
                      border_px: int) -> np.ndarray:
    """Shi-Tomasi corners of one frame (OpenCV goodFeaturesToTrack: smaller structure-tensor eigenvalue over
    ``block_px`` x ``block_px`` above ``quality`` x the frame's largest), outside ``moving`` (``[H, W]`` bool, dilated)
    and ``border_px`` from the border -> ``[M, 2]`` float32 pixel centres (project convention)."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    allowed = np.ones(grey.shape, dtype=np.uint8)
    if moving is not None:
        allowed[moving] = 0
    if border_px > 0:
        allowed[:border_px], allowed[-border_px:], allowed[:, :border_px], allowed[:, -border_px:] = 0, 0, 0, 0
    corners = cv2.goodFeaturesToTrack(grey, maxCorners=0, qualityLevel=quality, minDistance=1, mask=allowed,
                                      blockSize=block_px)
    if corners is None:
        return np.zeros((0, 2), np.float32)
    return from_opencv_pixels(corners.reshape(-1, 2).astype(np.float32))  # [M, 2]
