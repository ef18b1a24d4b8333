"""Single-channel label images (0 = background, 1..L instances), at the image's size or an integer factor.

For label masks that only need renaming to the image stems or resizing: the values are kept as they
are. Lossy (JPEG) files are refused, since compression changes label values at every border.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cropnerf_ns.masks.common import MaskImportError, MaskSource, index_by_stem, is_lossy, open_raster, raster_files
from cropnerf_ns.masks.config import MaskImportConfig

_LABEL_MODES = {"L", "I;16", "I;16B", "I;16L", "I", "P", "1"}


def label_sources(folder: Path, config: MaskImportConfig) -> dict[str, MaskSource]:
    """One source per label image in ``folder``, keyed by image stem."""
    files = index_by_stem(raster_files(folder), "label image")
    return {stem: MaskSource(stem, path, _decoder(path)) for stem, path in files.items()}


def _decoder(path: Path):
    def decode(_: tuple[int, int]) -> tuple[np.ndarray, int]:
        img = open_raster(path)
        if is_lossy(img):
            raise MaskImportError(f"{path}: label image is {img.format}, lossy; export labels as PNG")
        if img.mode not in _LABEL_MODES:
            raise MaskImportError(
                f"{path}: label image has mode {img.mode} (colour); import colour-coded masks with --from colour"
            )
        labels = np.asarray(img, dtype=np.int64)
        if labels.min() < 0:
            raise MaskImportError(f"{path}: negative labels; 0 is background, 1..L are instances")
        return labels.astype(np.int32), 0

    return decode
