"""Tests for sc4dgs_ns/cli/spe.py: the sc4dgs-spe console script end to end and its one-line errors."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from sc4dgs_ns.cli.spe import entrypoint
from sc4dgs_ns.spe.extract import StructuralPoints
from spe_fixtures import translated_video


def test_cli_writes_outputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    scene = tmp_path / "scene"
    (scene / "images").mkdir(parents=True)
    for i, img in enumerate(translated_video(6, 96, 128, (0.5, 0.2))):
        cv2.imwrite(str(scene / "images" / f"{i:03d}.png"), img[:, :, ::-1])
    monkeypatch.setattr(sys, "argv", ["sc4dgs-spe", "--data", str(scene), "--points-per-frame", "50",
                                      "--reseed-threshold", "40"])
    entrypoint()
    out = scene / "sc4dgs"
    points = StructuralPoints.load(out / "tracks.npz")
    assert points.point_ids.shape == (6, 50) and points.frame_names[0] == "000"
    assert (out / "tracks.png").is_file() and (out / "tracks.mp4").is_file()
    assert "tracks.npz" in capsys.readouterr().out
    assert sorted(p.name for p in (scene / "images").iterdir()) == [f"{i:03d}.png" for i in range(6)]


def test_cli_bad_input_exits_2(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    monkeypatch.setattr(sys, "argv", ["sc4dgs-spe", "--data", str(tmp_path / "missing")])
    with pytest.raises(SystemExit) as exc:
        entrypoint()
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "missing" in err and len(err.strip().splitlines()) == 1
    np.testing.assert_equal(list(tmp_path.iterdir()), [])


def test_cli_decodes_a_video_with_the_video_options(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    video = tmp_path / "clip.avi"
    frames = translated_video(12, 96, 128, (0.5, 0.2))
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (128, 96))
    for img in frames:
        writer.write(np.ascontiguousarray(img[:, :, ::-1]))
    writer.release()
    monkeypatch.setattr(sys, "argv", ["sc4dgs-spe", "--data", str(video), "--max-frames", "5",
                                      "--max-long-side-px", "64", "--points-per-frame", "20",
                                      "--reseed-threshold", "15"])
    entrypoint()
    points = StructuralPoints.load(tmp_path / "sc4dgs" / "tracks.npz")
    assert len(points) == 5  # --max-frames reached the decoder
    assert cv2.imread(str(next((tmp_path / "sc4dgs" / "frames").glob("*.png")))).shape[:2] == (48, 64)
