"""nerfstudio registration: the ``sc4dgs`` methods (``ns-train sc4dgs``) and the ``sc4dgs-data`` DataParser.

nerfstudio imports this module on every ``ns-train --help`` (entry-point discovery), so it only imports what
nerfstudio has already imported; the heavy parts (calibration, rasterizer, LPIPS) load when a run starts.

Methods (presets; any field can still be changed on the command line):

* ``sc4dgs``: DAVIS-like short clips (50-100 frames): 20k steps, deformation after a 1k-step static warm-up.
* ``sc4dgs-long``: NeRF-DS-like long videos (hundreds of frames): 40k steps, 3k-step warm-up, densification to 20k.
* ``sc4dgs-cpu-smoke``: a few hundred steps on the CPU for tiny scenes (tests, quick checks): full resolution from
  the start, refinement every 50 steps, a small MLP, TensorBoard instead of the viewer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Dict

import torch

from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from sc4dgs_ns.compat import register_checkpoint_safe_globals, use_bundled_ffmpeg
from sc4dgs_ns.errors import install_excepthook
from sc4dgs_ns.ns.dataparser import Sc4dgsDataParserConfig

if TYPE_CHECKING:
    from nerfstudio.engine.trainer import TrainerConfig
    from nerfstudio.plugins.types import MethodSpecification
    from sc4dgs_ns.ns.model import Sc4dgsModelConfig

install_excepthook()
register_checkpoint_safe_globals()
use_bundled_ffmpeg()

sc4dgs_dataparser = DataParserSpecification(
    config=Sc4dgsDataParserConfig(),
    description="Monocular video of a dynamic scene, self-calibrated by SC-4DGS (no poses or intrinsics needed).",
)
"""The ``sc4dgs-data`` DataParser (entry point ``nerfstudio.dataparser_configs``)."""


def _optimizers(max_steps: int, deformation_lr: tuple[float, float] = (8e-4, 8e-6)) -> Dict[str, Any]:
    """splatfacto's per-group optimizers, plus the deformation MLP (Adam, exponential decay as Deformable-3DGS)."""
    from nerfstudio.engine.optimizers import AdamOptimizerConfig
    from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig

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
        "deformation": adam(*deformation_lr),
        "camera_opt": adam(1e-4, 5e-7, warmup_steps=1000),
        "bilateral_grid": adam(2e-3, 1e-4, warmup_steps=1000),
    }


def sc4dgs_trainer_config(method_name: str, max_steps: int, model: Sc4dgsModelConfig,
                          deformation_lr: tuple[float, float] = (8e-4, 8e-6), **trainer: Any) -> TrainerConfig:
    """splatfacto's TrainerConfig with the sc4dgs DataParser and model; ``deformation_lr`` is the MLP's (initial,
    final) learning rate; ``trainer`` overrides TrainerConfig fields."""
    from nerfstudio.configs.base_config import MachineConfig, ViewerConfig
    from nerfstudio.data.datamanagers.full_images_datamanager import FullImageDatamanagerConfig
    from nerfstudio.engine.trainer import TrainerConfig
    from nerfstudio.pipelines.base_pipeline import VanillaPipelineConfig

    defaults: Dict[str, Any] = dict(
        steps_per_eval_image=100,
        steps_per_eval_batch=0,
        steps_per_save=2000,
        steps_per_eval_all_images=1000,
        mixed_precision=False,
        viewer=ViewerConfig(num_rays_per_chunk=1 << 15),
        vis="viewer",
        machine=MachineConfig(device_type="cuda" if torch.cuda.is_available() else "cpu"),
    )
    defaults.update(trainer)
    return TrainerConfig(
        method_name=method_name,
        max_num_iterations=max_steps,
        pipeline=VanillaPipelineConfig(
            datamanager=FullImageDatamanagerConfig(dataparser=Sc4dgsDataParserConfig(), cache_images_type="uint8"),
            model=model,
        ),
        optimizers=_optimizers(max_steps, deformation_lr),
        **defaults,
    )


def _sc4dgs() -> MethodSpecification:
    from nerfstudio.plugins.types import MethodSpecification
    from sc4dgs_ns.ns.model import Sc4dgsModelConfig

    return MethodSpecification(
        config=sc4dgs_trainer_config("sc4dgs", 20000, Sc4dgsModelConfig(deformation_warmup_steps=1000)),
        description="SC-4DGS: self-calibrating 4D Gaussian splatting from a casual monocular video (short clips).",
    )


def _sc4dgs_long() -> MethodSpecification:
    from nerfstudio.plugins.types import MethodSpecification
    from sc4dgs_ns.ns.model import Sc4dgsModelConfig

    return MethodSpecification(
        config=sc4dgs_trainer_config(
            "sc4dgs-long", 40000, Sc4dgsModelConfig(deformation_warmup_steps=3000, stop_split_at=20000)),
        description="SC-4DGS for long monocular videos (hundreds of frames): longer schedule and warm-up.",
    )


def _sc4dgs_cpu_smoke() -> MethodSpecification:
    from nerfstudio.configs.base_config import LoggingConfig, MachineConfig
    from nerfstudio.plugins.types import MethodSpecification
    from sc4dgs_ns.model.deformation import DeformationConfig
    from sc4dgs_ns.ns.model import Sc4dgsModelConfig

    model = Sc4dgsModelConfig(deformation=DeformationConfig(depth=4, width=64, skips=(2,)),
                              deformation_warmup_steps=100, warmup_length=50, refine_every=50, num_downscales=0,
                              sh_degree=1, sh_degree_interval=100, background_color="black")
    return MethodSpecification(
        config=sc4dgs_trainer_config(
            "sc4dgs-cpu-smoke", 300, model, deformation_lr=(3e-3, 3e-4), steps_per_eval_image=1000,
            steps_per_eval_all_images=100000, steps_per_save=100000, vis="tensorboard",
            logging=LoggingConfig(steps_per_log=10), machine=MachineConfig(device_type="cpu")),
        description="SC-4DGS smoke preset: a few hundred steps on the CPU for tiny scenes.",
    )


_METHODS: Dict[str, Callable[[], "MethodSpecification"]] = {
    "sc4dgs_method": _sc4dgs,
    "sc4dgs_long_method": _sc4dgs_long,
    "sc4dgs_cpu_smoke_method": _sc4dgs_cpu_smoke,
}


def __getattr__(name: str) -> MethodSpecification:
    """Build the method specifications on first use (PEP 562): the ``sc4dgs-data`` entry point loads this module
    while nerfstudio is still importing its datamanagers, which the TrainerConfig needs."""
    if name not in _METHODS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    spec = _METHODS[name]()
    globals()[name] = spec
    return spec
