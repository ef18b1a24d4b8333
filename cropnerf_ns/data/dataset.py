"""nerfstudio dataset that adds each view's semantic crop mask to its batch."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np
import torch
from PIL import Image

from nerfstudio.data.datasets.base_dataset import InputDataset

UNKNOWN = 255
"""``crop_mask`` value of pixels whose view has no mask: they add no semantic loss."""


def semantic_mask(path: Path, kind: str, size: tuple[int, int]) -> np.ndarray:
    """The (H, W) uint8 crop mask (1 crop, 0 background) of a mask file, resized to ``size`` = (w, h).

    ``kind`` is ``"instance"`` (labels, crop where > 0) or ``"semantic"``
    (FruitNeRF binary masks, any channel; crop where not black). Resizing is
    nearest-neighbour, so labels are never blended.
    """
    with Image.open(path) as img:
        img = img if kind == "instance" else img.convert("L")
        if img.size != tuple(size):
            img = img.resize(size, resample=Image.Resampling.NEAREST)
        return (np.asarray(img) > 0).astype(np.uint8)


class CropDataset(InputDataset):
    """:class:`InputDataset` whose items also hold ``crop_mask``, (H, W, 1) uint8.

    Reads ``crop_masks`` (a mask path or None per image) and
    ``crop_mask_kinds`` from the dataparser outputs' metadata. Views without a
    mask get :data:`UNKNOWN` everywhere, so they train colour and density only.
    """

    def __init__(self, dataparser_outputs, scale_factor: float = 1.0) -> None:
        super().__init__(dataparser_outputs, scale_factor)
        self.crop_masks: Sequence[Optional[Path]] = self.metadata["crop_masks"]
        self.crop_mask_kinds: Sequence[str] = self.metadata["crop_mask_kinds"]

    def get_metadata(self, data: Dict) -> Dict:
        height, width = data["image"].shape[:2]
        index = data["image_idx"]
        path = self.crop_masks[index]
        if path is None:
            mask = np.full((height, width), UNKNOWN, dtype=np.uint8)
        else:
            mask = semantic_mask(path, self.crop_mask_kinds[index], (width, height))
        return {"crop_mask": torch.from_numpy(mask)[..., None]}
