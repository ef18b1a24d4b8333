"""Binary semantic masks (FruitNeRF): instances are the connected components of the crop pixels.

A pixel is crop when it exceeds half the file's largest value (0/1, 0/255 and JPEG files alike).
Components are 8-connected; those under ``min_component_pixels`` are dropped as specks. Touching
crops form one component and so share a label: a scene imported from this format is marked
semantic-only (see :mod:`cropnerf_ns.data.scene`), and its labels say "one or more crops".
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cropnerf_ns.masks.common import MaskSource, binary_mask, compact_labels, index_by_stem, raster_files
from cropnerf_ns.masks.config import MaskImportConfig


def semantic_sources(folder: Path, config: MaskImportConfig) -> dict[str, MaskSource]:
    """One source per binary mask file in ``folder``, keyed by image stem."""
    files = index_by_stem(raster_files(folder), "semantic mask")
    return {stem: MaskSource(stem, path, _decoder(path, config.min_component_pixels)) for stem, path in files.items()}


def connected_instances(crop: np.ndarray, min_pixels: int) -> np.ndarray:
    """Labels 1..L of the 8-connected components of the bool mask ``crop`` with at least ``min_pixels``."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(crop.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_pixels)
    small = small[small != 0]
    if small.size:
        labels[np.isin(labels, small)] = 0
    return compact_labels(labels)


def _decoder(path: Path, min_pixels: int):
    def decode(_: tuple[int, int]) -> tuple[np.ndarray, int]:
        return connected_instances(binary_mask(path), min_pixels), 0

    return decode
