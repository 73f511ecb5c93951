"""End-to-end benchmark: scene -> SPE + self-calibration -> 4D training -> held-out metrics, against alternatives.

For each scene (synthetic ``orbit``/``rotate`` with ground truth, or a real folder such as the DAVIS clip) and each
variant, in one process and on one machine:

* ``selfcal``    sc4dgs with self-calibrated cameras (the product);
* ``gt``         sc4dgs with the ground-truth cameras (upper bound; synthetic scenes only);
* ``colmap``     sc4dgs with pycolmap SfM cameras (the "COLMAP + Deformable-3DGS" route; needs bench/colmap_baseline.py);
* ``static``     nerfstudio's splatfacto (no deformation) on the same self-calibrated cameras and split (CUDA only);
* ``nodeform``   the sc4dgs model with its deformation switched off (the static baseline that also runs on a CPU).

It reports the time of each stage, training iterations/s, peak GPU memory, the final Gaussian count, held-out
PSNR/SSIM/LPIPS (odd frames) and camera metrics against GT where GT exists, prints a table, writes
``$OUT/end_to_end.json`` when ``OUT`` is set and appends to ``bench/RESULTS.md`` with ``--append-results``.

    python bench/bench_end_to_end.py --scenes orbit --frames 200 --iters 3000
    python bench/bench_end_to_end.py --scenes ../shared/data/davis-bmx-trees --variants selfcal static
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import torch
import tyro
from rich.console import Console

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sc4dgs_ns.errors import InputError, run_cli  # noqa: E402
from sc4dgs_ns.io_utils import write_json_atomic, write_text_atomic  # noqa: E402

CONSOLE = Console()
SYNTH_PRESETS = ("orbit", "rotate", "static", "long")


@dataclass
class EndToEndConfig:
    """End-to-end benchmark of the sc4dgs pipeline and its alternatives."""

    scenes: tuple[str, ...] = ("orbit",)
    """Synthetic presets (orbit, rotate, static, long) and/or scene folders."""
    variants: tuple[str, ...] = ("selfcal", "gt", "static")
    """Variants to run: selfcal, gt, colmap, static (splatfacto), nodeform (sc4dgs without deformation)."""
    frames: int = 200
    """Frames of each synthetic scene."""
    width: int = 480
    """Synthetic scene width in pixels."""
    height: int = 270
    """Synthetic scene height in pixels."""
    supersample: int = 3
    """Rays per pixel along each axis when rendering the synthetic scenes (1 renders 9x faster than 3)."""
    iters: int = 3000
    """Training iterations per variant."""
    method: str = "sc4dgs"
    """nerfstudio method of the 4D model."""
    work_dir: Path = Path("/tmp/sc4dgs-bench")
    """Scratch folder for scenes and runs (emptied per scene)."""
    append_results: bool = False
    """Append the table to bench/RESULTS.md."""
    colmap_models: dict[str, Path] = field(default_factory=dict)
    """Precomputed COLMAP models for the colmap variant, by scene label (e.g. orbit=/tmp/orbit_colmap/best): a machine
    without pycolmap (the GPU machines) trains on cameras made elsewhere; scenes without one run pycolmap here."""
    extra_train_args: tuple[str, ...] = ()
    """More ns-train arguments for every variant (e.g. --pipeline.model.deformation.mixed-precision True)."""


@dataclass
class RunResult:
    scene: str
    variant: str
    frames: int
    resolution: str
    cameras_s: Optional[float] = None
    train_s: Optional[float] = None
    eval_s: Optional[float] = None
    iters_per_s: Optional[float] = None
    peak_gpu_mb: Optional[float] = None
    gaussians: Optional[int] = None
    psnr: Optional[float] = None
    ssim: Optional[float] = None
    lpips: Optional[float] = None
    camera_metrics: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)
    error: Optional[str] = None


def _run(cmd: list[str], log: Path) -> float:
    """Run a command, tee its output to ``log``; returns wall seconds; raises with the log's tail on failure."""
    tic = time.perf_counter()
    with open(log, "w") as f:
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if proc.returncode != 0:
        tail = log.read_text()[-2000:]
        raise RuntimeError(f"{' '.join(cmd[:3])} failed ({proc.returncode}):\n{tail}")
    return time.perf_counter() - tic


