"""Train an sc4dgs preset through nerfstudio's Trainer and log the model's health as it trains.

Every ``--log-every`` steps one line: Gaussian count, opacity and scale statistics, non-finite parameters, the size
of the deformation at t = 0.5, and a held-out frame rendered in eval mode (PSNR, mean alpha). This is the run that
tells *when* a model stops drawing (pruned away, NaN, eval-time state); a JSON of all lines goes to ``--output``.

``--profile-at S1 S2 ...`` also tells where a step's time goes: from each ``S`` on, ``--profile-steps`` training
iterations run under ``torch.profiler`` (CPU and CUDA), then as many under ``cProfile`` (the Python side: which
functions the host spends the step in while the GPU waits); the wall time per step of the same number of steps
just before (unprofiled, CUDA-synchronised, the trainer's whole loop) and the Gaussian count go in the JSON, the
operator table (the model's ``sc4dgs.deformation`` / ``sc4dgs.rasterize`` / ``sc4dgs.loss`` ranges included) in
``<output>.profile-S.txt`` and the functions by cumulative and own time in ``<output>.cprofile-S.txt``.

    python bench/diagnose_training.py --data ../shared/data/davis-bmx-trees --method sc4dgs --steps 4000 \
        --calibration-dir /tmp/davis-calib --output /tmp/diag.json
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import torch
import tyro

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sc4dgs_ns.io_utils import write_json_atomic  # noqa: E402


@dataclass
class DiagnoseConfig:
    """Train with health logging."""

    data: Path
    """Scene folder (images/ + masks/, or any layout sc4dgs-data reads)."""
    method: str = "sc4dgs"
    """Registered preset: sc4dgs, sc4dgs-long or sc4dgs-cpu-smoke."""
    steps: int = 4000
    """Training steps."""
    log_every: int = 250
    """Steps between health lines."""
    calibration_dir: Optional[Path] = None
    """Calibration output/cache folder (default: <scene>/sc4dgs/)."""
    output: Path = Path("diagnose.json")
    """Where the health lines go (JSON)."""
    run_dir: Path = Path("outputs-diagnose")
    """nerfstudio run folder."""
    device: Optional[str] = None
    """Training device (cuda or cpu; default: the preset's)."""
    check_every: int = 10
    """Steps between checks that every parameter and the last means2d gradient are finite (the first failure is
    recorded in detail)."""
    profile_at: tuple[int, ...] = ()
    """Steps from which ``profile_steps`` iterations are profiled (each must be at least ``profile_steps``)."""
    profile_steps: int = 20
    """Iterations per profiled window (and per unprofiled timing window before it)."""
    model_overrides: dict[str, str] = field(default_factory=dict)
    """Model config fields to override, e.g. `--model-overrides use_deformation False` (values are Python literals)."""


def _health(model, eval_camera, eval_image: torch.Tensor, step: int) -> dict:
    """One health record of ``model`` at ``step`` (renders ``eval_camera`` in eval mode)."""
    from sc4dgs_ns.ns.model import GAUSSIAN_KEYS

    with torch.no_grad():
        params = {k: model.gauss_params[k] for k in GAUSSIAN_KEYS}
        opacity = torch.sigmoid(params["opacities"]).squeeze(-1)
        scale_max = torch.exp(params["scales"]).amax(-1)
        record = {
            "step": step,
            "gaussians": int(opacity.numel()),
            "opacity_mean": float(opacity.mean()) if opacity.numel() else 0.0,
            "opacity_over_0.05": float((opacity > 0.05).float().mean()) if opacity.numel() else 0.0,
            "scale_max_median": float(scale_max.median()) if opacity.numel() else 0.0,
            "scale_max_p99": float(torch.quantile(scale_max.float(), 0.99)) if opacity.numel() > 1 else 0.0,
            "nonfinite_params": int(sum((~torch.isfinite(p)).sum() for p in params.values())),
            "deformation_active": bool(model.deformation_active()),
        }
        if model.deformation_active() and opacity.numel():
            d_means, d_quats, d_scales = model.deformation(params["means"], 0.5)
            record["d_means_abs_mean"] = float(d_means.abs().mean())
            record["d_log_scales_abs_max"] = float(d_scales.abs().max())
            record["d_nonfinite"] = int(sum((~torch.isfinite(t)).sum() for t in (d_means, d_quats, d_scales)))
        was_training = model.training
        model.eval()
        outputs = model.get_outputs_for_camera(eval_camera)
        model.train(was_training)
        gt = model.get_gt_img(eval_image)
        rgb = outputs["rgb"]
        if rgb.shape != gt.shape:  # a downscaled training resolution: compare at the render's size
            gt = torch.nn.functional.interpolate(gt.permute(2, 0, 1)[None], size=rgb.shape[:2], mode="area")[0]
            gt = gt.permute(1, 2, 0)
        mse = float(((rgb - gt) ** 2).mean())
        record["eval_psnr"] = -10 * math.log10(max(mse, 1e-10))
        record["eval_alpha_mean"] = float(outputs["accumulation"].mean())
    return record


def _first_nonfinite(model, step: int) -> Optional[dict]:
    """Details of the non-finite values in ``model`` after ``step``, or None when all are finite."""
    with torch.no_grad():
        groups = {name: int((~torch.isfinite(torch.cat([p.reshape(-1) for p in params]))).sum())
                  for name, params in model.get_param_groups().items() if params}
        grad = getattr(model, "info", {}).get("means2d")
        grad = None if grad is None else grad.grad
        bad_grad = 0 if grad is None else int((~torch.isfinite(grad)).any(-1).sum())
        if not any(groups.values()) and bad_grad == 0:
            return None
        record = {"step": step, "nonfinite_per_group": groups, "gaussians_with_nonfinite_means2d_grad": bad_grad}
        if bad_grad and grad is not None:
            rows = (~torch.isfinite(grad)).any(-1).reshape(-1)
            if rows.numel() == model.num_points:
                scales = torch.exp(model.gauss_params["scales"][rows])
                record["bad_scales_min_max"] = [float(scales.min()), float(scales.max())]
                record["bad_opacity_mean"] = float(torch.sigmoid(model.gauss_params["opacities"][rows]).mean())
                record["bad_depths"] = model.info["depths"].reshape(-1)[rows][:8].tolist()
                record["bad_radii"] = model.info["radii"].reshape(-1)[rows][:8].tolist()
        return record


def _synchronised_time() -> float:
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return time.perf_counter()


def _profile_callbacks(cfg: DiagnoseConfig, model, profiles: list[dict], console) -> list:
    """Trainer callbacks that time ``cfg.profile_steps`` iterations before each step of ``cfg.profile_at``, profile
    as many from it with torch.profiler and as many after those with cProfile; each window's record goes to
    ``profiles`` and its tables to text files."""
    import cProfile
    import io
    import pstats

    from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackLocation

    from sc4dgs_ns.io_utils import write_text_atomic

    n = cfg.profile_steps
    starts = tuple(s for s in cfg.profile_at if s >= n)
    state: dict = {}
    activities = [torch.profiler.ProfilerActivity.CPU]
    if torch.cuda.is_available():
        activities.append(torch.profiler.ProfilerActivity.CUDA)

    def before(step: int) -> None:
        if step + n in starts:
            state["timed_from"] = _synchronised_time()
        if step in starts:
            state["unprofiled_ms"] = (_synchronised_time() - state.pop("timed_from")) * 1000 / n
            state["profiler"] = torch.profiler.profile(activities=activities)
            state["profiler"].start()
            state["profiled_from"] = _synchronised_time()

    def after(step: int) -> None:
        start = step - n + 1
        if start - n in starts and "cprofile" in state:
            state.pop("cprofile").disable()
            text = io.StringIO()
            stats = pstats.Stats(state.pop("cprofile_stats"), stream=text)
            stats.sort_stats("cumulative").print_stats(45)
            stats.sort_stats("tottime").print_stats(30)
            write_text_atomic(cfg.output.with_suffix(f".cprofile-{start - n}.txt"), text.getvalue())
            return
        if start not in starts or "profiler" not in state:
            return
        profiled_ms = (_synchronised_time() - state.pop("profiled_from")) * 1000 / n
        profiler = state.pop("profiler")
        profiler.stop()
        averages = profiler.key_averages()
        sort = "self_device_time_total" if torch.cuda.is_available() else "self_cpu_time_total"
        ranges = {event.key: {"cpu_ms_per_step": event.cpu_time_total / 1000 / n,
                              "device_ms_per_step": getattr(event, "device_time_total", 0.0) / 1000 / n}
                  for event in averages if event.key.startswith("sc4dgs.")}
        record = {"step": start, "steps": n, "gaussians": int(model.num_points),
                  "unprofiled_ms_per_step": state.pop("unprofiled_ms"), "profiled_ms_per_step": profiled_ms,
                  "ranges": ranges}
        profiles.append(record)
        table = averages.table(sort_by=sort, row_limit=40)
        by_cpu = averages.table(sort_by="cpu_time_total", row_limit=25)
        write_text_atomic(cfg.output.with_suffix(f".profile-{start}.txt"), f"{record}\n\n{table}\n\n{by_cpu}\n")
        console.print(f"profile from step {start}: {record}")
        state["cprofile_stats"] = state["cprofile"] = cProfile.Profile()
        state["cprofile"].enable()

    return [TrainingCallback([TrainingCallbackLocation.BEFORE_TRAIN_ITERATION], before),
            TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], after)]


