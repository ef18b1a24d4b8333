"""cropnerf+: the instance diameter, estimated from the mask regions and the crop they hold.

In each of up to ``size_views`` masked views, evenly spread (rasterised once
for the whole count), every mask region that the crop cloud explains, that is not cut
by the image border and not hidden by a leaf or a nearer crop is one sample
(:func:`cropnerf_ns.counting.evidence.mask_regions`: its area is the visible
crop it holds, so a dilated or eroded mask boundary does not bias it). With too
few such regions (sparse masks), the rim limit is relaxed step by step, not
dropped at once: partly hidden crops show only part of their silhouette. The
samples are reduced by :func:`robust_diameter`, which neither fragments nor
merged masks move far. The same regions' elongation (a low quantile: merged
neighbours read long) tells round crops from long ones, whose span limits
grow with their length (:func:`length_factor`).

The partition then checks the size it was cut with against the 3D extent of
the instances it found (:func:`instance_extents`, :func:`corrected_size`), a
cue the masks do not bias: cut with half the true diameter, every crop comes
out in pieces whose extent is well above the size assumed; cut with twice
it, the isolated crops stay whole, well below it, and hold their share of the
points (fragments and partly reconstructed crops of a NeRF cloud read small
too, but hold few points). The count re-runs with the
corrected size (at most ``size_passes`` partitions in all; :func:`next_size`
halves a correction that turns back and refuses one that multiplies the count).
A smaller size goes no lower than the masks say a crop is (:func:`bounded_landing`):
whole crops that a NeRF cloud holds only in part read small too. Such a crop,
or one that a cloud voted by masks keeps only on the sides enough masks saw, is
measured by the sphere it lies on when it is a cap (:func:`cap_diameter`).
Where no crop is isolated (a dense tree under severe masks at twice the size,
every instance a merged group), the extents agree with a size too large; so
the size the partitions settle on is probed at a fraction of itself, and given
up when the probe's crops come out whole instead of in pieces
(:func:`next_partition`).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from cropnerf_ns.counting.config import CountingConfig
from cropnerf_ns.counting.evidence import Clouds, ViewRaster, mask_regions, region_elongation


class SizeEstimate(NamedTuple):
    """What the mask regions say of the crop's size and shape."""

    diameter: float
    """Instance diameter, units of the clouds."""
    elongation: float
    """Elongation of the crop's silhouettes (:func:`cropnerf_ns.counting.evidence.region_elongation`; 1: round)."""


def measured_views(num_views: int, config: CountingConfig) -> np.ndarray:
    """The views the size is measured in: up to ``size_views`` of ``num_views``, evenly spread (sorted indices)."""
    return np.unique(np.linspace(0, num_views - 1, min(config.size_views, num_views)).round().astype(int))


def _blocked_limits(config: CountingConfig) -> np.ndarray:
    """The rim limits (share of a region's surroundings that may hide it), strictest first."""
    return np.r_[np.arange(config.size_max_blocked, 1.0, config.size_blocked_step), 1.0]


def size_regions(
    view: ViewRaster, regions: tuple[np.ndarray, np.ndarray], config: CountingConfig, semantic_only: bool = False
) -> list[np.ndarray]:
    """One view's size samples: per rim limit of ``_blocked_limits``, the ``(diameter, elongation)`` (k, 2) of
    its usable mask regions hidden at most that much (world units).

    ``regions`` is the view's :func:`cropnerf_ns.counting.evidence.region_diameters`.
    """
    limits = _blocked_limits(config)
    diameters, usable, blocked = mask_regions(view, regions, config.size_min_coverage)
    usable &= np.isfinite(diameters) & (diameters > 0)
    elongations = np.ones_like(diameters) if semantic_only else region_elongation(view)
    table = np.c_[diameters, elongations]
    return [table[usable & (blocked <= limit)] for limit in limits]


