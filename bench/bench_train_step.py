"""Training-step throughput of the sc4dgs model at a fixed Gaussian count, and where the time goes.

Builds :class:`~sc4dgs_ns.ns.model.Sc4dgsModel` directly (no data loading, no densification) with N random
Gaussians in front of a 480x270 camera and times full training steps (render at a time, splatfacto loss, backward,
Adam on every parameter group) for several settings, plus the two parts alone: the deformation MLP (forward + backward)
and the rasterizer (gsplat forward + backward). Median of CUDA-event-timed steps after a warm-up.

    python bench/bench_train_step.py --gaussians 200000
    OUT=/tmp/o python bench/bench_train_step.py --append-results
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import tyro
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sc4dgs_ns.errors import InputError, run_cli  # noqa: E402
from sc4dgs_ns.io_utils import write_json_atomic, write_text_atomic  # noqa: E402

CONSOLE = Console()


@dataclass
class StepBenchConfig:
    """Throughput of sc4dgs training steps."""

    gaussians: int = 200_000
    """Number of Gaussians."""
    width: int = 480
    """Image width in pixels."""
    height: int = 270
    """Image height in pixels."""
    steps: int = 50
    """Timed steps per setting (after 10 warm-up steps)."""
    settings: tuple[str, ...] = ("static", "fp32", "tf32", "bf16", "bf16-compile")
    """static (no deformation), fp32, tf32 (TF32 matmuls), bf16 (MLP under bf16 autocast), bf16-compile (and the MLP
    compiled with torch.compile)."""
    append_results: bool = False
    """Append the table to bench/RESULTS.md."""


def _model(cfg: StepBenchConfig, setting: str):
    from nerfstudio.data.scene_box import SceneBox

    from sc4dgs_ns.model.deformation import DeformationConfig
    from sc4dgs_ns.ns.model import Sc4dgsModelConfig

    g = torch.Generator().manual_seed(0)
    xyz = torch.randn(cfg.gaussians, 3, generator=g) * 0.6 + torch.tensor([0.0, 0.0, 0.0])
    rgb = torch.randint(0, 255, (cfg.gaussians, 3), generator=g, dtype=torch.uint8)
    config = Sc4dgsModelConfig(
        use_deformation=setting != "static", deformation_warmup_steps=0, num_downscales=0, sh_degree=3,
        deformation=DeformationConfig(mixed_precision=setting.startswith("bf16"), compile=setting.endswith("compile")),
    )
    model = config.setup(scene_box=SceneBox(aabb=torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=100,
                         metadata={"points3D_xyz": xyz, "points3D_rgb": rgb}, device="cuda")
    return model.cuda().train()


def _camera(cfg: StepBenchConfig):
    from nerfstudio.cameras.cameras import Cameras

    c2w = torch.eye(4)[None, :3, :4].clone()
    c2w[0, 2, 3] = 3.0  # OpenGL camera at z=3 looking down -z, towards the origin
    return Cameras(camera_to_worlds=c2w, fx=400.0, fy=400.0, cx=cfg.width / 2, cy=cfg.height / 2,
                   width=cfg.width, height=cfg.height, times=torch.tensor([[0.5]])).to("cuda")


def _time(fn, steps: int) -> float:
    for _ in range(10):
        fn()
    times = []
    for _ in range(steps):
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        fn()
        end.record()
        torch.cuda.synchronize()
        times.append(start.elapsed_time(end))
    return statistics.median(times)


def _optimizers(model, steps: int):
    """The sc4dgs preset's per-group optimizers (nerfstudio ``Optimizers``), as the trainer builds them."""
    from nerfstudio.engine.optimizers import Optimizers

    from sc4dgs_ns.ns.method import sc4dgs_trainer_config

    config = sc4dgs_trainer_config("bench", steps).optimizers
    groups = model.get_param_groups()
    return Optimizers({name: config[name] for name in groups}, groups)


def _time_mlp(model, steps: int) -> float:
    means = model.means.detach()
    times = torch.full((means.shape[0], 1), 0.5, device="cuda")

    def mlp():
        outs = model.deformation(means, times)
        sum(o.float().sum() for o in outs).backward()

    return _time(mlp, steps)


