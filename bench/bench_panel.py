"""Acceptance panel at full size, ours vs COLMAP: scenes drawn from seeds over the sc4dgs-synth presets and layouts
(tests/calib/panel.py: sizes, focal lengths, frame counts, textures), rendered, then calibrated by SPE + our
default mode (model chosen by fitting) and by pycolmap (colmap_baseline.py), both scored against the ground truth.

    .venv/bin/python bench/bench_panel.py --seeds 300 308 --max-width 640 --max-frames 60

Prints a table and appends it to bench/RESULTS.md under "## Panel (issue 9)". For the translating scenes the
``opt_*`` columns are what our own tracks allow: the robust adjustment of the translating model started from the
ground truth (cameras, focal, points triangulated from them) on the same tracks, scored the same way.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
from sc4dgs_ns.calib.pipeline import calibrate_scene
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.synth.generate import generate_scene

import bench_calibration as bc
import colmap_baseline as cb

sys.path.insert(0, str(bc.ROOT / "tests" / "calib"))
from panel import failures, panel, score  # noqa: E402

HEADING = "## Panel (issue 9)"
COLUMNS = [("scene", "{}"), ("class", "{}"), ("size", "{}"), ("frames", "{}"), ("focal_px", "{:.0f}"),
           ("model", "{}"), ("reg", "{}"), ("focal_err_pct", "{:.3f}"), ("ate_pct", "{:.3f}"),
           ("opt_focal_err_pct", "{:.3f}"), ("opt_ate_pct", "{:.3f}"),
           ("rot_err_deg", "{:.3f}"), ("time_s", "{:.1f}"), ("colmap_reg", "{}"), ("colmap_focal_err_pct", "{:.3f}"),
           ("colmap_ate_pct", "{:.3f}"), ("colmap_rot_err_deg", "{:.3f}"), ("colmap_time_s", "{:.1f}"),
           ("pass", "{}")]


def optimum_from_ground_truth(scene_dir: Path, tracks_path: Path) -> dict:
    """Focal error and ATE (%) of the translating model's robust adjustment (solve._fit_translating, three outlier
    rounds) of the tracks in ``tracks_path``, started from the scene's ground truth: what the tracks allow."""
    import numpy as np

    from sc4dgs_ns.calib.config import SolverConfig
    from sc4dgs_ns.calib.initialise import point_table, tracks_to_observations, triangulate
    from sc4dgs_ns.calib.optimise import Reconstruction
    from sc4dgs_ns.calib.solve import _fit_translating
    from sc4dgs_ns.geometry import make_w2c
    from sc4dgs_ns.synth.ground_truth import load_ground_truth

    data = np.load(tracks_path)
    width, height = (int(v) for v in data["image_size"])
    obs = tracks_to_observations(data["points_2d"], data["point_ids"], int(data["num_points"]), None, 0)
    gt = load_ground_truth(scene_dir)
    R, t, focal = gt.w2c[:, :3, :3], gt.w2c[:, :3, 3], gt.focal_px
    table = point_table(obs)
    v_max = max(len(f) for f, _ in table)
    frames, rays = np.zeros((len(table), v_max), np.int64), np.zeros((len(table), v_max, 2))
    seen = np.zeros((len(table), v_max), bool)
    for k, (f, uv) in enumerate(table):
        frames[k, : len(f)], rays[k, : len(f)], seen[k, : len(f)] = f, (uv - [width / 2, height / 2]) / focal, True
    points = triangulate(rays, R[frames], t[frames], seen)
    rec = Reconstruction(R.copy(), t.copy(), points, focal, 0.0, width / 2, height / 2)
    fit = _fit_translating(rec, np.isfinite(points).all(1) & (seen.sum(1) >= 2), obs, SolverConfig(),
                           "ground truth", focal, rounds=3, max_iterations=SolverConfig().final_iterations)
    m = score(make_w2c(fit.rec.R, fit.rec.t), fit.focal_px, gt.w2c, focal, width, height)
    return {"opt_focal_err_pct": 100 * m.focal_relative_error, "opt_ate_pct": 100 * m.ate_relative}


