"""Helpers shared by the mask formats: sources, refusals, reading, resizing and painting instances.

Pixel convention as in :mod:`cropnerf_ns.data.cameras`: pixel ``(u, v)`` covers ``[u, u + 1) x [v, v + 1)``;
polygon vertices are continuous pixel coordinates (COCO's and YOLO's convention), and a pixel belongs to
a polygon when its centre ``(u + 0.5, v + 0.5)`` is inside.

Overlap rule (every format whose instances may overlap: COCO, YOLO, SAM folders): where instances
overlap, the pixel goes to the smallest of them (fewest pixels; ties to the one listed first). A
smaller region overlapping a larger one is usually the part in front or the finer of two segmentations
(SAM's one boll inside its whole cluster), and the larger keeps the rest of its pixels. An instance
left with no pixel disappears.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError
from skimage import draw

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")
"""File suffixes read as raster masks (case-insensitive)."""
MAX_LABEL = 65535
"""Largest label a 16-bit PNG holds."""


class MaskImportError(ValueError):
    """A source cannot be imported; the message is one line naming the file and the fix."""


@dataclass(frozen=True)
class MaskSource:
    """One view's mask in a source format, decoded on demand (a scene's masks do not fit in memory at once)."""

    stem: str
    """The image stem it belongs to."""
    path: Path
    """The file that holds it (for messages and the report)."""
    decode: Callable[[tuple[int, int]], tuple[np.ndarray, int]]
    """Image ``(width, height)`` -> ((h, w) integer labels, 0 = background; pixels claimed by more than one
    instance, resolved by the overlap rule). ``h, w`` may be an integer factor of the image's (see
    :func:`fit_to_image`). Raises :class:`MaskImportError`."""


def source_stem(name: str) -> str:
    """The image stem a mask file name refers to: ``frame_1.png`` and ``frame_1.jpg.png`` give ``frame_1``."""
    stem = Path(name).stem
    while Path(stem).suffix.lower() in IMAGE_SUFFIXES:
        stem = Path(stem).stem
    return stem


def index_by_stem(paths: Iterable[Path], what: str) -> dict[str, Path]:
    """Map each path's :func:`source_stem` to it; refuses two files with one stem."""
    found: dict[str, Path] = {}
    for path in sorted(paths):
        stem = source_stem(path.name)
        if stem in found:
            raise MaskImportError(
                f"{path}: {what} for image stem {stem!r} already given by {found[stem].name}; keep one of them"
            )
        found[stem] = path
    return found


def raster_files(folder: Path) -> list[Path]:
    """The raster image files directly inside ``folder`` (hidden files skipped)."""
    if not folder.is_dir():
        raise MaskImportError(f"{folder}: not a folder; give the folder that holds the masks")
    return [
        p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
    ]


def open_raster(path: Path) -> Image.Image:
    """Open an image file fully decoded; unreadable files are refused naming the file."""
    try:
        with Image.open(path) as img:
            img.load()
            return img
    except (UnidentifiedImageError, OSError) as err:
        raise MaskImportError(f"{path}: cannot be read as an image ({err.__class__.__name__}); re-export it") from None


def is_lossy(img: Image.Image) -> bool:
    """True for JPEG-compressed images (their values carry compression noise)."""
    return img.format in ("JPEG", "MPO", "WEBP") and not getattr(img, "lossless", False)


def binary_mask(path: Path) -> np.ndarray:
    """A binary mask file as a bool array: a pixel is in when it exceeds half the image's largest value.

    Covers 0/1 and 0/255 files, 16-bit files and JPEG noise alike. Colour files are read by luminance;
    with an alpha channel the alpha is the mask.
    """
    img = open_raster(path)
    if img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info):
        values = np.asarray(img.convert("RGBA"))[..., 3]
    elif img.mode == "P" or img.mode.startswith("RGB") or img.mode == "CMYK":
        values = np.asarray(img.convert("L"))
    else:
        values = np.asarray(img)
    values = values.astype(np.float64)
    peak = float(values.max()) if values.size else 0.0
    return values > max(peak / 2.0, 0.5)