def main(cfg: DiagnoseConfig) -> list[dict]:
    import ast

    from nerfstudio.configs.method_configs import all_methods
    from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackLocation
    from rich.console import Console

    console = Console()
    trainer_config = all_methods[cfg.method]
    trainer_config.max_num_iterations = cfg.steps
    trainer_config.pipeline.datamanager.data = cfg.data
    trainer_config.pipeline.datamanager.dataparser.output_dir = cfg.calibration_dir
    trainer_config.output_dir = cfg.run_dir
    trainer_config.vis = "tensorboard"
    if cfg.device is not None:
        trainer_config.machine.device_type = cfg.device
    trainer_config.steps_per_eval_all_images = 10**9
    trainer_config.steps_per_save = cfg.steps
    trainer_config.save_only_latest_checkpoint = True
    for name, value in cfg.model_overrides.items():  # dotted names reach nested configs (deformation.width)
        *parents, leaf = name.split(".")
        target = trainer_config.pipeline.model
        for parent in parents:
            target = getattr(target, parent)
        setattr(target, leaf, ast.literal_eval(value))
    trainer_config.set_timestamp()
    trainer_config.save_config()
    trainer = trainer_config.setup(local_rank=0, world_size=1)
    trainer.setup()
    pipeline = trainer.pipeline
    eval_camera, eval_batch = pipeline.datamanager.next_eval_image(0)
    records: list[dict] = []
    start = time.time()

    def log(step: int) -> None:
        record = _health(pipeline.model, eval_camera, eval_batch["image"], step)
        record["seconds"] = time.time() - start
        records.append(record)
        console.print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in record.items()))
        write_json_atomic(cfg.output, {"config": str(cfg), "records": records})

    failures: list[dict] = []

    def check(step: int) -> None:
        if not failures and (failure := _first_nonfinite(pipeline.model, step)) is not None:
            failures.append(failure)
            console.print(f"[red]first non-finite values after step {step}: {failure}")
            write_json_atomic(cfg.output.with_suffix(".nonfinite.json"), failure)

    trainer.callbacks.append(TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], log,
                                              update_every_num_iters=cfg.log_every))
    trainer.callbacks.append(TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], check,
                                              update_every_num_iters=cfg.check_every))
    profiles: list[dict] = []
    for callback in _profile_callbacks(cfg, pipeline.model, profiles, console):
        trainer.callbacks.append(callback)
    trainer.train()
    log(cfg.steps)
    if profiles:
        write_json_atomic(cfg.output.with_suffix(".profiles.json"), {"config": str(cfg), "windows": profiles})
    console.print(f"config: {trainer_config.get_base_dir() / 'config.yml'}")
    return records


if __name__ == "__main__":
    main(tyro.cli(DiagnoseConfig))
