"""A folder of binary masks, one per instance per view: SAM's automatic mask generator output.

Layout as SAM's ``scripts/amg.py`` writes it: ``SOURCE/<image stem>/<k>.png``, one binary PNG per mask
(its ``metadata.csv`` is not needed). A pixel is in a mask when it exceeds half the file's largest
value. Overlaps are resolved by the package's overlap rule (the smallest mask wins, see
:mod:`cropnerf_ns.masks.common`). The folder must hold crop instances only: SAM's automatic output
segments everything (leaves, soil, the pot), so filter it first (by hand, with a classifier, or use a
prompted model such as Grounded-SAM).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cropnerf_ns.masks.common import (
    MaskImportError,
    MaskSource,
    binary_mask,
    index_by_stem,
    paint_instances,
    raster_files,
)
from cropnerf_ns.masks.config import MaskImportConfig


def sam_sources(folder: Path, config: MaskImportConfig) -> dict[str, MaskSource]:
    """One source per sub-folder of ``folder`` (named by image stem) holding that view's mask files."""
    if not folder.is_dir():
        raise MaskImportError(f"{folder}: not a folder; give the folder with one sub-folder of masks per image")
    views = [p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")]
    if not views and raster_files(folder):
        raise MaskImportError(
            f"{folder}: holds mask files but no per-image sub-folders; put each image's masks in {folder}/<image stem>/"
        )
    return {stem: MaskSource(stem, path, _decoder(path)) for stem, path in index_by_stem(views, "mask folder").items()}


def _decoder(view_folder: Path):
    def decode(image_size: tuple[int, int]) -> tuple[np.ndarray, int]:
        files = sorted(raster_files(view_folder), key=_natural_key)
        masks = [binary_mask(path) for path in files]
        shapes = {m.shape for m in masks}
        if len(shapes) > 1:
            sizes = ", ".join(f"{s[1]}x{s[0]}" for s in sorted(shapes))
            raise MaskImportError(f"{view_folder}: its masks differ in size ({sizes}); export them at one size")
        shape = masks[0].shape if masks else (image_size[1], image_size[0])
        return paint_instances(masks, shape)

    return decode


def _natural_key(path: Path) -> tuple:
    """Sort ``2.png`` before ``10.png``."""
    return (0, int(path.stem), "") if path.stem.isdigit() else (1, 0, path.stem)
