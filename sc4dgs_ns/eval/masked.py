"""PSNR and SSIM over part of an image (the static pixels of a frame, outside its motion mask).

The same definitions as the whole-image metrics nerfstudio reports (torchmetrics' PSNR with data range 1,
pytorch_msssim's SSIM with an 11-pixel Gaussian window, sigma 1.5): the mean squared error, and the mean of the SSIM
map, are taken over the kept pixels only. The SSIM map is valid where the window fits in the image, so a pixel
counts by the window centred on it.
"""

from __future__ import annotations

import math

import torch
from pytorch_msssim.ssim import gaussian_filter


def masked_psnr(pred: torch.Tensor, gt: torch.Tensor, keep: torch.Tensor) -> float:
    """PSNR (dB, data range 1) of ``pred`` against ``gt`` ``[1, C, H, W]`` over the pixels where ``keep`` ``[H, W]``
    is True; NaN when none is."""
    count = int(keep.sum())
    if count == 0:
        return float("nan")
    squared = ((pred - gt) ** 2).sum(1)[0]  # [H, W] summed over channels
    mse = float(squared[keep].sum()) / (count * pred.shape[1])
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


def ssim_map(pred: torch.Tensor, gt: torch.Tensor, window: torch.Tensor, data_range: float = 1.0,
             k: tuple[float, float] = (0.01, 0.03)) -> torch.Tensor:
    """The SSIM map ``[1, C, H - w + 1, W - w + 1]`` of ``pred`` and ``gt`` ``[1, C, H, W]`` with the separable
    Gaussian ``window`` ``[C, 1, 1, w]`` (pytorch_msssim's, whose mean is its SSIM)."""
    c1, c2 = (k[0] * data_range) ** 2, (k[1] * data_range) ** 2
    window = window.to(pred.device, dtype=pred.dtype)
    mu1, mu2 = gaussian_filter(gt, window), gaussian_filter(pred, window)
    sigma1_sq = gaussian_filter(gt * gt, window) - mu1 ** 2
    sigma2_sq = gaussian_filter(pred * pred, window) - mu2 ** 2
    sigma12 = gaussian_filter(gt * pred, window) - mu1 * mu2
    contrast_structure = (2 * sigma12 + c2) / (sigma1_sq + sigma2_sq + c2)
    return (2 * mu1 * mu2 + c1) / (mu1 ** 2 + mu2 ** 2 + c1) * contrast_structure


def masked_ssim(pred: torch.Tensor, gt: torch.Tensor, keep: torch.Tensor, window: torch.Tensor) -> float:
    """Mean SSIM of ``pred`` and ``gt`` ``[1, C, H, W]`` over the windows centred on pixels where ``keep``
    ``[H, W]`` is True (see :func:`ssim_map`); NaN when none is."""
    values = ssim_map(pred, gt, window).mean(1)[0]  # [H - w + 1, W - w + 1] averaged over channels
    border = (keep.shape[0] - values.shape[0]) // 2
    centres = keep[border: border + values.shape[0], border: border + values.shape[1]]
    return float(values[centres].mean()) if bool(centres.any()) else float("nan")
