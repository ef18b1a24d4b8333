"""cropnerf+: the instance diameter, estimated from the mask regions and the crop they hold.

Each masked view (up to ``size_views``, evenly spread) is rasterised with the
superclusters; every mask region that the crop cloud explains, that is not cut
by the image border and not hidden by a leaf or a nearer crop is one sample
(:func:`cropnerf_ns.counting.evidence.mask_regions`: its area is the visible
crop it holds, so a dilated or eroded mask boundary does not bias it). With too
few such regions (sparse masks), the rim limit is relaxed step by step, not
dropped at once: partly hidden crops show only part of their silhouette. The
samples are reduced by :func:`robust_diameter`, which neither fragments nor
merged masks move far.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from cropnerf_ns.counting.config import CountingConfig
from cropnerf_ns.counting.evidence import Clouds, mask_regions, rasterise_view
from cropnerf_ns.data.cameras import Camera

MapViews = Callable[[Callable[[int, np.ndarray], object], Sequence[int], str], list]
"""``map_views(work, order, stage)``: ``[work(j, mask_j) for j in order]``, reporting progress as ``stage``."""


def estimate_diameter(
    cameras: Sequence[Camera], clouds: Clouds, config: CountingConfig, map_views: MapViews,
    semantic_only: bool = False,
) -> float:
    """The instance diameter (units of the clouds) from the mask regions of evenly spread views.

    ``clouds.subcluster`` may hold any grouping (the superclusters): only the
    crop's depth and visibility per cell are used. ``semantic_only`` masks
    label connected crop pixels, not instances (:func:`robust_diameter`).
    """
    order = np.unique(np.linspace(0, len(cameras) - 1, min(config.size_views, len(cameras))).round().astype(int))
    limits = np.r_[np.arange(config.size_max_blocked, 1.0, config.size_blocked_step), 1.0]

    def measure(j: int, mask: np.ndarray) -> list[np.ndarray]:
        view = rasterise_view(cameras[j], mask, clouds, config)
        if view is None:
            return [np.zeros(0) for _ in limits]
        diameters, usable, blocked = mask_regions(view, config.boundary_px, config.size_min_coverage)
        usable &= np.isfinite(diameters) & (diameters > 0)
        return [diameters[usable & (blocked <= limit)] for limit in limits]

    measured = map_views(measure, order.tolist(), "instance size")
    pools = [np.concatenate([m[k] for m in measured]) if measured else np.zeros(0) for k in range(len(limits))]
    # the least hidden regions first: relax the rim limit only until there are enough of them
    sizes = next((pool for pool in pools if len(pool) >= config.size_min_samples), pools[-1])
    if len(sizes) == 0:
        return fallback_diameter(clouds)
    return robust_diameter(sizes, semantic_only)


def robust_diameter(sizes: np.ndarray, semantic_only: bool = False) -> float:
    """The typical instance diameter among mask-region diameters ``sizes`` (any length unit; > 0, finite).

    Fragments, partly hidden crops and stray blobs pull the plain median down;
    merged neighbours pull the area-weighted median (weights ``d^2``) up. Their
    geometric mean stays near the single-instance size when either kind of
    error dominates, and equals both when the masks are clean. Semantic-only
    masks (connected components of crop pixels) never split a crop but join
    every touching pair, so there only the plain median is taken.
    """
    sizes = np.sort(np.asarray(sizes, dtype=np.float64))
    if semantic_only:
        return float(np.median(sizes))
    mass = np.cumsum(sizes**2)
    weighted = sizes[min(int(np.searchsorted(mass, 0.5 * mass[-1])), len(sizes) - 1)]
    return float(np.sqrt(np.median(sizes) * weighted))


def fallback_diameter(clouds: Clouds) -> float:
    """With no usable mask region: the median extent of the groups of ``clouds`` (superclusters)."""
    extents = [np.ptp(clouds.crop[clouds.subcluster == g], axis=0).max() for g in range(clouds.num_subclusters)]
    return float(np.median(extents)) if extents else 1.0
