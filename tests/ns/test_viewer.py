"""``ns-viewer`` on a trained sc4dgs checkpoint: a websocket client looks through a training camera, moves the time
slider, and the rendered frames change where the object moved while the rest of the scene stays put."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Tuple

import numpy as np
import pytest

from sc4dgs_ns.calib.export import write_colmap_model
from sc4dgs_ns.calib.optimise import Observations
from sc4dgs_ns.geometry import pixel_centres, unproject_pixels
from sc4dgs_ns.synth.config import SynthConfig
from sc4dgs_ns.synth.generate import generate_scene
from sc4dgs_ns.synth.ground_truth import GroundTruth, load_ground_truth

from viser_client import ViserClient, ns_viewer

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent
SCENE = SynthConfig(preset="static", width=64, height=48, num_frames=24, seed=1)
"""Still camera; the object moves about 9 px between the first and the last frame, barely overlapping itself."""
TRAIN_STEPS = 200
TRAIN_ARGS = (
    # Deform from the first step: the seed points are frame 0's, the object included.
    "--pipeline.model.deformation-warmup-steps", "0",
    # No densification: the seed points already cover every pixel, and a fixed count keeps the CPU steps short.
    "--pipeline.model.stop-split-at", "1",
)
TIMEOUT_S = 300.0
MIN_PSNR_DB = 20.0
"""A frame of the viewer against the ground-truth image at the same time (the trained model reaches ~31 dB)."""
MIN_MOVED_DIFF = 8.0
"""Mean absolute difference (8-bit levels) between the t=0 and t=1 frames where the object is at either time."""
MIN_MOVED_OVER_STILL = 4.0
"""That difference over the one everywhere else."""
MAX_OWN_OVER_OTHER_ERROR = 0.75
"""Where the object moved: a frame's error against the ground truth of its own time over that against the other
time's (the trained model gives ~0.5-0.6)."""


def _env() -> dict:
    """Environment of the nerfstudio subprocesses: one thread, wide unwrapped console (the sc4dgs presets are
    registered through tests/conftest.py's PYTHONPATH)."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200", "PYTHONUNBUFFERED": "1"}


def _write_reference_model(gt: GroundTruth, folder: Path) -> Path:
    """COLMAP model of the ground-truth cameras with one point per pixel of frame 0 (GT depth and colour), each
    seen by frames 0 and 1 (the camera is still), as ``--reference-cameras`` reads it."""
    uv = pixel_centres(gt.cameras.height, gt.cameras.width).reshape(-1, 2)  # [P, 2]
    depth = gt.depth(0).reshape(-1)  # [P]
    keep = np.isfinite(depth)
    uv, depth = uv[keep], depth[keep]
    points = unproject_pixels(uv, depth, gt.w2c[0], gt.K)  # [P, 3]
    colors = gt.image(0)[uv[:, 1].astype(int), uv[:, 0].astype(int)]  # [P, 3]
    num = len(points)
    obs = Observations(frame=np.repeat([0, 1], num), point=np.tile(np.arange(num), 2), uv=np.concatenate([uv, uv]),
                       num_frames=len(gt), num_points=num)
    names = [Path(p).name for p in gt.cameras.file_paths]
    return write_colmap_model(folder, gt.cameras, names, obs, np.ones(2 * num, bool), points, np.ones(num, bool),
                              colors)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Tuple[Path, GroundTruth]:
    """``config.yml`` of a ``sc4dgs-cpu-smoke`` run on the still-camera scene, and the scene's ground truth."""
    root = tmp_path_factory.mktemp("viewer")
    scene = generate_scene(SCENE, root / "scene", show_progress=False)
    gt = load_ground_truth(scene)
    reference = _write_reference_model(gt, root / "reference")
    result = subprocess.run(
        [str(BIN / "ns-train"), "sc4dgs-cpu-smoke", "--data", str(scene), "--output-dir", str(root / "runs"),
         "--experiment-name", "viewer", "--timestamp", "run", "--vis", "tensorboard",
         "--max-num-iterations", str(TRAIN_STEPS), *TRAIN_ARGS,
         "sc4dgs-data", "--use-reference-cameras", "True", "--reference-cameras", str(reference),
         "--eval-mode", "all", "--min-seed-points", "0"],
        capture_output=True, text=True, env=_env(), timeout=TIMEOUT_S)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    config = root / "runs" / "viewer" / "sc4dgs-cpu-smoke" / "run" / "config.yml"
    assert config.is_file() and list(config.parent.glob("nerfstudio_models/*.ckpt")), result.stdout[-2000:]
    return config, gt


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _serve(config: Path):
    """``ns-viewer`` on ``config``, bound to loopback (a context manager yielding its websocket URL)."""
    return ns_viewer([str(BIN / "ns-viewer"), "--load-config", str(config), "--viewer.websocket-host", "127.0.0.1",
                      "--viewer.websocket-port", str(_free_port()), "--viewer.image-format", "png"], _env(),
                     timeout_s=TIMEOUT_S)


