"""A short training run on a real clip (DAVIS bmx-trees) must draw the scene: held-out PSNR above a floor.

On the CPU with the ``sc4dgs-cpu-smoke`` preset; on CUDA (``cuda`` marker) with the real ``sc4dgs`` preset, its
schedule shortened so that a few hundred steps pass the static warm-up, the densification and an opacity reset,
followed by ns-eval, ns-render of a camera path and sc4dgs-export, as a user runs them. A model that draws nothing
renders the background colour everywhere (about 10 dB on this clip).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BIN = Path(sys.executable).parent


def _bin(name: str) -> str:
    """A console script of this interpreter's environment, else the one on PATH (a GPU machine's /tmp/site/bin)."""
    return str(BIN / name) if (BIN / name).exists() else shutil.which(name) or name
ENV = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2")}

CPU_PSNR_FLOOR_DB = 17.0
"""sc4dgs-cpu-smoke, 200 steps (densification until step 100) on the first 30 frames at a quarter of the
resolution."""
CPU_SCHEDULE = ["--max-num-iterations", "200", "--pipeline.model.stop-split-at", "100",
                "--pipeline.datamanager.camera-res-scale-factor", "0.25"]
CPU_FRAMES = 30
CUDA_PSNR_FLOOR_DB = 17.0
"""sc4dgs with a shortened schedule, 2000 steps."""
CUDA_SCHEDULE = ["--max-num-iterations", "2000", "--pipeline.model.deformation-warmup-steps", "500",
                 "--pipeline.model.warmup-length", "200", "--pipeline.model.refine-every", "100",
                 "--pipeline.model.reset-alpha-every", "10", "--pipeline.model.resolution-schedule", "500",
                 "--pipeline.model.sh-degree-interval", "300"]
"""The sc4dgs preset's stages in 2000 steps: deformation from 500, densification from 200, opacity reset at 1000,
full resolution from 1000, SH degree 3 from 900."""


def _run(cmd: list[str], timeout: int) -> subprocess.CompletedProcess:
    result = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=timeout)
    assert result.returncode == 0, f"{' '.join(cmd)}\n{result.stdout[-2000:]}\n{result.stderr[-3000:]}"
    return result


def _train_and_eval(clip: Path, tmp_path: Path, method: str, extra: list[str], timeout: int) -> tuple[Path, dict]:
    cmd = [_bin("ns-train"), method, "--data", str(clip), "--output-dir", str(tmp_path / "runs"),
           "--experiment-name", "clip", "--timestamp", "run", "--vis", "tensorboard",
           "--steps-per-eval-all-images", "1000000", *extra, "sc4dgs-data", "--output-dir", str(tmp_path / "calib")]
    _run(cmd, timeout)
    config = tmp_path / "runs" / "clip" / method / "run" / "config.yml"
    output = tmp_path / "eval.json"
    _run([_bin("ns-eval"), "--load-config", str(config), "--output-path", str(output)], 600)
    return config, json.loads(output.read_text())["results"]


@pytest.mark.slow
def test_cpu_smoke_run_on_a_real_clip_draws_the_scene(shared_data, tmp_path):
    clip = tmp_path / "clip"  # the first frames, to keep the CPU run short
    for folder in ("images", "masks"):
        (clip / folder).mkdir(parents=True)
        for path in sorted((shared_data / "davis-bmx-trees" / folder).iterdir())[:CPU_FRAMES]:
            shutil.copy(path, clip / folder / path.name)
    _, results = _train_and_eval(clip, tmp_path, "sc4dgs-cpu-smoke", CPU_SCHEDULE, timeout=1500)
    print(f"DAVIS bmx-trees, sc4dgs-cpu-smoke on the CPU: held-out PSNR {results['psnr']:.2f} dB, static part "
          f"{results['psnr_static']:.2f} dB (SSIM {results['ssim']:.3f}, static part {results['ssim_static']:.3f})")
    assert results["psnr"] > CPU_PSNR_FLOOR_DB
    assert results["psnr_static"] > CPU_PSNR_FLOOR_DB  # the clip's masks/ reached the evaluation


@pytest.mark.cuda
def test_sc4dgs_on_cuda_trains_evaluates_renders_and_exports(shared_data, tmp_path):
    from PIL import Image
    from plyfile import PlyData

    config, results = _train_and_eval(shared_data / "davis-bmx-trees", tmp_path, "sc4dgs",
                                      [*CUDA_SCHEDULE, "--machine.device-type", "cuda"], timeout=900)
    print(f"DAVIS bmx-trees, sc4dgs (2000 steps) on CUDA: held-out PSNR {results['psnr']:.2f} dB, "
          f"SSIM {results['ssim']:.3f}, LPIPS {results['lpips']:.3f}")
    assert results["psnr"] > CUDA_PSNR_FLOOR_DB

    path = tmp_path / "fixed.json"
    _run([_bin("sc4dgs-camera-path"), "--load-config", str(config), "--output-path", str(path),
          "--kind", "fixed", "--num-frames", "4"], 300)
    frames = tmp_path / "frames"
    _run([_bin("ns-render"), "camera-path", "--load-config", str(config), "--camera-path-filename", str(path),
          "--output-path", str(frames), "--output-format", "images"], 600)
    images = sorted(frames.glob("*.jpg")) + sorted(frames.glob("*.png"))
    assert len(images) == 4
    first, last = (np.asarray(Image.open(p), dtype=np.float32) for p in (images[0], images[-1]))
    assert first.std() > 10  # a picture, not a flat background
    assert np.abs(first - last).mean() > 0.5  # the fixed camera sees the scene move over time

    ply = tmp_path / "t05.ply"
    _run([_bin("sc4dgs-export"), "--load-config", str(config), "--output-path", str(ply), "--time", "0.5"], 300)
    assert len(PlyData.read(str(ply))["vertex"].data) > 1000