def size_factor(mask_size: tuple[int, int], image_size: tuple[int, int], path: Path) -> float:
    """Image side over mask side (``k`` or ``1 / k`` for an integer ``k``), both ``(width, height)``.

    Refused unless the image is ``k`` times the mask on both sides or the mask ``k`` times the image:
    stretching by unequal or fractional factors would shift instance borders.
    """
    (w, h), (width, height) = mask_size, image_size
    if width % w == 0 and height % h == 0 and width // w == height // h:
        return float(width // w)
    if w % width == 0 and h % height == 0 and w // width == h // height:
        return 1.0 / (w // width)
    smaller = [f"{width // k}x{height // k}" for k in range(2, 9) if width % k == 0 and height % k == 0][:3]
    raise MaskImportError(
        f"{path}: mask is {w}x{h} but its image is {width}x{height}, not an integer factor of it on both sides;"
        f" export the mask at {', '.join([f'{width}x{height}', *smaller])}"
    )


def fit_to_image(labels: np.ndarray, image_size: tuple[int, int], path: Path) -> np.ndarray:
    """Resize ``labels`` (h, w) to the image's ``(width, height)`` with nearest-neighbour (see :func:`size_factor`).

    Upsampling by ``k`` makes each label pixel a k x k block; downsampling by ``k`` keeps the pixel at
    each k x k block's centre.
    """
    factor = size_factor((labels.shape[1], labels.shape[0]), image_size, path)
    if factor == 1.0:
        return labels
    if factor > 1.0:
        k = int(factor)
        return np.repeat(np.repeat(labels, k, axis=0), k, axis=1)
    k = int(round(1.0 / factor))
    return labels[k // 2 :: k, k // 2 :: k]


def rasterise_polygons(polygons: Sequence[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Fill polygons (each (n, 2) continuous pixel x, y) into an (h, w) bool array, union of all.

    A pixel is filled when its centre is inside (scikit-image's point-in-polygon test on pixel centres).
    """
    canvas = np.zeros(shape, bool)
    for polygon in polygons:
        points = np.asarray(polygon, np.float64)
        rows, cols = draw.polygon(points[:, 1] - 0.5, points[:, 0] - 0.5, shape=shape)
        canvas[rows, cols] = True
    return canvas


def paint_instances(masks: Sequence[np.ndarray], shape: tuple[int, int]) -> tuple[np.ndarray, int]:
    """Labels 1..L from boolean instance masks by the overlap rule (smallest wins), and the overlap count.

    Returns the (h, w) int32 labels, numbered in source order without gaps, and the number of pixels
    claimed by more than one instance.
    """
    labels = np.zeros(shape, np.int32)
    claims = np.zeros(shape, np.uint16)
    areas = [int(np.count_nonzero(m)) for m in masks]
    # Largest first, so smaller ones are painted over them; stable sort keeps source order for ties.
    order = sorted(range(len(masks)), key=lambda i: (-areas[i], -i))
    for index in order:
        labels[masks[index]] = index + 1
        claims += masks[index]
    return compact_labels(labels), int(np.count_nonzero(claims > 1))


def compact_labels(labels: np.ndarray) -> np.ndarray:
    """Renumber the labels present to 1..L in increasing order (0 stays background)."""
    present = np.unique(labels)
    present = present[present != 0]
    if present.size == 0 or (present[0] == 1 and present[-1] == present.size):
        return labels.astype(np.int32, copy=False)
    lookup = np.zeros(int(present[-1]) + 1, np.int32)
    lookup[present] = np.arange(1, present.size + 1, dtype=np.int32)
    return lookup[labels]


def label_image(labels: np.ndarray, path: Path) -> Image.Image:
    """The PNG image of ``labels``: 8-bit when the labels fit, 16-bit otherwise."""
    top = int(labels.max()) if labels.size else 0
    if top > MAX_LABEL:
        raise MaskImportError(f"{path}: {top} instances in one view exceed 16-bit PNG labels; split the source")
    return Image.fromarray(labels.astype(np.uint8 if top <= 255 else np.uint16))
