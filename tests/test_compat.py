"""Tests for sc4dgs_ns.compat: nerfstudio checkpoints load with torch.load's weights_only default (torch >= 2.6)."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch
from nerfstudio.engine.optimizers import AdamOptimizerConfig, Optimizers
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig

from sc4dgs_ns.compat import checkpoint_safe_globals, register_checkpoint_safe_globals

NUMPY_2 = int(np.__version__.split(".")[0]) >= 2
SCALAR_NAME = "numpy._core.multiarray.scalar" if NUMPY_2 else "numpy.core.multiarray.scalar"
OTHER_NUMPY_SCALAR_NAME = "numpy.core.multiarray.scalar" if NUMPY_2 else "numpy._core.multiarray.scalar"


class TinyPipeline(torch.nn.Module):
    """Stands in for a VanillaPipeline: a model with parameters of two groups and a buffer."""

    def __init__(self) -> None:
        super().__init__()
        self._model = torch.nn.Module()
        self._model.means = torch.nn.Parameter(torch.randn(8, 3))
        self._model.field = torch.nn.Linear(3, 4)
        self._model.register_buffer("step_count", torch.tensor(0))

    def param_groups(self) -> dict[str, list[torch.nn.Parameter]]:
        return {"means": [self._model.means], "field": list(self._model.field.parameters())}


def optimizers_for(pipeline: TinyPipeline) -> Optimizers:
    """nerfstudio Optimizers with Adam + ExponentialDecayScheduler per group, as splatfacto configures them."""
    config = {
        name: {
            "optimizer": AdamOptimizerConfig(lr=1.6e-4, eps=1e-15),
            "scheduler": ExponentialDecaySchedulerConfig(lr_final=1.6e-6, max_steps=10),
        }
        for name in ("means", "field")
    }
    return Optimizers(config, pipeline.param_groups())


def save_checkpoint_like_trainer(path, steps: int = 3) -> tuple[TinyPipeline, Optimizers]:
    """Train a few steps and save exactly what nerfstudio's Trainer.save_checkpoint saves."""
    torch.manual_seed(0)
    pipeline = TinyPipeline()
    optimizers = optimizers_for(pipeline)
    grad_scaler = torch.amp.GradScaler("cpu")
    for step in range(steps):
        optimizers.zero_grad_all()
        loss = pipeline._model.field(pipeline._model.means).square().mean()
        grad_scaler.scale(loss).backward()
        optimizers.optimizer_scaler_step_all(grad_scaler)
        grad_scaler.update()
        optimizers.scheduler_step_all(step)
    torch.save(
        {
            "step": steps,
            "pipeline": pipeline.state_dict(),
            "optimizers": {k: v.state_dict() for k, v in optimizers.optimizers.items()},
            "schedulers": {k: v.state_dict() for k, v in optimizers.schedulers.items()},
            "scalers": grad_scaler.state_dict(),
        },
        path,
    )
    return pipeline, optimizers


@pytest.fixture
def clean_safe_globals():
    """Run with torch's default weights-only allowlist, and restore the process-wide one afterwards."""
    saved = torch.serialization.get_safe_globals()
    torch.serialization.clear_safe_globals()
    yield
    torch.serialization.clear_safe_globals()
    torch.serialization.add_safe_globals(saved)


def test_checkpoint_needs_every_registered_global(tmp_path, clean_safe_globals):
    path = tmp_path / "step-000000003.ckpt"
    save_checkpoint_like_trainer(path)
    with pytest.raises(pickle.UnpicklingError):
        torch.load(path, map_location="cpu")
    assert {"numpy.dtype", SCALAR_NAME} <= set(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    # Minimal: leaving out any one global makes the load fail again (the other numpy spelling of the
    # scalar constructor is only for checkpoints written under the other numpy major version).
    entries = [entry for entry in checkpoint_safe_globals() if entry[1] != OTHER_NUMPY_SCALAR_NAME]
    for left_out in entries:
        torch.serialization.clear_safe_globals()
        torch.serialization.add_safe_globals([entry for entry in entries if entry is not left_out])
        with pytest.raises(pickle.UnpicklingError):
            torch.load(path, map_location="cpu")


def test_round_trip_with_registration(tmp_path, clean_safe_globals):
    path = tmp_path / "step-000000003.ckpt"
    pipeline, optimizers = save_checkpoint_like_trainer(path)
    register_checkpoint_safe_globals()
    loaded = torch.load(path, map_location="cpu")  # as ns-eval / ns-viewer / resume call it

    assert loaded["step"] == 3
    fresh = TinyPipeline()
    fresh.load_state_dict(loaded["pipeline"])
    for key, value in pipeline.state_dict().items():
        torch.testing.assert_close(fresh.state_dict()[key], value)
    restored = optimizers_for(fresh)
    restored.load_optimizers(loaded["optimizers"])  # as Trainer._load_checkpoint does
    restored.load_schedulers(loaded["schedulers"])
    for name, optimizer in optimizers.optimizers.items():
        lr = restored.optimizers[name].param_groups[0]["lr"]
        assert lr == pytest.approx(optimizer.param_groups[0]["lr"])
        assert restored.schedulers[name].get_last_lr() == pytest.approx(optimizers.schedulers[name].get_last_lr())
    assert loaded["scalers"]["scale"] > 0


def test_registration_is_idempotent_and_not_blanket(clean_safe_globals):
    register_checkpoint_safe_globals()
    once = set(map(str, torch.serialization.get_safe_globals()))
    register_checkpoint_safe_globals()
    assert set(map(str, torch.serialization.get_safe_globals())) == once
    assert len(once) == len(checkpoint_safe_globals())


def test_import_changes_nothing_and_loads_nothing_heavy():
    """Importing compat (the DataParser does) neither installs a hook nor loads nerfstudio & co.; install_hooks does."""
    code = (
        "import json, os, signal, sys, torch\n"
        "def state():\n"
        "    return [f'{sys.excepthook.__module__}.{sys.excepthook.__qualname__}', os.environ['PATH'],\n"
        "            len(torch.serialization.get_safe_globals()), signal.getsignal(signal.SIGINT).__qualname__]\n"
        "before = state()\n"
        "from sc4dgs_ns.compat import install_hooks\n"
        "imported = state()\n"
        "heavy = [m for m in ('nerfstudio', 'torchvision', 'torchmetrics', 'gsplat', 'cv2') if m in sys.modules]\n"
        "install_hooks()\n"
        "print(json.dumps([before, imported, state(), heavy]))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    before, imported, installed, heavy = json.loads(result.stdout.splitlines()[-1])
    assert imported == before and heavy == []
    assert installed[0] == "sc4dgs_ns.errors._excepthook"
    assert installed[2] == before[2] + len(checkpoint_safe_globals())
    assert before[3] == "default_int_handler" and installed[3] == "_interrupt_handler"


def test_bundled_ffmpeg_used_when_none_on_path(monkeypatch):
    """ns-render needs ffmpeg on PATH; without a system one the venv's link (scripts/install.sh) is put there."""
    import os
    import shutil
    import sys

    from sc4dgs_ns.compat import use_bundled_ffmpeg

    bundled = os.path.join(os.path.dirname(sys.executable), "ffmpeg")
    if not os.access(bundled, os.X_OK):
        pytest.skip("no ffmpeg beside the interpreter (the system has one, so install.sh linked none)")
    monkeypatch.setenv("PATH", "/nonexistent")
    use_bundled_ffmpeg()
    assert shutil.which("ffmpeg") == bundled
