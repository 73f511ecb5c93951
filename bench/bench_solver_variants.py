"""Solver settings compared on the same tracks: each rendered scene's SPE tracks (with its given masks) are solved once
per variant of ``SolverConfig`` (``--variant NAME:key=value,...``; ``main`` = the defaults), in parallel, and each row
gives per variant the model, the focal error, the ATE (% of the trajectory's extent), the median rotation error
against the generator's cameras and the solve time. Scenes: the motion-mask panels' (``--tuning-seeds``,
``--varied-seeds``, ``--default-seeds`` of bench_mask_panel.py, none unless given) and the calibration panel's
(``--panel-seeds A B``: tests/calib/panel.py, up to ``--max-width`` and ``--max-frames``).

    .venv/bin/python bench/bench_solver_variants.py --workers 2 --varied-seeds 48 --panel-seeds 300 302 \\
        --variant main --variant off:linear_restart=0 --out /tmp/solver.jsonl

Rows are appended to ``--out`` (JSON lines) as they finish; the summary lists the scenes where a variant's model,
focal error or ATE differs from the first variant's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "calib"))


def scene_row(job: tuple[str, list[tuple[str, dict]], str]) -> dict:
    """One scene: its tracks solved per variant, scored against the generator's cameras."""
    from bench_parallax_floor import scene_tracks

    from sc4dgs_ns.calib.config import CalibrationConfig
    from sc4dgs_ns.calib.export import camera_set
    from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
    from sc4dgs_ns.calib.pipeline import solve_tracks

    scene, variants, cache = job
    scene = Path(scene)
    tracks = scene_tracks(scene, Path(cache))
    reference = read_cameras(scene / "gt_transforms.json")
    width, height = (int(v) for v in np.asarray(tracks["image_size"]).ravel()[:2])
    base = CalibrationConfig(use_cache=False, masks="given")
    row: dict = {"scene": scene.name}
    for name, settings in variants:
        tic = time.perf_counter()
        result, _ = solve_tracks(tracks, replace(base, solver=replace(base.solver, **settings)))
        seconds = time.perf_counter() - tic
        n = len(result.w2c)
        pred = camera_set(result.w2c, result.focal_px, result.cx, result.cy, width, height,
                          list(reference.file_paths)[:n], np.linspace(0, 1, n))
        m = camera_metrics(pred, reference)
        row[name] = {"motion": result.motion, "focal_err_pct": round(100 * m.focal_relative_error, 3),
                     "ate_pct": round(100 * m.ate_relative, 3), "rot_err_deg": round(m.rotation_error_deg_median, 3),
                     "init": result.message.split(";")[0], "seconds": round(seconds, 2)}
    return row


def render(job: tuple[str, object]) -> str:
    """Render one scene folder unless it is there."""
    from sc4dgs_ns.synth.generate import generate_scene

    folder, config = job
    if not (Path(folder) / "gt_transforms.json").exists():
        generate_scene(config, Path(folder), show_progress=False)
    return folder


def main() -> None:
    from bench_mask_panel import parse_variant, scene_configs
    from panel import panel

    from sc4dgs_ns.calib.config import SolverConfig

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tuning-seeds", type=int, nargs="*", default=[])
    parser.add_argument("--varied-seeds", type=int, nargs="*", default=[])
    parser.add_argument("--default-seeds", type=int, nargs="*", default=[])
    parser.add_argument("--panel-seeds", type=int, nargs=2, default=None, help="first and last+1 seed")
    parser.add_argument("--max-width", type=int, default=480)
    parser.add_argument("--max-frames", type=int, default=60)
    parser.add_argument("--variant", action="append", default=None, help="NAME[:key=value,...] (repeatable)")
    parser.add_argument("--only", nargs="+", default=None, help="scenes whose name contains one of these")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/sc4dgs_solver_variants"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    variants = [parse_variant(v, SolverConfig()) for v in (args.variant or ["main"])]
    jobs = [(str(args.workdir / "scenes" / name), config)
            for name, config in scene_configs(args.tuning_seeds, args.varied_seeds, args.default_seeds)]
    if args.panel_seeds:
        jobs += [(str(args.workdir / "scenes" / s.name), s.config)
                 for s in panel(range(*args.panel_seeds), args.max_width, args.max_frames)]
    if args.only:
        jobs = [j for j in jobs if any(key in Path(j[0]).name for key in args.only)]
    rows = []
    with Pool(args.workers) as pool:
        folders = pool.map(render, jobs, chunksize=1)
        tasks = [(folder, variants, str(args.workdir / "tracks")) for folder in folders]
        for row in pool.imap_unordered(scene_row, tasks):
            rows.append(row)
            with args.out.open("a") as out:
                out.write(json.dumps(row) + "\n")
            print(row["scene"], {k: v for k, v in row.items() if k != "scene"}, flush=True)
    first = variants[0][0]
    for name, _ in variants[1:]:
        changed = [r for r in rows if (r[name]["motion"], r[name]["focal_err_pct"], r[name]["ate_pct"])
                   != (r[first]["motion"], r[first]["focal_err_pct"], r[first]["ate_pct"])]
        print(f"{name} vs {first}: {len(changed)} of {len(rows)} scenes differ")
        for r in sorted(changed, key=lambda r: r["scene"]):
            a, b = r[first], r[name]
            print(f"  {r['scene']}: {a['motion']} focal {a['focal_err_pct']} % ATE {a['ate_pct']} % -> "
                  f"{b['motion']} focal {b['focal_err_pct']} % ATE {b['ate_pct']} %")
        slower = sum(r[name]["seconds"] for r in rows) / max(sum(r[first]["seconds"] for r in rows), 1e-9)
        print(f"  solve time {name} / {first}: {slower:.2f}")


if __name__ == "__main__":
    main()