def estimate_size(
    measured: Sequence[list[np.ndarray]], clouds: Clouds, config: CountingConfig, semantic_only: bool = False
) -> SizeEstimate:
    """The instance diameter and elongation from the :func:`size_regions` of the :func:`measured_views`.

    ``clouds`` (its superclusters in ``clouds.subcluster``) gives the size
    only where no region is usable (:func:`fallback_diameter`).
    ``semantic_only`` masks label connected crop pixels, not instances
    (:func:`robust_diameter`).
    The elongation is the ``elongation_quantile`` of the same regions', 1 (round)
    for semantic-only masks: their regions join touching crops and read long, and
    there the span limit is the only guard between touching crops (on a pear
    tree with semantic-only masks the elongation they read cut pears apart;
    ``benchmarks/results/counting_parameters.md``).
    """
    pools = [
        np.concatenate([m[k] for m in measured]) if measured else np.zeros((0, 2))
        for k in range(len(_blocked_limits(config)))
    ]
    # the least hidden regions first: relax the rim limit only until there are enough of them
    regions = next((pool for pool in pools if len(pool) >= config.size_min_samples), pools[-1])
    if len(regions) == 0:
        return SizeEstimate(fallback_diameter(clouds), 1.0)
    elongation = float(np.quantile(regions[:, 1], config.elongation_quantile))
    return SizeEstimate(robust_diameter(regions[:, 0], semantic_only), elongation)


def length_factor(elongation: float, config: CountingConfig) -> float:
    """A crop's length over its diameter, the unit of the span limits: 1 for a round crop (``elongation`` up to
    ``1 + round_excess``), ``(elongation / (1 + round_excess))^elongation_power`` for a long one."""
    return max(1.0, elongation / (1.0 + config.round_excess)) ** config.elongation_power


def robust_diameter(sizes: np.ndarray, semantic_only: bool = False) -> float:
    """The typical instance diameter among mask-region diameters ``sizes`` (any length unit; > 0, finite).

    Fragments, partly hidden crops and stray blobs pull the plain median down;
    merged neighbours pull the area-weighted median (weights ``d^2``) up. Their
    geometric mean stays near the single-instance size when either kind of
    error dominates, and equals both when the masks are clean. Semantic-only
    masks (connected components of crop pixels) never split a crop but join
    every touching pair, so there only the plain median is taken.
    """
    sizes = np.asarray(sizes, dtype=np.float64)
    if semantic_only:
        return float(np.median(sizes))
    return float(np.sqrt(np.median(sizes) * weighted_quantile(sizes, sizes**2, 0.5)))


def weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """The ``q`` quantile (0 to 1) of ``values`` (n,) when each counts ``weights`` (n,, > 0) times."""
    order = np.argsort(values)
    mass = np.cumsum(weights[order])
    return float(values[order][min(int(np.searchsorted(mass, q * mass[-1])), len(values) - 1)])


def fallback_diameter(clouds: Clouds) -> float:
    """With no usable mask region: the median extent of the groups of ``clouds`` (superclusters)."""
    extents = [np.ptp(clouds.crop[clouds.subcluster == g], axis=0).max() for g in range(clouds.num_subclusters)]
    return float(np.median(extents)) if extents else 1.0


