"""Tests for sc4dgs_ns/spe/config.py: an invalid setting names the flag that sets it in every tool, and those flags
are the real ones (parsed by the tools' own tyro configs)."""

from __future__ import annotations

import re

import pytest
import tyro

from sc4dgs_ns.cli.calibrate import CalibrateArgs
from sc4dgs_ns.cli.spe import SpeArgs
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.ns.dataparser import Sc4dgsDataParserConfig
from sc4dgs_ns.spe.config import SpeConfig


def _flags(message: str) -> dict[str, str]:
    return {tool: flag for flag, tool in re.findall(r"(--[\w.-]+) \(([\w-]+)\)", message)}


def test_invalid_setting_names_the_flag_of_each_tool() -> None:
    with pytest.raises(InputError) as error:
        SpeConfig(lk_min_ncc=1.5).validate()
    message = str(error.value)
    assert "must be in [-1, 1]" in message and "\n" not in message
    flags = _flags(message)
    assert set(flags) == {"sc4dgs-spe", "sc4dgs-calibrate", "ns-train"}
    spe = tyro.cli(SpeArgs, args=["--data", "scene", flags["sc4dgs-spe"], "0.5"])
    calibrate = tyro.cli(CalibrateArgs, args=["--data", "scene", flags["sc4dgs-calibrate"], "0.5"])
    # ns-train takes the DataParser's fields after its subcommand: `ns-train sc4dgs ... sc4dgs-data --calibration...`
    assert message.count("sc4dgs-data " + flags["ns-train"]) == 1
    dataparser = tyro.cli(Sc4dgsDataParserConfig, args=[flags["ns-train"], "0.5"])
    assert spe.lk_min_ncc == calibrate.config.spe.lk_min_ncc == dataparser.calibration.spe.lk_min_ncc == 0.5


def test_every_invalid_field_is_named() -> None:
    for field, value in [("reseed_threshold", 200), ("maxfilter_window", 4), ("lk_window_px", 2),
                         ("fb_threshold_px", 0.0), ("onnx_overlap", 0)]:
        with pytest.raises(InputError, match=f"--{field.replace('_', '-')} \\(sc4dgs-spe\\)"):
            SpeConfig(**{field: value}).validate()


def test_pixel_sizes_shrink_with_the_frame_width() -> None:
    config = SpeConfig()
    assert config.sized_for(192) is config and config.sized_for(960) is config
    assert SpeConfig(small_frame_width_px=0).sized_for(96) == SpeConfig(small_frame_width_px=0)
    half = config.sized_for(96)
    assert (half.maxfilter_window, half.mask_dilation_px, half.border_px, half.min_distance_px,
            half.lk_window_px) == (5, 3, 4, 4.0, 11)
    assert config.sized_for(40) == half  # never below half
    for width in range(40, 200, 7):
        sized = config.sized_for(width)
        assert sized.maxfilter_window % 2 == 1 and sized.lk_window_px % 2 == 1
        assert sized.points_per_frame == config.points_per_frame and sized.lk_min_ncc == config.lk_min_ncc
        sized.validate()
    with pytest.raises(InputError, match="--small-frame-width-px"):
        SpeConfig(small_frame_width_px=-1).validate()
