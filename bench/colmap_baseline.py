"""COLMAP baseline: pycolmap SIFT + sequential matching + incremental SfM (one shared SIMPLE_RADIAL camera, motion
masks excluded from feature extraction) on the same frames as bench_calibration.py, scored with the same metrics.

    .venv/bin/python bench/colmap_baseline.py --scenes orbit rotate davis

Prints a table and appends it to bench/RESULTS.md under "## COLMAP baseline".
"""

from __future__ import annotations

import argparse
import datetime
import os
import shutil
import time
from pathlib import Path

import numpy as np
from PIL import Image
from rich.console import Console
from rich.table import Table

from sc4dgs_ns.calib.metrics import camera_metrics, match_frames, read_cameras
from sc4dgs_ns.cameras_io import read_colmap_model

import bench_calibration as bc

HEADING = "## COLMAP baseline"
COLUMNS = [("scene", "{}"), ("frames", "{}"), ("success", "{}"), ("registered", "{}"), ("time_s", "{:.1f}"),
           ("focal_px", "{:.1f}"), ("focal_err_pct", "{:.3f}"), ("ate_pct", "{:.3f}"), ("rpe_rot_med_deg", "{:.4f}"),
           ("rot_err_med_deg", "{:.4f}"), ("mean_err_px", "{:.3f}")]


def colmap_masks(scene: Path, names: list[str], out: Path) -> Path | None:
    """COLMAP masks (``<image name>.png``, 0 = no features) from the scene's masks (non-zero = moving)."""
    mask_dir = scene / "masks"
    if not mask_dir.is_dir():
        return None
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        src = mask_dir / (Path(name).stem + ".png")
        if src.exists():
            moving = np.asarray(Image.open(src).convert("L")) > 0
            Image.fromarray(np.where(moving, 0, 255).astype(np.uint8)).save(out / f"{name}.png")
    return out


def run_colmap(scene: Path, workdir: Path) -> dict:
    import pycolmap

    image_dir = scene / "images"
    names = sorted(p.name for p in image_dir.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    work = workdir / f"{scene.name}_colmap"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    database = work / "database.db"
    tic = time.perf_counter()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    masks = colmap_masks(scene, names, work / "masks")
    if masks is not None:
        reader.mask_path = str(masks)
    pycolmap.extract_features(database, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, device=pycolmap.Device.cpu)
    pycolmap.match_sequential(database, device=pycolmap.Device.cpu)
    maps = pycolmap.incremental_mapping(database, image_dir, work / "sparse")
    elapsed = time.perf_counter() - tic
    row = {"frames": len(names), "time_s": elapsed, "success": bool(maps), "registered": 0}
    if not maps:
        return row
    best = max(maps.values(), key=lambda r: r.num_reg_images())
    best_dir = work / "best"
    best_dir.mkdir()
    best.write(str(best_dir))
    pred = read_colmap_model(best_dir)[0]
    row.update(registered=best.num_reg_images(), focal_px=float(pred.fx[0]),
               mean_err_px=float(best.compute_mean_reprojection_error()))
    gt = scene / "gt_transforms.json"
    if gt.exists() and len(pred) >= 3:
        p, r = match_frames(pred, read_cameras(gt))
        m = camera_metrics(p, r)
        row.update(focal_err_pct=100 * m.focal_relative_error, ate_pct=100 * m.ate_relative,
                   rpe_rot_med_deg=m.rpe_rotation_deg_median, rot_err_med_deg=m.rotation_error_deg_median)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", nargs="+", default=["orbit", "rotate"])
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/sc4dgs_bench"))
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.scenes:
        frames = args.frames or bc.DEFAULT_FRAMES.get(name, 80)
        scene = bc.scene_path(name, frames, args.workdir, args.seed)
        row = run_colmap(scene, args.workdir)
        row["scene"] = name
        Console().print(row)
        rows.append(row)
    table = Table(title="COLMAP incremental SfM")
    for key, _ in COLUMNS:
        table.add_column(key)
    for row in rows:
        table.add_row(*[bc.fmt(row, k, s) for k, s in COLUMNS])
    Console().print(table)
    import pycolmap

    note = (f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, CPU, 2 cores (shared), "
            f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, pycolmap {pycolmap.__version__}: SIFT "
            "(masks applied), sequential matching, incremental mapping, one SIMPLE_RADIAL camera; largest model "
            "scored against gt_transforms.json after Sim3 alignment on the registered frames.")
    if not args.no_write:
        bc.HEADING, bc.COLUMNS = HEADING, COLUMNS
        bc.append_results(rows, note)


if __name__ == "__main__":
    main()
