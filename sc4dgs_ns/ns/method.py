"""nerfstudio registration of the ``sc4dgs`` methods (``ns-train sc4dgs``): plain :class:`MethodSpecification`
constants, one per preset file in ``sc4dgs_ns/configs/`` (see its README; :mod:`sc4dgs_ns.ns.presets` reads them).

nerfstudio imports this module for method discovery (entry points ``nerfstudio.method_configs``), after its own
method configs; the DataParser spec lives in :mod:`sc4dgs_ns.ns.dataparser`. Importing either changes nothing
global (the hooks of :func:`sc4dgs_ns.compat.install_hooks` come with the DataParser).
"""

from __future__ import annotations

from typing import Any, Dict

import torch

from nerfstudio.configs.base_config import MachineConfig, ViewerConfig
from nerfstudio.engine.optimizers import AdamOptimizerConfig
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
from nerfstudio.engine.trainer import TrainerConfig
from nerfstudio.plugins.types import MethodSpecification
from sc4dgs_ns.ns.dataparser import Sc4dgsDataParserConfig
from sc4dgs_ns.ns.datamanager import Sc4dgsDatamanagerConfig
from sc4dgs_ns.ns.model import Sc4dgsModelConfig
from sc4dgs_ns.ns.pipeline import Sc4dgsPipelineConfig
from sc4dgs_ns.ns.presets import CONFIGS_DIR, Preset, apply_overrides, load_preset


def _optimizers(max_steps: int) -> Dict[str, Any]:
    """splatfacto's per-group optimizers, plus the deformation MLP (Adam, exponential decay as Deformable-3DGS)."""

    def adam(lr: float, lr_final: float | None = None, warmup_steps: int = 0) -> Dict[str, Any]:
        scheduler = None
        if lr_final is not None:
            scheduler = ExponentialDecaySchedulerConfig(lr_final=lr_final, max_steps=max_steps,
                                                        warmup_steps=warmup_steps, lr_pre_warmup=0.0)
        return {"optimizer": AdamOptimizerConfig(lr=lr, eps=1e-15), "scheduler": scheduler}

    return {
        "means": adam(1.6e-4, 1.6e-6),
        "features_dc": adam(0.0025),
        "features_rest": adam(0.0025 / 20),
        "opacities": adam(0.05),
        "scales": adam(0.005),
        "quats": adam(0.001),
        "deformation": adam(8e-4, 8e-6),
        "camera_opt": adam(1e-4, 5e-7, warmup_steps=1000),
        "bilateral_grid": adam(2e-3, 1e-4, warmup_steps=1000),
    }


def sc4dgs_trainer_config(method_name: str, max_steps: int) -> TrainerConfig:
    """The defaults every preset starts from: splatfacto's TrainerConfig (optimizers, eval and save cadence) with
    the sc4dgs DataParser, datamanager (motion masks in the batches), pipeline (averages that skip undefined metrics)
    and model, on CUDA when there is one."""
    return TrainerConfig(
        steps_per_eval_image=100,
        steps_per_eval_batch=0,
        steps_per_save=2000,
        steps_per_eval_all_images=1000,
        mixed_precision=False,
        viewer=ViewerConfig(num_rays_per_chunk=1 << 15),
        vis="viewer",
        machine=MachineConfig(device_type="cuda" if torch.cuda.is_available() else "cpu"),
        method_name=method_name,
        max_num_iterations=max_steps,
        pipeline=Sc4dgsPipelineConfig(
            datamanager=Sc4dgsDatamanagerConfig(dataparser=Sc4dgsDataParserConfig(), cache_images_type="uint8"),
            model=Sc4dgsModelConfig(),
        ),
        optimizers=_optimizers(max_steps),
    )


def method_from_preset(preset: Preset) -> MethodSpecification:
    """The method of one preset file: :func:`sc4dgs_trainer_config` with the file's ``config`` applied."""
    config = sc4dgs_trainer_config(preset.method, preset.config["max_num_iterations"])
    apply_overrides(config, preset.config, where=str(preset.path))
    return MethodSpecification(config=config, description=preset.description)


sc4dgs_method = method_from_preset(load_preset(CONFIGS_DIR / "sc4dgs.yaml"))
sc4dgs_long_method = method_from_preset(load_preset(CONFIGS_DIR / "sc4dgs-long.yaml"))
sc4dgs_cpu_smoke_method = method_from_preset(load_preset(CONFIGS_DIR / "sc4dgs-cpu-smoke.yaml"))
