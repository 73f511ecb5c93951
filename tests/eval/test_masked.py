"""PSNR / SSIM over the static part of a frame: the whole-image metrics when nothing is masked, exact values on a
known case, and the moving pixels ignored."""

from __future__ import annotations

import math

import pytest
import torch
from pytorch_msssim import SSIM
from torchmetrics.image import PeakSignalNoiseRatio

from sc4dgs_ns.eval.masked import masked_psnr, masked_ssim

H, W = 30, 40


def _pair(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    gt = 0.2 + 0.6 * torch.rand(1, 3, H, W, generator=generator)  # [1, 3, H, W]
    pred = (gt + 0.05 * torch.randn(1, 3, H, W, generator=generator)).clamp(0, 1)
    return pred, gt


def test_everything_kept_gives_the_whole_image_metrics():
    pred, gt = _pair()
    keep = torch.ones(H, W, dtype=torch.bool)
    ssim = SSIM(data_range=1.0, size_average=True, channel=3)  # splatfacto's SSIM
    assert masked_psnr(pred, gt, keep) == pytest.approx(float(PeakSignalNoiseRatio(data_range=1.0)(pred, gt)),
                                                        abs=1e-4)
    assert masked_ssim(pred, gt, keep, ssim.win) == pytest.approx(float(ssim(gt, pred)), abs=1e-5)


def test_known_errors_inside_and_outside_the_mask():
    gt = torch.full((1, 3, H, W), 0.5)
    moving = torch.zeros(H, W, dtype=torch.bool)
    moving[:, :12] = True
    pred = gt + torch.where(moving, 0.2, 0.01)  # errors of 0.2 on the moving pixels, 0.01 on the static ones
    assert masked_psnr(pred, gt, ~moving) == pytest.approx(-10 * math.log10(0.01 ** 2), abs=1e-3)  # 40 dB
    share = 12 / W
    whole = -10 * math.log10(share * 0.2 ** 2 + (1 - share) * 0.01 ** 2)
    assert masked_psnr(pred, gt, torch.ones(H, W, dtype=torch.bool)) == pytest.approx(whole, abs=1e-3)
    assert math.isnan(masked_psnr(pred, gt, torch.zeros(H, W, dtype=torch.bool)))


def test_ssim_ignores_windows_centred_on_moving_pixels():
    pred, gt = _pair(1)
    moving = torch.zeros(H, W, dtype=torch.bool)
    moving[:, :8] = True
    damaged = pred.clone()
    damaged[..., :8] = 1.0 - damaged[..., :8]  # the moving region, badly reconstructed
    win = SSIM(data_range=1.0, channel=3).win
    static = ~moving
    static[:, :13] = False  # windows (11 px) centred here reach into the damaged columns
    assert masked_ssim(damaged, gt, static, win) == pytest.approx(masked_ssim(pred, gt, static, win), abs=1e-6)
    everything = torch.ones(H, W, dtype=torch.bool)
    assert masked_ssim(damaged, gt, everything, win) < masked_ssim(pred, gt, everything, win) - 0.05
    assert masked_ssim(gt, gt, static, win) == pytest.approx(1.0, abs=1e-6)
