"""Calibration time against video length: the generator's ``long`` preset (same camera path, more frames) at
240x135, calibrated end to end (SPE + solve + export), with the all-frames adjustment solved by conjugate gradients
(default) and, for comparison, by the direct solver on the same tracks.

    python bench/bench_long_calibration.py --frames 200 800 1600 --direct-frames 200 800

Each run is a fresh process (so that its peak memory is its own). Prints a table and appends it with the machine's
name to bench/RESULTS.md under "## Long videos".
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "RESULTS.md"
HEADING = "## Long videos"


def scene(frames: int, width: int, height: int, seed: int, workdir: Path) -> Path:
    from sc4dgs_ns.synth.config import SynthConfig
    from sc4dgs_ns.synth.generate import generate_scene

    folder = workdir / f"long{frames}_{width}x{height}_s{seed}"
    if not (folder / "gt_transforms.json").exists():
        generate_scene(SynthConfig(preset="long", num_frames=frames, width=width, height=height, supersample=1,
                                   seed=seed), folder, show_progress=False)
    return folder


def run_one(folder: Path, solver: str) -> dict:
    """Calibrate ``folder`` (pcg: SPE + solve + export; direct: the pcg run's tracks.npz, solve + export)."""
    from sc4dgs_ns.calib.config import CalibrationConfig, SolverConfig
    from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
    from sc4dgs_ns.calib.pipeline import calibrate_scene, calibrate_tracks_file

    config = CalibrationConfig(use_cache=False, solver=SolverConfig(long_linear_solver=solver))
    out = folder / f"sc4dgs_{solver}"
    tic = time.perf_counter()
    if solver == "pcg":
        result = calibrate_scene(folder, out, config, progress=False)
    else:
        result = calibrate_tracks_file(folder / "sc4dgs_pcg" / "tracks.npz", out, config)
    total = time.perf_counter() - tic
    m = camera_metrics(read_cameras(out / "transforms.json"), read_cameras(folder / "gt_transforms.json"))
    t = result.timings_s
    return {"solver": solver, "frames": len(result.cameras), "total_s": total, "spe_s": t.get("spe", 0.0),
            "keyframes_s": t.get("solve/keyframes", float("nan")),
            "all_frames_s": t.get("solve/register_and_adjust", float("nan")),
            "focal_err_pct": 100 * m.focal_relative_error, "ate_pct": 100 * m.ate_relative,
            "rot_err_med_deg": m.rotation_error_deg_median, "mean_err_px": result.mean_error_px,
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}


COLUMNS = [("frames", "{}"), ("solver", "{}"), ("total_s", "{:.1f}"), ("spe_s", "{:.1f}"), ("keyframes_s", "{:.1f}"),
           ("all_frames_s", "{:.1f}"), ("focal_err_pct", "{:.4f}"), ("ate_pct", "{:.4f}"),
           ("rot_err_med_deg", "{:.4f}"), ("mean_err_px", "{:.3f}"), ("peak_rss_gb", "{:.2f}")]


def append_results(rows: list[dict], note: str) -> None:
    from sc4dgs_ns.io_utils import write_text_atomic

    header = "| " + " | ".join(k for k, _ in COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    body = "".join("| " + " | ".join(s.format(r[k]) for k, s in COLUMNS) + " |\n" for r in rows)
    text = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n"
    if HEADING not in text:
        text = text.rstrip("\n") + f"\n\n{HEADING}\n"
    head, tail = text.split(HEADING, 1)
    write_text_atomic(RESULTS, f"{head}{HEADING}\n\n{note}\n\n{header}{body}{tail}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, nargs="+", default=[200, 800, 1600])
    parser.add_argument("--direct-frames", type=int, nargs="*", default=[200, 800],
                        help="lengths also run with the direct solver (slow beyond 800 frames)")
    parser.add_argument("--width", type=int, default=240)
    parser.add_argument("--height", type=int, default=135)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/sc4dgs_bench_long"))
    parser.add_argument("--no-write", action="store_true", help="do not append to bench/RESULTS.md")
    parser.add_argument("--one", nargs=2, metavar=("FOLDER", "SOLVER"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(run_one(Path(args.one[0]), args.one[1])))
        return
    args.workdir.mkdir(parents=True, exist_ok=True)
    rows = []
    for frames in args.frames:
        folder = scene(frames, args.width, args.height, args.seed, args.workdir)
        for solver in ["pcg"] + (["direct"] if frames in args.direct_frames else []):
            out = subprocess.run([sys.executable, __file__, "--one", str(folder), solver], check=True,
                                 capture_output=True, text=True, env=os.environ)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            print(row, flush=True)
            rows.append(row)
    note = (f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.node()} "
            f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores shared with other jobs, "
            f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}); `long` preset {args.width}x"
            f"{args.height}, seed {args.seed}, supersample 1; `bench/bench_long_calibration.py`. pcg rows: SPE + solve "
            "+ export; direct rows: the same tracks, solve + export. Errors vs gt_transforms.json after Sim3 "
            "alignment; times are one run each on a shared CPU (compare within the table only).")
    print(note)
    if not args.no_write:
        append_results(rows, note)


if __name__ == "__main__":
    main()
