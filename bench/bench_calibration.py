"""Time and accuracy of the self-calibration (default and paper modes) on sc4dgs-synth scenes and the DAVIS clip.

    .venv/bin/python bench/bench_calibration.py --scenes orbit rotate long davis --modes default paper

Synthetic scenes are generated once under --workdir; each mode runs SPE + calibration through calibrate_scene
(no GT used by the method) and is scored against gt_transforms.json. Prints a table and appends it to
bench/RESULTS.md under "## Calibration".
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
from sc4dgs_ns.calib.config import PaperConfig
from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.calib.pipeline import calibrate_scene

ROOT = Path(__file__).resolve().parents[1]
DAVIS = ROOT.parent / "shared" / "data" / "davis-bmx-trees"
RESULTS = ROOT / "bench" / "RESULTS.md"
HEADING = "## Calibration"
DEFAULT_FRAMES = {"orbit": 80, "rotate": 60, "static": 20, "long": 800}


def scene_path(name: str, frames: int, workdir: Path, seed: int) -> Path:
    if name == "davis":
        return DAVIS
    from sc4dgs_ns.synth.config import SynthConfig
    from sc4dgs_ns.synth.generate import generate_scene

    folder = workdir / f"{name}{frames}_s{seed}"
    if not (folder / "gt_transforms.json").exists():
        generate_scene(SynthConfig(preset=name, num_frames=frames, supersample=1, seed=seed), folder,
                       show_progress=False)
    return folder


def run_one(scene: Path, mode: str, workdir: Path, paper_iterations: int) -> dict:
    config = CalibrationConfig(mode=mode, use_cache=False, paper=PaperConfig(iterations=paper_iterations))
    out = workdir / f"{scene.name}_{mode}"
    tic = time.perf_counter()
    result = calibrate_scene(scene, out, config, progress=False)
    row = {"time_s": time.perf_counter() - tic, "spe_s": result.timings_s.get("spe", float("nan")),
           "frames": len(result.cameras), "focal_px": result.focal_px, "mean_err_px": result.mean_error_px,
           "motion": result.motion}
    gt = scene / "gt_transforms.json"
    if gt.exists():
        m = camera_metrics(read_cameras(out / "transforms.json"), read_cameras(gt))
        row.update(focal_err_pct=100 * m.focal_relative_error, ate_pct=100 * m.ate_relative,
                   rpe_rot_med_deg=m.rpe_rotation_deg_median, rot_err_med_deg=m.rotation_error_deg_median)
    return row


COLUMNS = [("scene", "{}"), ("mode", "{}"), ("frames", "{}"), ("motion", "{}"), ("time_s", "{:.1f}"),
           ("spe_s", "{:.1f}"), ("focal_px", "{:.1f}"), ("focal_err_pct", "{:.3f}"), ("ate_pct", "{:.3f}"),
           ("rpe_rot_med_deg", "{:.4f}"), ("rot_err_med_deg", "{:.4f}"), ("mean_err_px", "{:.3f}")]


def fmt(row: dict, key: str, spec: str) -> str:
    value = row.get(key)
    return "-" if value is None else spec.format(value)


def append_results(rows: list[dict], note: str) -> None:
    """Insert a dated markdown table right under the heading (created when missing)."""
    header = "| " + " | ".join(k for k, _ in COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    body = "".join("| " + " | ".join(fmt(r, k, s) for k, s in COLUMNS) + " |\n" for r in rows)
    block = f"\n{note}\n\n{header}{body}"
    text = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n"
    if HEADING in text:
        head, tail = text.split(HEADING, 1)
        first_line, rest = tail.split("\n", 1) if "\n" in tail else (tail, "")
        text = f"{head}{HEADING}{first_line}\n{block}{rest}"
    else:
        text = text.rstrip("\n") + f"\n\n{HEADING}\n{block}"
    from sc4dgs_ns.io_utils import write_text_atomic

    write_text_atomic(RESULTS, text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", nargs="+", default=["orbit", "rotate"],
                        help="orbit rotate static long davis")
    parser.add_argument("--modes", nargs="+", default=["default", "paper"])
    parser.add_argument("--frames", type=int, default=None, help="frames per synthetic scene (default per preset)")
    parser.add_argument("--paper-iterations", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/sc4dgs_bench"))
    parser.add_argument("--no-write", action="store_true", help="do not append to bench/RESULTS.md")
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.scenes:
        frames = args.frames or DEFAULT_FRAMES.get(name, 80)
        tic = time.perf_counter()
        scene = scene_path(name, frames, args.workdir, args.seed)
        Console().print(f"{name}: scene ready in {time.perf_counter() - tic:.0f} s ({scene})")
        for mode in args.modes:
            row = run_one(scene, mode, args.workdir, args.paper_iterations)
            row.update(scene=name, mode=mode)
            Console().print(row)
            rows.append(row)
    table = Table(title="self-calibration")
    for key, _ in COLUMNS:
        table.add_column(key)
    for row in rows:
        table.add_row(*[fmt(row, k, s) for k, s in COLUMNS])
    Console().print(table)
    threads = os.environ.get("OMP_NUM_THREADS", "unset")
    note = (f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, CPU, 2 cores (shared), "
            f"OMP_NUM_THREADS={threads}, {platform.processor() or platform.machine()}; synthetic scenes 320x240, "
            f"seed {args.seed}, paper mode {args.paper_iterations} Adam iterations; time_s = SPE + calibration + "
            "export; errors vs gt_transforms.json after Sim3 alignment (see sc4dgs_ns/calib/metrics.py).")
    if not args.no_write:
        append_results(rows, note)


if __name__ == "__main__":
    main()