def _frame_at(client: ViserClient, time_value: float, shape: Tuple[int, int, int]) -> np.ndarray:
    """Move the time slider and return the viewer's final frame for that time."""
    before = client.frame_count()
    client.set_gui_value("Time", time_value)
    # At least two new frames: the first may be a render that started before the slider moved.
    return client.settled_frame(before, min_new=2, shape=shape).rgb


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 10.0 * np.log10(255.0 ** 2 / max(mse, 1e-10))


def test_time_slider_moves_the_object_in_the_rendered_frame(trained):
    config, gt = trained
    height, width = gt.cameras.height, gt.cameras.width
    shape = (height, width, 3)
    with _serve(config) as url, ViserClient(url) as client:
        first = client.frustum("/cameras/camera_00000", timeout_s=TIMEOUT_S)  # training frame 0, time 0
        assert client.gui_input("Time").kind == "GuiAddSliderMessage"
        assert client.gui_input("Time").value == 0.0
        before = client.frame_count()
        # The first camera message makes the client known to the viewer, which then renders for it.
        client.send_frustum_camera(first, aspect=width / height)
        # Render at the training resolution: "Max res" is the longer side of the frame.
        client.set_gui_value("Max res", max(width, height))
        start = client.settled_frame(before, min_new=2, shape=shape).rgb
        at_end = _frame_at(client, 1.0, shape)
        back = _frame_at(client, 0.0, shape)

    for frame in (start, at_end, back):
        assert frame.shape == shape and frame.dtype == np.uint8
    assert np.abs(back.astype(int) - start).max() <= 2  # the slider alone decides the frame
    last = len(gt) - 1
    psnr_start, psnr_end = _psnr(start, gt.image(0)), _psnr(at_end, gt.image(last))
    assert psnr_start > MIN_PSNR_DB and psnr_end > MIN_PSNR_DB, (psnr_start, psnr_end)

    moved = gt.masks[0] | gt.masks[last]  # [H, W] where the object is at t=0 or t=1
    diff = np.abs(at_end.astype(np.float64) - start).mean(-1)  # [H, W]
    moved_diff, still_diff = float(diff[moved].mean()), float(diff[~moved].mean())
    print(f"PSNR t=0 {psnr_start:.1f} dB, t=1 {psnr_end:.1f} dB; |frame(1) - frame(0)| moved {moved_diff:.2f}, "
          f"still {still_diff:.2f} (8-bit levels)")
    assert moved_diff > MIN_MOVED_DIFF
    assert moved_diff > MIN_MOVED_OVER_STILL * still_diff
    # Each frame shows its own time: where the object moved, it is nearer the ground truth of its time.
    def error(frame: np.ndarray, frame_id: int) -> float:
        return float(np.abs(frame.astype(np.float64) - gt.image(frame_id)).mean(-1)[moved].mean())

    assert error(start, 0) < MAX_OWN_OVER_OTHER_ERROR * error(start, last), (error(start, 0), error(start, last))
    assert error(at_end, last) < MAX_OWN_OVER_OTHER_ERROR * error(at_end, 0), (error(at_end, last), error(at_end, 0))
