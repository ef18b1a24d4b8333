"""Colour-coded instance images (PNG or JPEG): one colour per instance in a view, a background colour.

The palette of each image is found by clustering its *flat* pixels (every 8-neighbour within the colour
tolerance): instance interiors are flat, antialiased rims and JPEG ringing are not, so they can never
become instances of their own. Colours of flat pixels are grouped by mode seeking (the densest colour
first; a colour within the tolerance of a chosen one joins it), and a group with at least
``min_colour_pixels`` flat pixels is an instance. In lossless files (tolerance 0) an exact colour with
fewer flat pixels is an instance too when it covers ``min_sliver_pixels`` and is not a blend of two
palette colours (slivers of partly hidden crops; an antialiased rim is such a blend). Then every pixel
is snapped:

- a sure pixel (lossless: of an exact palette colour; lossy: flat and within the tolerance of one) to
  that palette colour (the background included);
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

BLEND_TOLERANCE = 2.0
"""RGB distance within which an exact colour counts as a blend of two palette colours: 8-bit rounding of
an antialiased mix is at most 0.5 per channel (0.87 in RGB), doubled for safety."""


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
        labels = snap_to_palette(rgb, tolerance, config)
        return labels, 0

    return decode


def snap_to_palette(rgb: np.ndarray, tolerance: float, config: MaskImportConfig) -> np.ndarray:
    """Instance labels (h, w) int32 of a colour-coded (h, w, 3) uint8 image; 0 = background.

    ``tolerance`` is an RGB distance (Euclidean, 0-255 per channel; 0 for lossless files); labels follow
    the palette's order (densest colour first).
    """
    image = rgb.astype(np.int32)
    h, w, _ = image.shape
    flat = _flat_pixels(image, tolerance)
    colours, inverse, counts = _distinct_colours(image.reshape(-1, 3))
    flat_counts = np.bincount(inverse[flat.ravel()], minlength=len(colours))
    has_flat = flat_counts > 0
    background = np.asarray(config.background, np.int32)
    palette = find_palette(colours[has_flat], flat_counts[has_flat], background, tolerance, config.min_colour_pixels)
    lossless = tolerance == 0
    if lossless:
        palette = _with_slivers(palette, colours, counts, config.min_sliver_pixels)
    tree = cKDTree(palette)
    distance, nearest = tree.query(colours)  # per distinct colour, then spread to its pixels
    # Lossless: a pixel of an exact palette colour is that instance. Lossy: only flat pixels are sure.
    sure = (distance <= tolerance)[inverse] & (True if lossless else flat.ravel())
    labels = np.where(sure, nearest[inverse], -1).astype(np.int32).reshape(h, w)
    rows, cols = np.nonzero(labels < 0)
    if rows.size:
        colours = image[rows, cols]
        best = np.linalg.norm(colours - palette[0], axis=1)  # the background is always a candidate
        chosen = np.zeros(rows.size, np.int32)
        seen = np.zeros(rows.size, bool)
        radius = config.rim_radius
        padded = np.pad(labels, radius, constant_values=-1)
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                candidate = padded[rows + radius + dy, cols + radius + dx]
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


def _with_slivers(palette: np.ndarray, colours: np.ndarray, counts: np.ndarray, min_pixels: int) -> np.ndarray:
    """``palette`` plus each exact colour of at least ``min_pixels`` pixels that is not a blend of two
    palette colours (within :data:`BLEND_TOLERANCE` of the segment between them): small or thin
    instances with too few flat pixels, told apart from antialiased rims."""
    known = {tuple(c) for c in palette.tolist()}
    order = np.argsort(-counts, kind="stable")
    candidates = [i for i in order[counts[order] >= min_pixels] if tuple(colours[i].tolist()) not in known]
    if not candidates:
        return palette
    points = colours[candidates].astype(np.float64)
    start, end = np.triu_indices(len(palette), k=1)
    a = palette[start].astype(np.float64)
    direction = palette[end] - a
    length2 = np.maximum((direction**2).sum(axis=1), 1e-9)
    blend = np.zeros(len(points), bool)
    for first in range(0, len(points), 256):
        chunk = points[first : first + 256, None, :] - a[None]
        t = np.clip((chunk * direction[None]).sum(axis=-1) / length2, 0.0, 1.0)
        gap = np.linalg.norm(chunk - t[..., None] * direction[None], axis=-1)
        blend[first : first + 256] = (gap <= BLEND_TOLERANCE).any(axis=1)
    return np.vstack([palette, colours[np.asarray(candidates)[~blend]]]).astype(np.int32)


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
