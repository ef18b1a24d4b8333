"""Parameters of the mask import, with their units and the reason for each default."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

Format = Literal["colour", "coco", "yolo", "sam", "fruitnerf", "labels"]
"""Source formats of ``cropnerf-import-masks --from``:

- ``colour``: colour-coded instance images (PNG or JPEG), one per view, one colour per instance;
- ``coco``: a COCO instance-segmentation JSON (polygons and RLE; CVAT, Label Studio, Roboflow, SAM tools);
- ``yolo``: a folder of YOLO segmentation label files ``<stem>.txt`` (normalised polygons);
- ``sam``: SAM's automatic mask generator output, a folder ``<stem>/`` of binary PNGs per view;
- ``fruitnerf``: binary semantic masks (FruitNeRF), instances taken as connected components;
- ``labels``: single-channel label images (any integer factor of the image size, any name by stem).
"""

FORMATS: tuple[str, ...] = get_args(Format)

SEMANTIC_ONLY_FORMATS = frozenset({"fruitnerf"})
"""Formats whose instances are connected components of a binary mask: touching crops may share a label."""


@dataclass(frozen=True)
class MaskImportConfig:
    """How sources become instance masks (pixels of the source mask unless stated)."""

    categories: tuple[str, ...] = ()
    """COCO: keep only annotations of these categories, each a name or a numeric id; empty keeps all."""
    classes: tuple[str, ...] = ()
    """YOLO: keep only these classes, each an id or a name (names from ``data.yaml`` or ``classes.txt``
    in the label folder or up to two folders above it); empty keeps all."""
    background: tuple[int, int, int] = (0, 0, 0)
    """Colour images: RGB of the background (0-255). Fully transparent pixels are background too."""
    colour_tolerance: float | None = None
    """Colour images: RGB distance (0-255 per channel, Euclidean) within which two pixels are one colour.
    None: 0 for lossless files (exact colours) and ``jpeg_tolerance`` for JPEG."""
    jpeg_tolerance: float = 40.0
    """Default ``colour_tolerance`` for JPEG: above JPEG's noise on flat areas at quality 75 and up (a few
    units per channel) and well below the distance between distinguishable instance colours."""
    min_colour_pixels: int = 4
    """Colour images: flat pixels (all 8 neighbours within the tolerance) a colour needs to be an instance;
    antialiased rims and JPEG ringing are never flat, so they cannot become instances."""
    min_sliver_pixels: int = 3
    """Lossless colour images: an exact colour with too few flat pixels is still an instance when it covers
    this many pixels and is not a blend of two instance colours (slivers of partly hidden crops)."""
    rim_radius: int = 2
    """Colour images: a pixel that is not flat joins the closest-coloured instance (or the background)
    found among the flat pixels within this many pixels; rims are 1-2 pixels wide."""
    min_component_pixels: int = 10
    """FruitNeRF masks: connected components smaller than this are dropped as specks (labelling or
    compression noise; a crop this small in a view carries no counting evidence)."""
    keep_empty: bool = False
    """Import views whose source has no instance as all-background masks. Off by default: labelling
    tools list unlabelled images with no annotation, and an empty mask would teach "no crop here"."""

    def __post_init__(self) -> None:
        if len(self.background) != 3 or not all(0 <= int(c) <= 255 for c in self.background):
            raise ValueError(f"background must be three values in 0..255, got {self.background}")
        for name in ("colour_tolerance", "jpeg_tolerance"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        for name in ("min_colour_pixels", "min_sliver_pixels", "min_component_pixels"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.rim_radius < 1:
            raise ValueError(f"rim_radius must be >= 1, got {self.rim_radius}")
