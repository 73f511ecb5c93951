"""Automatic motion masks (issue 10): each scene is calibrated twice, with its given masks and with them hidden
(images only, copied to a temporary folder: the masks are estimated), and compared: mask IoU against the given
masks, and the calibration difference (focal, reprojection error, and the estimated-mask cameras against the
given-mask cameras after Sim3 alignment, sc4dgs_ns/calib/metrics.py). Synthetic scenes are also scored against
their ground-truth cameras. With ``--dilated PX`` a third calibration uses the given masks grown by PX pixels: how
much the calibration moves with a small mask change, the yardstick for the estimated masks' difference.

    .venv/bin/python bench/bench_masks.py --seeds 1 2 --dilated 2 --append-results

With ``--varied`` every synthetic scene also draws, from its seed and kind, what the fixed set keeps constant: the
size (160-320 px wide), the frame count (20-45), the texture, the focal length (0.55-1.1 x width), anti-aliasing,
image noise, a lighting change and a second object (:func:`varied_config`).

Prints a table and, with --append-results, appends it to bench/RESULTS.md under "## Motion masks (issue 10)".
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
from sc4dgs_ns.calib.pipeline import calibrate_scene
from sc4dgs_ns.frames import load_frames
from sc4dgs_ns.masks.output import mask_iou
from sc4dgs_ns.synth.config import SynthConfig
from sc4dgs_ns.synth.generate import generate_scene

ROOT = Path(__file__).resolve().parents[1]
DAVIS = ROOT.parent / "shared" / "data" / "davis-bmx-trees"
RESULTS = ROOT / "bench" / "RESULTS.md"
HEADING = "## Motion masks (issue 10)"
SYNTHETIC = [("orbit", "room", "wander"), ("rotate", "room", "wander"), ("orbit", "box_room", "wander"),
             ("orbit", "facade", "wander"), ("orbit", "distant", "wander"), ("orbit", "room", "cross")]
COLUMNS = [("scene", "{}"), ("iou", "{:.3f}"), ("moving_pct", "{:.1f}"), ("est_moving_pct", "{:.1f}"),
           ("motion", "{}"), ("focal_given", "{:.1f}"), ("focal_est", "{:.1f}"), ("err_px_given", "{:.3f}"),
           ("err_px_est", "{:.3f}"), ("pose_ate_pct", "{:.3f}"), ("pose_rot_deg", "{:.3f}"),
           ("gt_focal_err_pct_given", "{:.3f}"), ("gt_focal_err_pct_est", "{:.3f}"), ("gt_ate_pct_given", "{:.3f}"),
           ("gt_ate_pct_est", "{:.3f}"), ("gt_rot_deg_given", "{:.3f}"), ("gt_rot_deg_est", "{:.3f}"),
           ("gt_focal_err_pct_dil", "{:.3f}"), ("gt_ate_pct_dil", "{:.3f}"), ("gt_rot_deg_dil", "{:.3f}"),
           ("masks_s", "{:.1f}")]


def varied_config(preset: str, layout: str, path: str, seed: int) -> tuple[SynthConfig, str]:
    """A scene of this kind with its size, frames, texture, focal, anti-aliasing, noise, lighting and object count
    drawn from ``seed`` and the kind; and a name suffix listing them."""
    rng = np.random.default_rng([seed, SYNTHETIC.index((preset, layout, path))])
    width = int(rng.choice([160, 240, 320]))
    frames = int(rng.choice([20, 30, 45]))
    texture = str(rng.choice(["waves", "patches", "bricks"]))
    focal = round(float(rng.uniform(0.55, 1.1)) * width, 1)
    supersample, noise = int(rng.choice([1, 2])), float(rng.choice([0.0, 2.0]))
    lighting = bool(rng.random() < 0.3)
    objects = 1 if path == "cross" else int(rng.choice([1, 2]))
    config = SynthConfig(preset=preset, layout=layout, object_path=path, width=width, height=width * 3 // 4,
                         num_frames=frames, focal_px=focal, texture=texture, supersample=supersample,
                         noise_std=noise, lighting_change=lighting, num_objects=objects, seed=seed)
    suffix = (f"-{width}px-{frames}f-{texture}-f{focal:.0f}-ss{supersample}-n{noise:.0f}" + ("-light" if lighting else "")
              + (f"-{objects}obj" if objects > 1 else ""))
    return config, suffix


def dilated_copy(scene: Path, out: Path, radius_px: int) -> Path:
    """``scene``'s images and its masks grown by a disc of ``radius_px`` pixels, in ``out``."""
    import cv2

    shutil.copytree(scene / "images", out / "images")
    (out / "masks").mkdir()
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    for path in sorted((scene / "masks").glob("*.png")):
        cv2.imwrite(str(out / "masks" / path.name), cv2.dilate(_read_png(path), disc))
    return out


