"""The pipeline's held-out averages over frames where a metric is undefined (sc4dgs_ns/ns/pipeline.py)."""

import math

import pytest
import torch

from sc4dgs_ns.ns.pipeline import average_defined


def test_metric_undefined_in_some_frames_is_averaged_over_the_others():
    per_frame = [{"psnr_static": 20.0, "ssim_static": 0.5}, {"psnr_static": float("nan"), "ssim_static": float("nan")},
                 {"psnr_static": 30.0, "ssim_static": 0.7}]
    nerfstudio_means = {"psnr": 25.0, "psnr_std": 1.0, "psnr_static": float("nan"), "psnr_static_std": float("nan"),
                        "ssim_static": float("nan"), "ssim_static_std": float("nan")}
    result = average_defined(nerfstudio_means, per_frame, get_std=True)
    assert result["psnr_static"] == pytest.approx(25.0) and result["psnr_static_frames"] == 2
    assert result["psnr_static_std"] == pytest.approx(float(torch.tensor([20.0, 30.0]).std()))
    assert result["ssim_static"] == pytest.approx(0.6) and result["ssim_static_frames"] == 2
    assert result["psnr"] == 25.0 and result["psnr_std"] == 1.0  # defined everywhere: nerfstudio's figure stays


def test_metric_defined_everywhere_is_left_alone_and_undefined_everywhere_stays_nan():
    assert average_defined({"psnr_static": 21.0}, [{"psnr_static": 20.0}, {"psnr_static": 22.0}], False) == {
        "psnr_static": 21.0}
    result = average_defined({"psnr_static": float("nan")}, [{"psnr_static": float("nan")}], get_std=False)
    assert math.isnan(result["psnr_static"]) and result["psnr_static_frames"] == 0
