"""The sc4dgs pipeline: nerfstudio's VanillaPipeline whose held-out averages skip the frames that leave a metric
undefined.

``psnr_static`` / ``ssim_static`` (the model's metrics outside a frame's motion mask) are NaN for a frame that its
mask covers entirely; nerfstudio's plain mean over frames would make the clip's figure NaN. Here a metric that some
frames leave undefined is averaged over the frames that define it, and ``<metric>_frames`` says how many did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Type

import torch

from nerfstudio.pipelines.base_pipeline import VanillaPipeline, VanillaPipelineConfig


def average_defined(averages: Dict[str, float], per_frame: List[Dict[str, float]], get_std: bool
                    ) -> Dict[str, float]:
    """``averages`` (nerfstudio's per-metric means, and ``<metric>_std`` with ``get_std``) with every metric that is
    NaN in some of ``per_frame`` re-averaged over the frames where it is not, plus ``<metric>_frames``."""
    result = dict(averages)
    for key in sorted({key for frame in per_frame for key in frame}):
        values = [frame[key] for frame in per_frame if key in frame]
        if not any(math.isnan(value) for value in values):
            continue
        defined = torch.tensor([value for value in values if not math.isnan(value)], dtype=torch.float64)
        result[f"{key}_frames"] = int(defined.numel())
        result[key] = float(defined.mean()) if defined.numel() else float("nan")
        if get_std:
            result[f"{key}_std"] = float(defined.std()) if defined.numel() > 1 else float("nan")
    return result


class Sc4dgsPipeline(VanillaPipeline):
    """:class:`VanillaPipeline` with :func:`average_defined` applied to the held-out averages."""

    def get_average_eval_image_metrics(self, step: Optional[int] = None, output_path: Optional[Path] = None,
                                       get_std: bool = False):
        per_frame: List[Dict[str, float]] = []
        self.model.eval_metrics_record = per_frame
        try:
            averages = super().get_average_eval_image_metrics(step, output_path, get_std)
        finally:
            self.model.eval_metrics_record = None
        return average_defined(averages, per_frame, get_std)


@dataclass
class Sc4dgsPipelineConfig(VanillaPipelineConfig):
    """nerfstudio's pipeline; held-out averages skip frames where a metric is undefined."""

    _target: Type = field(default_factory=lambda: Sc4dgsPipeline)
