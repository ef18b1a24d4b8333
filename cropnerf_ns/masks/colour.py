"""Colour-coded instance images (PNG or JPEG): one colour per instance in a view, a background colour.

The palette of each image is found by clustering its *flat* pixels (every 8-neighbour within the colour
tolerance): instance interiors are flat, antialiased rims and JPEG ringing are not, so they can never
become instances of their own. Colours of flat pixels are grouped by mode seeking (the densest colour
first; a colour within the tolerance of a chosen one joins it), and a group with at least
``min_colour_pixels`` flat pixels is an instance. Then every pixel is snapped:

- a flat pixel to the nearest palette colour (the background included);
- any other pixel (rims, ringing, one-pixel gaps) to the closest-coloured of the background and the
  labels of the flat pixels within ``rim_radius``, so a rim blending red into black joins the red
  instance or the background, never a dark-red instance elsewhere in the image; with no flat pixel
  near, to the nearest palette colour.

Pixels of one colour are one instance, connected or not (an instance cut in two by a leaf stays one).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from cropnerf_ns.masks.common import MaskImportError, MaskSource, index_by_stem, is_lossy, open_raster, raster_files
from cropnerf_ns.masks.config import MaskImportConfig

def colour_sources(folder: Path, config: MaskImportConfig) -> dict[str, MaskSource]:
    """One source per colour image in ``folder``, keyed by image stem."""
    files = index_by_stem(raster_files(folder), "colour mask")
    return {stem: MaskSource(stem, path, _decoder(path, config)) for stem, path in files.items()}


def _decoder(path: Path, config: MaskImportConfig):
    def decode(_: tuple[int, int]) -> tuple[np.ndarray, int]:
        img = open_raster(path)
        if img.mode in ("L", "I", "I;16", "I;16B", "I;16L", "1", "F"):
            raise MaskImportError(
                f"{path}: single-channel image, not colour-coded; import label images with --from labels"
            )
        rgb = np.asarray(img.convert("RGB")).copy()
        if img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info):
            rgb[np.asarray(img.convert("RGBA"))[..., 3] < 128] = config.background
        tolerance = config.colour_tolerance
        if tolerance is None:
            tolerance = config.jpeg_tolerance if is_lossy(img) else 0.0
        labels = snap_to_palette(rgb, config.background, tolerance, config.min_colour_pixels, config.rim_radius)
        return labels, 0

    return decode


def snap_to_palette(
    rgb: np.ndarray, background: tuple[int, int, int], tolerance: float, min_pixels: int, rim_radius: int
) -> np.ndarray:
    """Instance labels (h, w) int32 of a colour-coded (h, w, 3) uint8 image; 0 = background.

    ``tolerance`` is an RGB distance (Euclidean, 0-255 per channel); labels follow the palette's order
    (densest colour first).
    """
    image = rgb.astype(np.int32)
    flat = _flat_pixels(image, tolerance)
    colours, inverse, counts = _distinct_colours(image[flat])
    palette = find_palette(colours, counts, np.asarray(background, np.int32), tolerance, min_pixels)
    tree = cKDTree(palette)
    labels = np.full(flat.shape, -1, np.int32)
    distance, nearest = tree.query(colours)  # per distinct colour, then spread to its pixels
    labels[flat] = np.where(distance <= tolerance, nearest, -1)[inverse]
    rows, cols = np.nonzero(labels < 0)
    if rows.size:
        colours = image[rows, cols]
        best = np.linalg.norm(colours - palette[0], axis=1)  # the background is always a candidate
        chosen = np.zeros(rows.size, np.int32)
        seen = np.zeros(rows.size, bool)
        padded = np.pad(labels, rim_radius, constant_values=-1)
        for dy in range(-rim_radius, rim_radius + 1):
            for dx in range(-rim_radius, rim_radius + 1):
                candidate = padded[rows + rim_radius + dy, cols + rim_radius + dx]
                valid = candidate >= 0
                seen |= valid
                dist = np.linalg.norm(colours - palette[np.maximum(candidate, 0)], axis=1)
                better = valid & (dist < best)
                best[better] = dist[better]
                chosen[better] = candidate[better]
        if not np.all(seen):
            chosen[~seen] = tree.query(colours[~seen])[1]
        labels[rows, cols] = chosen
    return labels


def find_palette(
    colours: np.ndarray, counts: np.ndarray, background: np.ndarray, tolerance: float, min_pixels: int
) -> np.ndarray:
    """Palette (1 + L, 3): the background, then one colour per instance among distinct ``colours`` (n, 3).

    Mode seeking on the colour histogram (``counts`` pixels of each colour): a colour's density is the
    number of pixels within ``tolerance / 2`` of it; colours are taken densest first (ties by colour
    value), skipping those within ``tolerance`` of a colour already taken or of the background, while
    their density is at least ``min_pixels``.
    """
    if colours.size == 0:
        return background[None].astype(np.int32)
    points = colours.astype(np.float64)
    unique = (colours[:, 0] << 16) | (colours[:, 1] << 8) | colours[:, 2]
    density = counts.astype(np.float64)
    if tolerance > 0:
        pairs = cKDTree(points).query_pairs(tolerance / 2.0, output_type="ndarray")
        density += np.bincount(pairs[:, 0], weights=counts[pairs[:, 1]], minlength=unique.size)
        density += np.bincount(pairs[:, 1], weights=counts[pairs[:, 0]], minlength=unique.size)
    tree = cKDTree(points)
    suppressed = np.zeros(unique.size, bool)
    suppressed[tree.query_ball_point(background.astype(np.float64), tolerance)] = True
    chosen = [background]
    for index in np.lexsort((unique, -density)):
        if density[index] < min_pixels:
            break
        if not suppressed[index]:
            chosen.append(points[index].astype(np.int32))
            suppressed[tree.query_ball_point(points[index], tolerance)] = True
    return np.array(chosen, np.int32)


def _distinct_colours(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distinct colours (n, 3) int32, index of each pixel's colour, pixels per colour) of (m, 3) pixels."""
    packed = (pixels[:, 0] << 16) | (pixels[:, 1] << 8) | pixels[:, 2]
    unique, inverse, counts = np.unique(packed, return_inverse=True, return_counts=True)
    colours = np.stack([(unique >> 16) & 255, (unique >> 8) & 255, unique & 255], axis=1).astype(np.int32)
    return colours, inverse, counts


def _flat_pixels(image: np.ndarray, tolerance: float) -> np.ndarray:
    """Pixels whose 8 neighbours (edge-replicated) all lie within ``tolerance`` of their colour."""
    h, w, _ = image.shape
    padded = np.pad(image, ((1, 1), (1, 1), (0, 0)), mode="edge")
    flat = np.ones((h + 2, w + 2), bool)
    limit = tolerance**2
    # Closeness is symmetric: compare each pixel with 4 of its neighbours and mark both ends.
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        x0, x1 = max(0, -dx), w + 2 - max(0, dx)
        a = padded[: h + 2 - dy, x0:x1]
        b = padded[dy:, x0 + dx : x1 + dx]
        close = ((a - b) ** 2).sum(axis=-1) <= limit
        flat[: h + 2 - dy, x0:x1] &= close
        flat[dy:, x0 + dx : x1 + dx] &= close
    return flat[1:-1, 1:-1]