def extent_diameter(points: np.ndarray) -> float:
    """Size of one instance's points (N, 3) whatever its shape: the mean of its two largest principal extents
    (5-95 % range / 0.9, the diameter of a sampled sphere surface); 0 for fewer than 3 points."""
    if len(points) < 3:
        return 0.0
    centred = points - points.mean(axis=0)
    _, _, axes = np.linalg.svd(centred[:: max(1, len(points) // 5000)], full_matrices=False)
    lo, hi = np.percentile(centred @ axes[:2].T, [5, 95], axis=0)
    return float(np.mean(hi - lo) / 0.9)


def cap_diameter(points: np.ndarray, assumed: float) -> float:
    """Size of one instance's points (N, 3) that may hold only part of its crop, for the size check: its
    :func:`extent_diameter` ``w`` when its depth (third principal extent, 5-95 % range / 0.9) is at least
    ``w / 2`` (a hemisphere or more: the rim spans the crop); otherwise the diameter of the sphere fitted to
    its points (least squares), held within ``w`` and ``max(w, assumed)``. A crop held in part (a cloud
    labelled by mask votes keeps the sides that enough masks saw) is a cap narrower than the crop and reads its
    sphere's size instead of the cap's; a whole crop reads ``w`` as before; a flat patch (a leaf's fringe, a
    floater) reads no more than the size ``assumed``. Noise across the surface flattens the fit of a shallow
    cap, so such a cap still reads less than its sphere. 0 for fewer than 4 points."""
    if len(points) < 4:
        return 0.0
    centred = points - points.mean(axis=0)
    sample = centred[:: max(1, len(points) // 5000)]
    _, _, axes = np.linalg.svd(sample, full_matrices=False)
    lo, hi = np.percentile(centred @ axes.T, [5, 95], axis=0)
    extents = (hi - lo) / 0.9
    width = float(np.mean(extents[:2]))
    if extents[2] >= width / 2.0:
        return width
    # |p|^2 = 2 c . p + k for the points p of a sphere of centre c and radius sqrt(k + |c|^2)
    design = np.c_[2.0 * sample, np.ones(len(sample))]
    solution, *_ = np.linalg.lstsq(design, np.einsum("ij,ij->i", sample, sample), rcond=None)
    sphere = 2.0 * np.sqrt(max(solution[3] + solution[:3] @ solution[:3], 0.0))
    return float(np.clip(sphere, width, max(width, assumed)))


def instance_extents(
    points: np.ndarray, labels: np.ndarray, assumed: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`extent_diameter` of every instance that ``labels`` (N,, -1 = none) make of ``points`` (N, 3)
    (:func:`cap_diameter` with ``assumed``, the size the partition was cut with), those with an extent only,
    and the number of points of each."""
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    groups = [idx for idx in np.split(order, bounds) if len(idx) and labels[idx[0]] >= 0]
    measure = extent_diameter if assumed is None else (lambda p: cap_diameter(p, assumed))
    sizes = np.array([measure(points[idx]) for idx in groups])
    counts = np.array([len(idx) for idx in groups])
    return sizes[sizes > 0], counts[sizes > 0]


def corrected_size(
    assumed: float, extents: np.ndarray, config: CountingConfig, counts: np.ndarray | None = None
) -> float | None:
    """The diameter to partition again with, or None when the partition agrees with the ``assumed`` one.

    ``extents`` and ``counts`` are :func:`instance_extents` of the partition cut with
    ``assumed`` (one per instance; ``counts`` their points, all equal if None).

    - Pieces: when the median extent is larger than ``assumed`` by more than a
      factor ``1 + size_pieces``, the instances are pieces of crops held apart
      by the span limit (their extent follows the size assumed, not the
      crop's). A crop is at least as large as its pieces, so their median is
      taken: it never overshoots, and a second correction finishes what the
      first left.
    - Partly cut crops: when the median is under that bar but the
      ``size_landing`` quantile weighted by the instances' points (the extent
      of the instance a crop point lies in) is larger than ``assumed`` by more
      than a factor ``1 + size_pieces_weighted``, even the instances holding
      the fewest crop points are larger than the size: that quantile is taken.
    - Merged crops: a size too large leaves the isolated crops whole and merges
      the touching ones, so its smaller instances are single crops well below
      it: when the ``size_check_quantile`` of the extents is smaller than
      ``assumed`` by more than a factor ``1 + size_tolerance``, the size of the
      smallest instances is taken (the ``size_landing`` quantile). The median
      cannot see that under severe masks, where merged masks inflate the larger
      extents as much as the excess size does; where the lower quartile too
      stays near the bar, :func:`next_partition`'s probe finds the size. The
      extents are read after the cuts of two-crop shapes
      (:mod:`cropnerf_ns.counting.shape`): before them, with a size too large on
      dense trees under severe masks, merged pairs read as one crop of about
      that size (``benchmarks/results/counting_parameters.md``). The small instances must
      also hold points: the weighted ``size_landing`` quantile must be as
      small. Fragments and partly reconstructed crops of a NeRF cloud read
      small but hold few points; a size too large leaves whole crops small.

    Pieces are checked first: their fragments read small too.
    """
    if len(extents) == 0:
        return None
    counts = np.ones(len(extents)) if counts is None else np.asarray(counts, dtype=np.float64)
    median = float(np.median(extents))
    if median > assumed * (1.0 + config.size_pieces):
        return median
    weighted = weighted_quantile(extents, counts, config.size_landing)
    if weighted > assumed * (1.0 + config.size_pieces_weighted):
        return weighted
    bar = assumed / (1.0 + config.size_tolerance)
    if np.quantile(extents, config.size_check_quantile) < bar and weighted < bar:
        return float(np.quantile(extents, config.size_landing))
    return None


def next_size(passes: Sequence[float], counts: Sequence[int], proposed: float | None) -> tuple[float | None, int]:
    """The next partition's diameter (None: stop) and the index in ``passes`` of the partition to keep if no
    other follows.

    ``passes`` are the sizes partitioned so far, in order, ``counts`` their instance counts, and ``proposed``
    is :func:`corrected_size` of the last one. A smaller size that raised the count by more than the square
    of the shrink is refused (the size before it is kept): cut ``k`` times smaller, an instance holds at most
    ``k^2`` crops by area, so more instances are pieces of crops (as when ``max_span`` is too short to hold a
    crop together and pieces read as large as the size). A second landing in a row (down, then down again)
    stops at the size before the first: isolated crops are whole after one landing. A correction that turns
    back from the previous one (up then down, or down then up) is halved in log-size: the size is then
    bracketed (merges land on the smallest instances, which can overshoot).
    """
    last = len(passes) - 1
    if last >= 1:
        before, now = passes[-2], passes[-1]
        if now < before and _multiplied(passes, counts, -2, -1):
            return None, last - 1
        if proposed is not None and proposed < now < before and (last == 1 or passes[-3] >= before):
            return None, last - 1
        if proposed is not None and (proposed - now) * (now - before) < 0:
            return float(np.sqrt(proposed * now)), last
    return proposed, last


def bounded_landing(assumed: float, proposed: float | None, floor: float | None) -> float | None:
    """``proposed`` (:func:`corrected_size` of a partition cut with ``assumed``) with a landing, a smaller size,
    held at ``floor`` (the masks' estimate over ``1 + size_tolerance``; None: no bound), and refused when
    ``assumed`` is at or below it already. Corrections up are not bounded.

    The masks say how large a crop is; the extents may read small for another reason than a size too large:
    whole crops that a NeRF cloud holds only in part. Cut below the masks' size, such crops come apart at the
    span limit, and the count climbs a cliff (``benchmarks/results/nerf_accuracy.md``). A landing from a size
    set too large (by hand, or by a correction up) is held only below the bound: down to it, the masks agree.
    """
    if proposed is None or floor is None or proposed >= assumed:
        return proposed
    return None if floor >= assumed else max(proposed, floor)


def next_partition(
    passes: Sequence[float], counts: Sequence[int], proposed: float | None, probed: int | None, size_probe: float,
    floor: float | None = None,
) -> tuple[float | None, int, int | None]:
    """:func:`next_size` with a probe below the size it stops on: the next diameter (None: stop), the index in
    ``passes`` of the partition to keep if no other follows, and the index of the size probed (None until a
    probe is made; the probe is then the last partition, and the search stops after it). Before the probe, a
    landing is held at ``floor`` (:func:`bounded_landing`); the probe's own check is read as it is.

    When the sizes stop on one and no size at or below ``size_probe`` times it was partitioned yet, it is
    probed there, once, unless that is below ``floor``: from the masks' own size a probe has nothing to find
    that the masks did not measure, and a crop cloud in shreds (a trained model with few masked views) agrees
    with half of it as well, at up to four times the count. Cut smaller than the crops, the probe's instances
    are pieces that read larger than it, or crops cut in two whose halves read smaller: the size probed stands.
    If the probe agrees with its own size (its :func:`corrected_size`, ``proposed``, is None) and the count grew
    by at most the square of the shrink, the size probed was too large and the probe is kept. Twice the true
    size in a dense tree under severe masks leaves no crop isolated: every instance is a merged group that reads
    like one crop of the size assumed, which the extents cannot tell from a right size, but the probe at half of
    it can.
    """
    if probed is not None:
        probe = len(passes) - 1
        return None, probed if proposed is not None or _multiplied(passes, counts, probed, probe) else probe, probed
    diameter, keep = next_size(passes, counts, bounded_landing(passes[-1], proposed, floor))
    probe = size_probe * passes[keep]
    if diameter is None and min(passes) > probe and (floor is None or probe >= floor):
        return probe, keep, keep
    return diameter, keep, None


def _multiplied(passes: Sequence[float], counts: Sequence[int], before: int, now: int) -> bool:
    """Whether shrinking the size from ``passes[before]`` to ``passes[now]`` raised the count by more than the
    square of the shrink: cut ``k`` times smaller, an instance holds at most ``k^2`` crops by area."""
    return counts[now] > counts[before] * (passes[before] / passes[now]) ** 2
