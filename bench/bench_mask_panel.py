"""The motion-mask tuning and check panel (issue 10), in parallel, with variants of the estimator's settings
compared on the same scenes in one run.

Scenes: the tuning panel (``--tuning-seeds``, none when given empty: the six kinds of bench_masks.py at 240x180, 30 frames, supersample 1)
the varied draw (``--varied-seeds``: size, frames, texture, focal, noise, lighting and object count drawn per
seed and kind, :func:`bench_masks.varied_config`) and the generator's defaults (``--default-seeds``, none unless
given: the six kinds at 320x240, 60 frames, supersample 3, one object). Every variant (``--variant NAME:key=value,...``, keys of
``MaskEstimatorConfig``; ``main`` = the defaults) estimates each scene's masks with its given masks hidden; the
row is the IoU against the given masks. With ``--calibrate`` each variant runs the whole pipeline instead (masks
estimated, then SPE and calibration with them) and each scene is also calibrated once with its given masks: the
row adds both calibrations' focal and ATE errors against the generator's cameras (Sim3-aligned) and whether the
estimated-mask errors are within 1.5x of the given-mask ones: strictly (``strict``, the count of the earlier
RESULTS entries) and with the slack of tests/masks/test_estimate.py (``test rule``: + 0.5 percentage points on the
focal, + 0.25 on the ATE, the ATE only where the given-mask calibration is translating; the test's rotation term is
not computed here).

    .venv/bin/python bench/bench_mask_panel.py --workers 2 --tuning-seeds 0 --varied-seeds 43 \\
        --variant main --variant half_flow:flow_finest_scale=1 --out /tmp/panel.jsonl

``--generator-cameras`` adds, per variant, a row ``NAME@gt`` of the dense stage alone run with the generator's cameras
and depth range (the nearest static depth of its depth maps) instead of the calibrated ones, without track seeds: the
masks the cameras would allow, to tell a failure of the calibration from one of the flow.

Rows are appended to ``--out`` (JSON lines) as they finish; the summary (mean IoU, scenes at IoU >= 0.7, and with
--calibrate the calibrations within 1.5x) is printed per variant and panel.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core per worker, before numpy and OpenCV start their pools

import argparse
import json
import multiprocessing
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_masks import SYNTHETIC, varied_config  # noqa: E402

if TYPE_CHECKING:
    from sc4dgs_ns.synth.config import SynthConfig

PASS_IOU = 0.7
CALIBRATION_FACTOR = 1.5
SLACK_PCT = {"focal": 0.5, "ate": 0.25}
"""The slack of tests/masks/test_estimate.py (its SLACK, in percentage points)."""


def scene_configs(tuning_seeds: list[int], varied_seeds: list[int], default_seeds: list[int] = ()
                  ) -> list[tuple[str, SynthConfig]]:
    """(name, SynthConfig) of every panel scene."""
    from sc4dgs_ns.synth.config import SynthConfig

    scenes = []
    for seed in dict.fromkeys(tuning_seeds):
        for preset, layout, path in SYNTHETIC:
            name = f"t{seed}-{preset}-{layout}" + ("-cross" if path == "cross" else "")
            scenes.append((name, SynthConfig(preset=preset, layout=layout, object_path=path, width=240, height=180,
                                             num_frames=30, supersample=1, seed=seed)))
    for seed in dict.fromkeys(varied_seeds):
        for preset, layout, path in SYNTHETIC:
            config, suffix = varied_config(preset, layout, path, seed)
            scenes.append((f"v{seed}-{preset}-{layout}" + ("-cross" if path == "cross" else "") + suffix, config))
    for seed in dict.fromkeys(default_seeds):
        for preset, layout, path in SYNTHETIC:
            name = f"d{seed}-{preset}-{layout}" + ("-cross" if path == "cross" else "")
            scenes.append((name, SynthConfig(preset=preset, layout=layout, object_path=path, seed=seed)))
    return scenes


def parse_variant(text: str, defaults: object = None) -> tuple[str, dict]:
    """``NAME[:key=value,...]`` -> (name, {key: value}) with values typed like the fields of ``defaults`` (a config
    dataclass instance; MaskEstimatorConfig's defaults when None)."""
    from sc4dgs_ns.masks.config import MaskEstimatorConfig

    defaults = MaskEstimatorConfig() if defaults is None else defaults
    name, _, assignments = text.partition(":")
    settings = {}
    for item in filter(None, assignments.split(",")):
        key, _, value = item.partition("=")
        if not hasattr(defaults, key):
            raise SystemExit(f"--variant {text}: {type(defaults).__name__} has no setting {key!r}")
        kind = type(getattr(defaults, key))
        if kind is bool and value.lower() not in ("0", "1", "false", "true"):
            raise SystemExit(f"--variant {text}: {key} takes 0, 1, false or true")
        settings[key] = (value.lower() in ("1", "true")) if kind is bool else kind(value)
    return name, settings


def generate(job: tuple[str, SynthConfig, str]) -> str:
    """Render the scene ``name`` into ``root`` unless it is there (generate_scene writes it whole or not at all)."""
    from sc4dgs_ns.synth.generate import generate_scene

    name, config, root = job
    scene = Path(root) / name
    if not (scene / "gt_transforms.json").exists():
        generate_scene(config, scene, show_progress=False)
    return name


def _read_masks(folder: Path) -> np.ndarray:
    """The PNG masks [N, H, W] bool of ``folder`` in name order (non-zero = moving)."""
    import cv2

    return np.stack([cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0 for p in sorted(folder.glob("*.png"))])


def _gt_errors(transforms: Path, scene: Path) -> tuple[float, float]:
    """(focal error %, ATE % of the extent) of a calibration against the generator's cameras."""
    from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras

    m = camera_metrics(read_cameras(transforms), read_cameras(scene / "gt_transforms.json"))
    return 100 * m.focal_relative_error, 100 * m.ate_relative


def run_task(job: tuple[str, str, dict, str, bool]) -> dict:
    """One (scene, variant): the row."""
    from sc4dgs_ns.calib.config import CalibrationConfig
    from sc4dgs_ns.calib.pipeline import calibrate_scene
    from sc4dgs_ns.frames import load_frames
    from sc4dgs_ns.masks.config import MaskEstimatorConfig
    from sc4dgs_ns.masks.estimate import estimate_masks
    from sc4dgs_ns.masks.output import mask_iou

    name, variant, settings, root, calibrate = job
    scene = Path(root) / name
    given_masks = _read_masks(scene / "masks")
    config = CalibrationConfig(use_cache=False, masks_estimator=MaskEstimatorConfig(**settings))
    tic = time.perf_counter()
    row = {"scene": name, "variant": variant}
    if not calibrate:
        masks = estimate_masks(load_frames(scene / "images"), config).masks
    else:
        work = Path(root) / ".work" / f"variant-{variant}" / name
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(scene / "images", work / "images")
        est = calibrate_scene(work, None, config, progress=False)
        masks = _read_masks(work / "sc4dgs" / "masks")
        row["focal_err_pct_est"], row["ate_pct_est"] = _gt_errors(est.transforms_path, scene)
        row["motion_est"] = est.motion
        shutil.rmtree(work, ignore_errors=True)
    row.update(iou=mask_iou(masks, given_masks), est_pct=100 * float(masks.mean()),
               given_pct=100 * float(given_masks.mean()), seconds=time.perf_counter() - tic)
    return row


def generator_cameras_task(job: tuple[str, str, dict, str]) -> dict:
    """One (scene, variant) with the generator's cameras: the dense stage alone, its static depth range from the
    depth maps (the 0.5th-percentile static depth per frame / ``max_inverse_depth_factor``, as the calibrated range
    is set), no track seeds."""
    from sc4dgs_ns.cameras_io import read_transforms_json
    from sc4dgs_ns.frames import load_frames
    from sc4dgs_ns.masks.config import MaskEstimatorConfig
    from sc4dgs_ns.masks.dense import densify_masks
    from sc4dgs_ns.masks.output import mask_iou

    name, variant, settings, root = job
    scene = Path(root) / name
    given_masks = _read_masks(scene / "masks")
    cameras = read_transforms_json(scene / "gt_transforms.json")
    config = MaskEstimatorConfig(**settings)
    depths = [np.load(p) for p in sorted((scene / "depth").glob("*.npy"))]
    rho_max = np.array([config.max_inverse_depth_factor / float(np.percentile(d[~m], 0.5))
                        for d, m in zip(depths, given_masks)])  # [N]
    tic = time.perf_counter()
    masks, _, _ = densify_masks(load_frames(scene / "images").rgb, cameras.w2c, cameras.K()[0], rho_max,
                             [np.zeros((0, 2))] * len(rho_max), config)
    return {"scene": name, "variant": f"{variant}@gt", "iou": mask_iou(masks, given_masks),
            "est_pct": 100 * float(masks.mean()), "given_pct": 100 * float(given_masks.mean()),
            "seconds": time.perf_counter() - tic}


def run_any(job: tuple) -> dict:
    """A panel job: ("given", scene, root), ("variant", scene, variant, settings, root, calibrate) or ("gt", scene,
    variant, settings, root)."""
    if job[0] == "given":
        return given_calibration(job[1:])
    return generator_cameras_task(job[1:]) if job[0] == "gt" else run_task(job[1:])


def given_calibration(job: tuple[str, str]) -> dict:
    """The scene calibrated with its given masks: its errors against the generator's cameras."""
    from sc4dgs_ns.calib.config import CalibrationConfig
    from sc4dgs_ns.calib.pipeline import calibrate_scene

    name, root = job
    scene = Path(root) / name
    out = Path(root) / ".work" / "given" / name
    shutil.rmtree(out, ignore_errors=True)
    given = calibrate_scene(scene, out, CalibrationConfig(use_cache=False, masks="given"), progress=False)
    focal, ate = _gt_errors(given.transforms_path, scene)
    return {"scene": name, "focal_err_pct_given": focal, "ate_pct_given": ate, "motion_given": given.motion}


def summarise(rows: list[dict], given: dict[str, dict]) -> list[str]:
    """One line per (variant, panel)."""
    lines = []
    for variant in dict.fromkeys(r["variant"] for r in rows):
        for panel, prefix in (("tuning", "t"), ("varied", "v"), ("defaults", "d")):
            mine = [r for r in rows if r["variant"] == variant and r["scene"].startswith(prefix)]
            if not mine:
                continue
            iou = np.array([r["iou"] for r in mine])
            line = (f"{variant:>16s} {panel}: {len(mine)} scenes, mean IoU {iou.mean():.4f}, "
                    f"{int((iou >= PASS_IOU).sum())} >= {PASS_IOU}")
            calibrated = [r for r in mine if "focal_err_pct_est" in r and r["scene"] in given]
            if calibrated:
                strict = sum(within_factor(r, given[r["scene"]], slack=False) for r in calibrated)
                rule = sum(within_factor(r, given[r["scene"]], slack=True) for r in calibrated)
                line += (f", calibration within {CALIBRATION_FACTOR}x {strict}/{len(calibrated)} strict, "
                         f"{rule}/{len(calibrated)} by the test rule")
            lines.append(line)
    return lines


def within_factor(row: dict, given: dict, slack: bool) -> bool:
    """The focal and the ATE error with the estimated masks within 1.5x of those with the given ones; with ``slack``
    the rule of tests/masks/test_estimate.py (:data:`SLACK_PCT` added, the ATE only under a translating given-mask
    calibration). A NaN error (no extent to measure the ATE in) fails the strict rule."""
    focal_limit = CALIBRATION_FACTOR * given["focal_err_pct_given"] + (SLACK_PCT["focal"] if slack else 0.0)
    ate_limit = CALIBRATION_FACTOR * given["ate_pct_given"] + (SLACK_PCT["ate"] if slack else 0.0)
    ate_counts = not slack or given["motion_given"] == "translating"
    return bool(row["focal_err_pct_est"] <= focal_limit and (not ate_counts or row["ate_pct_est"] <= ate_limit))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tuning-seeds", type=int, nargs="*", default=list(range(8)))
    parser.add_argument("--varied-seeds", type=int, nargs="*", default=list(range(41, 47)))
    parser.add_argument("--default-seeds", type=int, nargs="*", default=[],
                        help="also the six kinds at the generator's defaults (320x240, 60 frames, supersample 3)")
    parser.add_argument("--variant", action="append", default=None, metavar="NAME[:key=value,...]",
                        help="estimator settings to compare (repeatable; default: main, the defaults)")
    parser.add_argument("--calibrate", action="store_true",
                        help="the whole pipeline per variant, and a given-mask calibration per scene")
    parser.add_argument("--generator-cameras", action="store_true",
                        help="also each variant's dense stage with the generator's cameras (rows NAME@gt)")
    parser.add_argument("--only", nargs="+", default=None, help="scenes whose name contains one of these")
    parser.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2)))
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/sc4dgs_mask_panel"))
    parser.add_argument("--out", type=Path, default=None, help="JSON lines, one row per (scene, variant)")
    parser.add_argument("--given-rows", type=Path, default=None,
                        help="an earlier --out whose given-mask calibrations are reused (they do not depend on the "
                             "estimator's settings): the scenes found there are not calibrated with their masks again")
    args = parser.parse_args()
    variants = [parse_variant(v) for v in (args.variant or ["main"])]
    names = [name for name, _ in variants]
    if len(set(names)) < len(names) or "given" in names:
        raise SystemExit("--variant: names must differ from each other and from 'given'")
    scenes = [(n, c) for n, c in scene_configs(args.tuning_seeds, args.varied_seeds, args.default_seeds)
              if not args.only or any(o in n for o in args.only)]
    given: dict[str, dict] = {}
    if args.given_rows:
        if not args.given_rows.is_file():
            raise SystemExit(f"--given-rows {args.given_rows}: no such file; give an earlier --out of --calibrate")
        with open(args.given_rows) as f:
            given = {r["scene"]: r for r in map(json.loads, f) if "focal_err_pct_given" in r}
    args.workdir.mkdir(parents=True, exist_ok=True)
    root = str(args.workdir)
    with open(args.out, "a") if args.out else open(os.devnull, "w") as out:
        def emit(row: dict) -> None:
            print(json.dumps(row), flush=True)
            out.write(json.dumps(row) + "\n")
            out.flush()

        pool = multiprocessing.get_context("spawn").Pool(args.workers)
        tic = time.perf_counter()
        for _ in pool.imap_unordered(generate, [(n, c, root) for n, c in scenes]):
            pass
        print(f"generated {len(scenes)} scenes in {time.perf_counter() - tic:.0f} s", flush=True)
        # the given-mask calibrations first: each row is written as soon as it is done
        jobs = [("given", n, root) for n, _ in scenes if n not in given] if args.calibrate else []
        jobs += [("variant", n, name, settings, root, args.calibrate) for n, _ in scenes for name, settings in variants]
        if args.generator_cameras:
            jobs += [("gt", n, name, settings, root) for n, _ in scenes for name, settings in variants]
        rows: list[dict] = []
        for row in pool.imap_unordered(run_any, jobs):
            if "variant" in row:
                rows.append(row)
            else:
                given[row["scene"]] = row
            emit(row)
        pool.close()  # let the workers exit (terminating them mid-teardown makes glog print a stack)
        pool.join()
        for line in summarise(rows, given):
            print(line)
            out.write(json.dumps({"summary": line}) + "\n")

if __name__ == "__main__":
    main()