def compare(scene: Path, workdir: Path, gt_cameras: Path | None, dilated_px: int = 0) -> dict:
    """Calibrate ``scene`` with its masks, with them hidden and (``dilated_px`` > 0) with them grown; the row."""
    given_out = workdir / f"{scene.name}_given"
    given = calibrate_scene(scene, given_out, CalibrationConfig(use_cache=False, masks="given"), progress=False)
    hidden = workdir / f"{scene.name}_hidden"
    shutil.copytree(scene / "images", hidden / "images")
    tic = time.perf_counter()
    est = calibrate_scene(hidden, None, CalibrationConfig(use_cache=False), progress=False)
    elapsed = time.perf_counter() - tic
    ref_masks = load_frames(scene, cache_dir=given_out).masks
    est_masks = np.stack([np.asarray(_read_png(p)) > 0 for p in sorted((hidden / "sc4dgs" / "masks").glob("*.png"))])
    pose = camera_metrics(read_cameras(est.transforms_path), read_cameras(given.transforms_path))
    row = {"iou": mask_iou(est_masks, ref_masks), "moving_pct": 100 * ref_masks.mean(),
           "est_moving_pct": 100 * est_masks.mean(), "motion": f"{given.motion}/{est.motion}",
           "focal_given": given.focal_px, "focal_est": est.focal_px, "err_px_given": given.mean_error_px,
           "err_px_est": est.mean_error_px, "pose_ate_pct": 100 * pose.ate_relative,
           "pose_rot_deg": pose.rotation_error_deg_median, "masks_s": est.timings_s.get("masks", float("nan")),
           "total_s": elapsed}
    results = [("given", given), ("est", est)]
    if dilated_px > 0:
        grown = dilated_copy(scene, workdir / f"{scene.name}_dilated", dilated_px)
        results.append(("dil", calibrate_scene(grown, None, CalibrationConfig(use_cache=False, masks="given"),
                                               progress=False)))
    if gt_cameras is not None:
        gt = read_cameras(gt_cameras)
        for key, result in results:
            m = camera_metrics(read_cameras(result.transforms_path), gt)
            row.update({f"gt_focal_err_pct_{key}": 100 * m.focal_relative_error, f"gt_ate_pct_{key}": 100 * m.ate_relative,
                        f"gt_rot_deg_{key}": m.rotation_error_deg_median})
    return row


def _read_png(path: Path) -> np.ndarray:
    import cv2

    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


def table_markdown(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(c for c, _ in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for row in rows:
        cells = [fmt.format(row[c]) if c in row and row[c] is not None else "-" for c, fmt in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--width", type=int, default=240)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--no-davis", action="store_true")
    parser.add_argument("--dilated", type=int, default=0, metavar="PX",
                        help="also calibrate with the given masks grown by PX pixels (synthetic scenes)")
    parser.add_argument("--only", nargs="+", default=None, help="scenes whose name contains one of these")
    parser.add_argument("--varied", action="store_true",
                        help="draw each synthetic scene's size, frames, texture, focal, noise ... from its seed")
    parser.add_argument("--append-results", action="store_true")
    args = parser.parse_args()
    console = Console(width=300)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-masks-") as tmp:
        workdir = Path(tmp)
        jobs = []
        if not args.no_davis and DAVIS.is_dir():
            jobs.append(("davis-bmx-trees", DAVIS, None))
        for seed in args.seeds:
            for preset, layout, path in SYNTHETIC:
                name = f"s{seed}-{preset}-{layout}" + ("-cross" if path == "cross" else "")
                config = SynthConfig(preset=preset, layout=layout, object_path=path, width=args.width,
                                     height=args.width * 3 // 4, num_frames=args.frames, supersample=1, seed=seed)
                if args.varied:
                    config, suffix = varied_config(preset, layout, path, seed)
                    name += suffix
                jobs.append((name, config, "synthetic"))
        for name, source, kind in jobs:
            if args.only and not any(o in name for o in args.only):
                continue
            if kind == "synthetic":
                scene = generate_scene(source, workdir / name, show_progress=False)
                row = compare(scene, workdir, scene / "gt_transforms.json", args.dilated)
            else:
                scene = workdir / name
                shutil.copytree(source, scene)
                row = compare(scene, workdir, None)
            row["scene"] = name
            rows.append(row)
            console.print(f"{name}: IoU {row['iou']:.3f}, focal {row['focal_given']:.1f} -> {row['focal_est']:.1f}")
    table = Table(*[c for c, _ in COLUMNS])
    for row in rows:
        table.add_row(*[fmt.format(row[c]) if c in row else "-" for c, fmt in COLUMNS])
    console.print(table)
    print(table_markdown(rows))  # the whole table, also where the terminal is too narrow for it
    if args.append_results:
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        note = (f"{stamp}, CPU {platform.machine()}, {os.cpu_count()} cores (shared with other jobs), "
                f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '-')}; `bench/bench_masks.py --seeds "
                f"{' '.join(map(str, args.seeds))}{' --varied' if args.varied else ''}`: synthetic "
                + ("scenes of varied size, frames, texture, focal, anti-aliasing, noise, lighting, objects (in the "
                   "names)" if args.varied else f"{args.width}x{args.width * 3 // 4}, {args.frames} frames, supersample 1")
                + " (the estimator is tuned on seeds 0-7 only). given = calibration with "
                "the scene's masks, est = masks hidden and estimated; iou = estimated vs given masks over all pixels; "
                "pose_* = estimated-mask cameras vs given-mask cameras after Sim3 alignment; gt_* = vs the "
                "generator's cameras.")
        text = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n"
        block = f"{note}\n\n{table_markdown(rows)}\n"
        if HEADING in text:
            text = text.replace(HEADING + "\n", f"{HEADING}\n\n{block}", 1)
        else:
            text = text.rstrip("\n") + f"\n\n{HEADING}\n\n{block}"
        RESULTS.write_text(text)


if __name__ == "__main__":
    main()