def run_ours(scene_dir: Path, workdir: Path) -> dict:
    out = workdir / f"{scene_dir.name}_ours"
    tic = time.perf_counter()
    result = calibrate_scene(scene_dir, out, CalibrationConfig(use_cache=False), progress=False)
    elapsed = time.perf_counter() - tic
    m = camera_metrics(read_cameras(out / "transforms.json"), read_cameras(scene_dir / "gt_transforms.json"))
    registered = (result.per_frame_error_px > 0) & (result.per_frame_error_px < 10)
    return {"model": result.motion, "reg": int(registered.sum()), "focal_err_pct": 100 * m.focal_relative_error,
            "ate_pct": 100 * m.ate_relative, "rot_err_deg": m.rotation_error_deg_median, "time_s": elapsed,
            "_metrics": m, "_registered": registered}


def colmap_result(scene_dir: Path, workdir: Path, rerun: bool) -> dict:
    """pycolmap on the scene (colmap_baseline.run_colmap), its row kept in ``<workdir>/<scene>_colmap.json`` and
    reused unless ``rerun`` (COLMAP is the slow half of the panel and does not change with our code)."""
    cached = workdir / f"{scene_dir.name}_colmap.json"
    if cached.exists() and not rerun:
        return json.loads(cached.read_text())
    row = cb.run_colmap(scene_dir, workdir)
    cached.write_text(json.dumps(row))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs=2, default=[300, 308], help="first and last+1 seed")
    parser.add_argument("--max-width", type=int, default=960)
    parser.add_argument("--max-frames", type=int, default=120)
    parser.add_argument("--only", nargs="+", default=None, help="run only the scenes whose name contains one of these")
    parser.add_argument("--no-colmap", action="store_true")
    parser.add_argument("--rerun-colmap", action="store_true", help="ignore the COLMAP rows kept in the workdir")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/sc4dgs_bench_panel"))
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    rows = []
    for scene in panel(range(*args.seeds), args.max_width, args.max_frames):
        if args.only and not any(key in scene.name for key in args.only):
            continue
        c = scene.config
        folder = args.workdir / scene.name
        if not (folder / "gt_transforms.json").exists():
            generate_scene(c, folder, show_progress=False)
        row = {"scene": scene.name, "class": scene.motion, "size": f"{c.width}x{c.height}",
               "frames": c.resolved_num_frames(), "focal_px": c.resolved_focal_px()}
        try:
            ours = run_ours(folder, args.workdir)
            row["pass"] = "; ".join(failures(ours["model"], scene, ours.pop("_metrics"),
                                             ours.pop("_registered"))) or "yes"
            row.update(ours)
            if scene.motion == "translating":
                row.update(optimum_from_ground_truth(folder, args.workdir / f"{scene.name}_ours" / "tracks.npz"))
        except InputError as error:  # e.g. SPE keeps too few points in some frame of a tiny image
            row.update(model="error", reg=0, **{"pass": str(error).split(": ", 1)[-1][:80]})
        if not args.no_colmap:
            col = colmap_result(folder, args.workdir, args.rerun_colmap)
            row.update(colmap_reg=col.get("registered", 0), colmap_focal_err_pct=col.get("focal_err_pct"),
                       colmap_ate_pct=col.get("ate_pct"), colmap_rot_err_deg=col.get("rot_err_med_deg"),
                       colmap_time_s=col.get("time_s"))
        Console().print(row)
        rows.append(row)
    table = Table(title="panel: ours vs COLMAP")
    for key, _ in COLUMNS:
        table.add_column(key)
    for row in rows:
        table.add_row(*[bc.fmt(row, k, s) for k, s in COLUMNS])
    Console().print(table)
    note = (f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, machine = this 2-core CPU (shared "
            f"with other jobs), OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
            f"{platform.processor() or platform.machine()}; seeds {args.seeds[0]}-{args.seeds[1] - 1}, widths <= "
            f"{args.max_width}, frames <= {args.max_frames}, rendered with supersample 1; ours = SPE + default mode "
            "(model chosen by fitting), COLMAP = pycolmap SIFT (masked) + sequential matching + incremental mapping; "
            "errors vs gt_transforms.json after Sim3 alignment on the registered frames (ATE in % of the extent, "
            "rotation error = median absolute after alignment); opt_* = the translating model's robust adjustment of "
            "our tracks started from the ground truth (what the tracks allow); pass = the issue-9 targets of the "
            "scene's class. "
            "Times are wall seconds on the shared machine: compare only within a row.")
    if not args.no_write:
        bc.HEADING, bc.COLUMNS = HEADING, COLUMNS
        bc.append_results(rows, note)


if __name__ == "__main__":
    main()
