"""Fixtures for the LPIPS tests: the IQA reference pairs of ``../shared/data/iqa-reference`` (TID2013)."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import pytest
import torch


def load_rgb(path: Path, dtype: torch.dtype) -> torch.Tensor:
    """An 8-bit image file as [1, 3, H, W] RGB in [0, 1]."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, f"cannot read {path}"
    return torch.from_numpy(bgr[:, :, ::-1].copy()).permute(2, 0, 1)[None].to(dtype) / 255.0


@pytest.fixture(scope="session")
def iqa_reference(shared_data: Path):
    """(dist [5, 3, H, W], ref [5, 3, H, W] float64 RGB in [0, 1], {metric: [(score, text as written)] per pair})."""
    root = shared_data / "iqa-reference"
    with open(root / "reference_scores.csv", newline="") as f:
        rows = list(csv.reader(f))
    names = rows[0][1:]
    scores = {row[0]: [(float(text), text) for text in row[1:]] for row in rows[1:]}
    dist = torch.cat([load_rgb(root / "dist" / f"{name}.png", torch.float64) for name in names])
    ref = torch.cat([load_rgb(root / "ref" / f"{name}.png", torch.float64) for name in names])
    return dist, ref, scores

