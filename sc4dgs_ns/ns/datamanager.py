"""The sc4dgs datamanager: nerfstudio's full-image datamanager whose images carry their motion mask.

Each frame's motion mask (True = moving) comes with its image as ``batch["motion_mask"]`` (``[H, W, 1]`` bool, at
the image's size), from the files the DataParser lists in ``metadata["motion_mask_filenames"]``. It is not
nerfstudio's ``mask`` (valid pixels, which the loss would ignore): the moving object is still reconstructed, and
the model reports held-out metrics on the static part of each frame too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Type

import torch

from nerfstudio.data.datamanagers.full_images_datamanager import FullImageDatamanager, FullImageDatamanagerConfig
from nerfstudio.data.datasets.base_dataset import InputDataset
from sc4dgs_ns.ns.dataparser import MOTION_MASK_FILES

MOTION_MASK = "motion_mask"
"""Batch key of an image's motion mask."""


class Sc4dgsDataset(InputDataset):
    """Images plus, when the DataParser found masks, each one's motion mask."""

    def get_metadata(self, data: Dict) -> Dict:
        from sc4dgs_ns.frames import read_frame_mask

        files = self.metadata.get(MOTION_MASK_FILES)
        if files is None:
            return {}
        height, width = data["image"].shape[:2]
        mask = read_frame_mask(files[data["image_idx"]], height, width)  # [H, W] bool, at the (scaled) image size
        return {MOTION_MASK: torch.from_numpy(mask)[..., None]}


class Sc4dgsDatamanager(FullImageDatamanager[Sc4dgsDataset]):
    """:class:`FullImageDatamanager` over :class:`Sc4dgsDataset`."""


@dataclass
class Sc4dgsDatamanagerConfig(FullImageDatamanagerConfig):
    """nerfstudio's full-image datamanager, with each image's motion mask in its batch."""

    _target: Type = field(default_factory=lambda: Sc4dgsDatamanager)
