"""cropnerf+ step 6: cut instances shaped as two crops side by side.

The span limit (``max_span``) is the partition's only guard against joining
two touching crops whose masks merged, and it is a multiple of the estimated
diameter: with a size 1.4 times too large a touching pair fits under it, and
under severe masks (merged in most views) the pair is counted once. The shape
of an instance does not move with that estimate. On the subcluster centroids
of each true crop, and of each touching pair, of independent renders
(``benchmarks/results/counting_parameters.md``):

- single crops, round or pear-shaped, are less elongated (:func:`elongation`)
  than touching pairs;
- a pair is narrower where its crops meet than at their middles, a single crop
  is widest in its middle (:func:`waist`).

An instance that is long (its centroids span more than ``split_span``
diameters), elongated (``max_elongation``) and narrow at its 2-means cut along
the long axis (``max_waist``) is cut there, and each part is checked again.
The size check reads the partition before these cuts
(:mod:`cropnerf_ns.counting.pipeline`): on NeRF clouds, whose single crops'
extents spread wide, the cut partition read a size a little too large as far
too large and landed well below the truth. Lengths are in the clouds' units.
"""

from __future__ import annotations

import numpy as np

from cropnerf_ns.counting.config import CountingConfig
from cropnerf_ns.counting.labels import relabel


def elongation(positions: np.ndarray) -> float:
    """How much longer than wide a set of points (n, 3) is: sqrt of the ratio of its two largest principal
    variances (1 for a ball or a disc; inf for fewer than 3 points or a line)."""
    if len(positions) < 3:
        return float("inf")
    variances = np.sort(np.linalg.eigvalsh(np.cov(positions.T)))[::-1]
    return float(np.sqrt(variances[0] / variances[1])) if variances[1] > 0 else float("inf")


def split_elongated(local: np.ndarray, centroids: np.ndarray, min_span: float, config: CountingConfig) -> np.ndarray:
    """Communities (``local``, -1 = dropped) with every long, elongated one cut in two, until none is.

    ``centroids`` (n, 3) are the subclusters' centroids; a community is cut when
    its centroids span more than ``min_span`` (clouds' units), their
    :func:`elongation` exceeds ``config.max_elongation`` and their
    :func:`waist` at the cut is below ``config.max_waist``. Returns labels
    ``0..m-1`` with -1 kept.
    """
    local = local.copy()
    queue = [int(c) for c in np.unique(local) if c >= 0]
    next_id = int(local.max(initial=-1)) + 1
    while queue:
        community = queue.pop()
        members = np.flatnonzero(local == community)
        part = _long_cut(centroids[members], min_span, config)
        if part is None:
            continue
        local[members[part]] = next_id
        queue += [community, next_id]
        next_id += 1
    return relabel(local, first_seen=False)


def _long_cut(positions: np.ndarray, min_span: float, config: CountingConfig) -> np.ndarray | None:
    """The members beyond the cut (bool, n), or None when the community stays whole.

    The cut is 2-means of the centroids' positions along the long axis; it is
    kept only where the community is narrower than at its halves' middles
    (:func:`waist` below ``max_waist``).
    """
    if len(positions) < 4:
        return None
    span = np.linalg.norm(positions[:, None] - positions[None], axis=2).max()
    if span <= min_span or elongation(positions) <= config.max_elongation:
        return None
    centred = positions - positions.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    t = centred @ axis
    side = _two_means(t)
    if side is None:
        return None
    radius = np.linalg.norm(centred - np.outer(t, axis), axis=1)
    return side if waist(t, radius, side, config.waist_band) < config.max_waist else None


def _two_means(t: np.ndarray, iterations: int = 30) -> np.ndarray | None:
    """2-means of positions ``t`` (n,) on a line, started from the midpoint of their range: the upper group
    (bool, n), or None when a group would hold fewer than two."""
    side = t > 0.5 * (t.min() + t.max())
    for _ in range(iterations):
        if side.sum() < 2 or (~side).sum() < 2:
            return None
        new = t > 0.5 * (t[side].mean() + t[~side].mean())
        if np.array_equal(new, side):
            break
        side = new
    return side if side.sum() >= 2 and (~side).sum() >= 2 else None


def waist(t: np.ndarray, radius: np.ndarray, side: np.ndarray, band: float) -> float:
    """How narrow a set of points is at a cut across its long axis, against the middles of its two halves.

    ``t`` (n,) are the positions along the axis, ``radius`` (n,) the distances
    from it, ``side`` (bool, n) the points beyond the cut. The cut is taken
    halfway between the two halves' mean positions; each slice reaches ``band``
    times the length to either side of its centre (the cut, and each half's
    mean). The ratio of the mean radius in the slice at the cut to that in the
    slices at the halves' middles: two touching crops meet at a point (below
    1), one crop is widest in its middle (above 1). 0 when no point lies near
    the cut (a gap); inf when none lies near the middles.
    """
    half = band * (t.max() - t.min())
    lo, hi = t[~side].mean(), t[side].mean()
    at_cut = np.abs(t - 0.5 * (lo + hi)) < half
    at_middles = (np.abs(t - lo) < half) | (np.abs(t - hi) < half)
    if not at_cut.any():
        return 0.0
    if not at_middles.any() or radius[at_middles].mean() <= 0:
        return float("inf")
    return float(radius[at_cut].mean() / radius[at_middles].mean())