def _time_rasterizer(model, camera, cfg: StepBenchConfig) -> float:
    from sc4dgs_ns.model.rasterize import rasterize_gaussians

    K = camera.get_intrinsics_matrices().cuda()
    viewmat = torch.eye(4, device="cuda")[None]
    viewmat[0, 2, 3] = 3.0

    def raster():
        img, _, _ = rasterize_gaussians(model.means, model.quats, torch.exp(model.scales),
                                        torch.sigmoid(model.opacities).squeeze(-1),
                                        torch.sigmoid(model.features_dc), viewmat, K, cfg.width, cfg.height,
                                        packed=False)
        img.sum().backward()

    return _time(raster, cfg.steps)


def bench_setting(cfg: StepBenchConfig, setting: str) -> dict:
    """One setting's training step as the trainer runs it: forward at a random time, splatfacto's loss, backward,
    every optimizer group's step and scheduler-free Adam update, with the model's step callback."""
    torch.backends.cuda.matmul.allow_tf32 = setting != "fp32"
    torch.backends.cudnn.allow_tf32 = setting != "fp32"
    model = _model(cfg, setting)
    camera = _camera(cfg)
    optimizers = _optimizers(model, cfg.steps + 10)
    batch = {"image": torch.rand(cfg.height, cfg.width, 3, device="cuda")}
    camera_times = torch.rand(1000, generator=torch.Generator().manual_seed(1)).tolist()
    state = {"i": 0}

    def step():
        model.step_cb(optimizers, state["i"])
        camera.times = torch.full((1, 1), camera_times[state["i"] % 1000], device="cuda")
        state["i"] += 1
        outputs = model.get_outputs(camera)
        loss = sum(model.get_loss_dict(outputs, batch).values())
        optimizers.zero_grad_all()
        loss.backward()
        optimizers.optimizer_step_all()

    torch.cuda.reset_peak_memory_stats()
    step_ms = _time(step, cfg.steps)
    row = {"setting": setting, "step_ms": step_ms, "iters_per_s": 1000.0 / step_ms,
           "peak_mb": torch.cuda.max_memory_allocated() / 2**20}
    if setting == "static":
        row["raster_ms"] = _time_rasterizer(model, camera, cfg)
    else:
        row["mlp_ms"] = _time_mlp(model, cfg.steps)
    return row


def main(cfg: StepBenchConfig) -> list[dict]:
    if not torch.cuda.is_available():
        raise InputError("bench_train_step.py needs a CUDA GPU (it times gsplat's kernels)")
    rows = [bench_setting(cfg, s) for s in cfg.settings]
    device = torch.cuda.get_device_name(0)
    table = Table("setting", "step ms", "it/s", "peak MB", "MLP fwd+bwd ms", "raster fwd+bwd ms",
                  title=f"{device}, {cfg.gaussians} Gaussians, {cfg.width}x{cfg.height}")
    lines = [f"### Training step, {device}, {cfg.gaussians} Gaussians, {cfg.width}x{cfg.height} "
             f"({time.strftime('%Y-%m-%d')})", "",
             "| setting | step ms | it/s | peak MB | MLP fwd+bwd ms | raster fwd+bwd ms |", "|---|---|---|---|---|---|"]
    for r in rows:
        vals = [r["setting"], f"{r['step_ms']:.2f}", f"{r['iters_per_s']:.1f}", f"{r['peak_mb']:.0f}",
                f"{r['mlp_ms']:.2f}" if "mlp_ms" in r else "-", f"{r['raster_ms']:.2f}" if "raster_ms" in r else "-"]
        table.add_row(*vals)
        lines.append("| " + " | ".join(vals) + " |")
    CONSOLE.print(table)
    if os.environ.get("OUT"):
        write_json_atomic(Path(os.environ["OUT"]) / "train_step.json", {"config": asdict(cfg), "device": device,
                                                                        "rows": rows})
    if cfg.append_results:
        path = ROOT / "bench" / "RESULTS.md"
        old = path.read_text() if path.exists() else "# Benchmark results\n"
        write_text_atomic(path, old.rstrip("\n") + "\n\n" + "\n".join(lines) + "\n")
    return rows


if __name__ == "__main__":
    run_cli(main, tyro.cli(StepBenchConfig))