def _tensorboard_scalars(run_dir: Path) -> dict[str, list[float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list[float]] = {}
    for events in run_dir.glob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend(e.value for e in acc.Scalars(tag))
    return out


def _gaussian_count(run_dir: Path) -> Optional[int]:
    ckpts = sorted((run_dir / "nerfstudio_models").glob("step-*.ckpt"))
    if not ckpts:
        return None
    state = torch.load(ckpts[-1], map_location="cpu", weights_only=False)["pipeline"]
    key = next((k for k in state if k.endswith("gauss_params.means")), None)
    return int(state[key].shape[0]) if key else None


def prepare_scene(name: str, cfg: EndToEndConfig) -> tuple[Path, Optional[Path]]:
    """A synthetic preset is generated into the work dir; a folder is used in place (never modified: its
    calibration output goes to the work dir)."""
    if name in SYNTH_PRESETS:
        from sc4dgs_ns.synth.config import SynthConfig
        from sc4dgs_ns.synth.generate import generate_scene

        scene = cfg.work_dir / f"{name}-{cfg.frames}f-{cfg.width}x{cfg.height}"
        if not (scene / "gt_transforms.json").exists():
            generate_scene(SynthConfig(preset=name, width=cfg.width, height=cfg.height, num_frames=cfg.frames,
                                       supersample=cfg.supersample), scene)
        return scene, scene / "gt_transforms.json"
    scene = Path(name)
    if not scene.exists():
        raise InputError(f"--scenes: {scene} is neither a synthetic preset {SYNTH_PRESETS} nor a folder")
    gt = scene / "gt_transforms.json"
    return scene, gt if gt.exists() else None


def _train_and_eval(res: RunResult, cfg: EndToEndConfig, method: str, scene: Path, run_root: Path,
                    dataparser_args: list[str], model_args: tuple[str, ...] | list[str] = ()) -> None:
    name = f"{res.scene}-{res.variant}".replace("/", "_")
    iters = str(cfg.iters)
    cmd = ["ns-train", method, "--data", str(scene), "--output-dir", str(run_root), "--experiment-name", name,
           "--timestamp", "bench", "--max-num-iterations", iters, "--vis", "tensorboard",
           "--steps-per-eval-image", "1000000", "--steps-per-eval-batch", "0",
           "--steps-per-eval-all-images", "1000000", "--steps-per-save", iters,
           "--viewer.quit-on-train-completion", "True", *model_args, *cfg.extra_train_args]
    if method != "sc4dgs":
        cmd += ["sc4dgs-data"]
    cmd += dataparser_args
    run_dir = run_root / name / method / "bench"
    res.train_s = _run(cmd, run_root / f"{name}.train.log")
    scalars = _tensorboard_scalars(run_dir)
    iter_times = scalars.get("Train Iter (time)", [])
    if iter_times:
        iter_times = sorted(iter_times[len(iter_times) // 10:])  # drop the start-up tenth
        res.iters_per_s = 1.0 / iter_times[len(iter_times) // 2]
    mem = scalars.get("GPU Memory (MB)", [])
    res.peak_gpu_mb = max(mem) if mem and max(mem) > 0 else None  # nerfstudio logs 0 without CUDA
    res.gaussians = _gaussian_count(run_dir)
    eval_json = run_root / f"{name}.eval.json"
    res.eval_s = _run(["ns-eval", "--load-config", str(run_dir / "config.yml"), "--output-path", str(eval_json)],
                      run_root / f"{name}.eval.log")
    metrics = json.loads(eval_json.read_text())["results"]
    res.psnr, res.ssim, res.lpips = metrics.get("psnr"), metrics.get("ssim"), metrics.get("lpips")


def run_scene(name: str, cfg: EndToEndConfig) -> list[RunResult]:
    from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
    from sc4dgs_ns.calib.pipeline import calibrate_scene

    scene, gt = prepare_scene(name, cfg)
    run_root = cfg.work_dir / "runs"
    run_root.mkdir(parents=True, exist_ok=True)
    calib_dir = scene / "sc4dgs" if name in SYNTH_PRESETS else cfg.work_dir / f"{scene.name}-sc4dgs"
    label = name if name in SYNTH_PRESETS else scene.name
    import imageio.v2  # noqa: F401  (warm imports out of the timing)

    tic = time.perf_counter()
    calib = calibrate_scene(scene, calib_dir, progress=False)
    cameras_s = time.perf_counter() - tic
    calib_info = {"mean_error_px": calib.mean_error_px, "focal_px": calib.focal_px, "motion": calib.motion,
                  "timings_s": calib.timings_s}
    cam_metrics = camera_metrics(calib.cameras, read_cameras(gt)).to_dict() if gt else {}
    selfcal_args = ["--output-dir", str(calib_dir)]
    results = []
    for variant in cfg.variants:
        res = RunResult(scene=label, variant=variant, frames=len(calib.cameras),
                        resolution=f"{calib.cameras.width}x{calib.cameras.height}")
        try:
            if variant in ("selfcal", "static", "nodeform"):
                res.cameras_s, res.camera_metrics, res.calibration = cameras_s, cam_metrics, calib_info
                method = "splatfacto" if variant == "static" else cfg.method
                extra = ["--pipeline.model.use-deformation", "False"] if variant == "nodeform" else []
                _train_and_eval(res, cfg, method, scene, run_root, selfcal_args, extra)
            elif variant == "gt":
                if gt is None:
                    raise InputError(f"{scene}: no gt_transforms.json for the gt variant")
                _train_and_eval(res, cfg, cfg.method, scene, run_root,
                                selfcal_args + ["--use-reference-cameras", "True", "--reference-cameras", str(gt)])
            elif variant == "colmap":
                model = cfg.colmap_models.get(label)
                if model is None:
                    sys.path.insert(0, str(ROOT / "bench"))
                    from colmap_baseline import run_colmap

                    row = run_colmap(scene, cfg.work_dir)
                    res.cameras_s = row["time_s"]
                    res.calibration = {"registered": row["registered"], "frames": row["frames"]}
                    model = cfg.work_dir / f"{scene.name}_colmap" / "best"
                if gt:
                    res.camera_metrics = camera_metrics(read_cameras(model), read_cameras(gt)).to_dict()
                _train_and_eval(res, cfg, cfg.method, scene, run_root,
                                selfcal_args + ["--use-reference-cameras", "True", "--reference-cameras", str(model)])
            else:
                raise InputError(f"--variants: unknown variant {variant!r} (selfcal, gt, colmap, static, nodeform)")
        except (RuntimeError, InputError, ImportError) as exc:
            res.error = str(exc).splitlines()[0][:300]
            CONSOLE.print(f"[red]{label}/{variant}: {exc}")
        results.append(res)
    return results


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def report(results: list[RunResult], cfg: EndToEndConfig) -> str:
    device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else f"CPU ({platform.processor() or 'x86_64'})"
    header = ("| scene | variant | frames | res | cameras s | train s | it/s | peak GPU MB | Gaussians | PSNR | SSIM "
              "| LPIPS | ATE / extent | RPE-t | RPE-r deg (median) | focal err |")
    lines = [f"### End to end, {device}, {cfg.method}, {cfg.iters} iterations ({time.strftime('%Y-%m-%d')})", "",
             header,
             "|" + "---|" * 16]
    for r in results:
        m = r.camera_metrics
        row = [r.scene, r.variant, str(r.frames), r.resolution, _fmt(r.cameras_s, ".1f"), _fmt(r.train_s, ".0f"),
               _fmt(r.iters_per_s, ".1f"), _fmt(r.peak_gpu_mb, ".0f"), _fmt(r.gaussians, "d"), _fmt(r.psnr, ".2f"),
               _fmt(r.ssim, ".3f"), _fmt(r.lpips, ".3f"), _fmt(m.get("ate_relative"), ".4%"),
               _fmt(m.get("rpe_translation"), ".4f"), _fmt(m.get("rpe_rotation_deg_median"), ".3f"),
               _fmt(m.get("focal_relative_error"), ".3%")]
        if r.error:
            row[-1] += f" (failed: {r.error[:80]})"
        lines.append("| " + " | ".join(row) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    return text


def main(cfg: EndToEndConfig) -> list[RunResult]:
    if shutil.which("ns-train") is None:
        raise InputError("ns-train is not on PATH; activate the venv (source .venv/bin/activate) or source "
                         "bench/gpu_setup.sh")
    results = [r for name in cfg.scenes for r in run_scene(name, cfg)]
    text = report(results, cfg)
    if os.environ.get("OUT"):
        write_json_atomic(Path(os.environ["OUT"]) / "end_to_end.json",
                          {"config": {k: str(v) for k, v in asdict(cfg).items()},
                           "results": [asdict(r) for r in results]})
    if cfg.append_results:
        path = ROOT / "bench" / "RESULTS.md"
        old = path.read_text() if path.exists() else "# Benchmark results\n"
        write_text_atomic(path, old.rstrip("\n") + "\n\n" + text)
    return results


if __name__ == "__main__":
    run_cli(main, tyro.cli(EndToEndConfig))
