"""cropnerf+ steps 4, 5 and 7: after the partition of a supercluster, drop what no mask shows and join the pieces;
after the whole partition, drop the slivers.

Works on one supercluster's communities (``local``, -1 = dropped) with its
subclusters' evidence, signed affinity and the distances between their centroids (``dist``, (n, n));
lengths are in the clouds' units,
with ``diameter`` the estimated instance diameter and ``length`` the crop's length, the unit of the span
limits (:func:`cropnerf_ns.counting.size.length_factor`: ``diameter`` for round crops).
"""

from __future__ import annotations

import numpy as np

from cropnerf_ns.counting.config import CountingConfig
from cropnerf_ns.counting.evidence import Evidence
from cropnerf_ns.counting.labels import relabel


def resolve_fragments(
    local: np.ndarray, members: np.ndarray, evidence: Evidence, affinity: np.ndarray, dist: np.ndarray,
    diameter: float, length: float, config: CountingConfig,
) -> np.ndarray:
    """cropnerf+ step 4: drop communities the masks do not show as crops, join fragments (-1 = dropped).

    Communities seen mostly off the masks are dropped; then adjacent communities
    (subcluster centroids within ``adjacency`` subcluster sides) with no evidence against
    each other (summed affinity at least ``-min_disagreement`` per pair of their
    subclusters) are joined, most affine first, while their union fits in one
    instance (``max_span`` lengths). Communities never seen in any masked view that joined
    nothing are dropped (no mask can count them).
    """
    n_comm = int(local.max()) + 1
    onehot = np.zeros((len(local), n_comm))
    onehot[np.arange(len(local)), local] = 1.0
    visible = onehot.T @ evidence.visible[:, members].sum(axis=0)
    labelled = onehot.T @ evidence.label_area[:, members].sum(axis=0)
    seen = visible > 0
    side = config.subcluster_size * diameter
    alive = ~seen | (labelled >= config.min_support * visible)
    comm_affinity = onehot.T @ affinity @ onehot
    sizes = onehot.sum(axis=0)
    near = _group_reduce(dist, local, np.minimum)
    far = _group_reduce(dist, local, np.maximum)
    reach, fit, floor = config.adjacency * side, config.max_span * length, -config.min_disagreement

    def joinable(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(len(x), len(y)): whether communities ``x[i]`` and ``y[j]`` may join, their own pair aside."""
        ok = alive[x][:, None] & alive[y][None]
        ok &= (near[np.ix_(x, y)] <= reach) & (far[np.ix_(x, y)] <= fit)
        return ok & (comm_affinity[np.ix_(x, y)] >= floor * np.multiply.outer(sizes[x], sizes[y]))

    # score[a, b]: the affinity of a pair that may join, -inf otherwise; a join changes only the rows and
    # columns of the two communities
    every = np.arange(n_comm)
    score = np.where(joinable(every, every) & ~np.eye(n_comm, dtype=bool), comm_affinity, -np.inf)
    while True:
        a, b = np.unravel_index(np.argmax(score), score.shape)
        if score[a, b] == -np.inf:
            break
        a, b = min(a, b), max(a, b)
        local[local == b] = a
        comm_affinity[a] += comm_affinity[b]
        comm_affinity[:, a] += comm_affinity[:, b]
        sizes[a] += sizes[b]
        near[a] = near[:, a] = np.minimum(near[a], near[b])
        far[a] = far[:, a] = np.maximum(far[a], far[b])
        seen[a] |= seen[b]
        alive[b] = False
        score[b] = score[:, b] = -np.inf
        score[a] = np.where(joinable(every[a : a + 1], every)[0], comm_affinity[a], -np.inf)
        score[:, a] = np.where(joinable(every, every[a : a + 1])[:, 0], comm_affinity[:, a], -np.inf)
        score[a, a] = -np.inf
    drop = ~alive | ~seen
    local = relabel(np.where(drop[local], -1, local), first_seen=False)
    return attach_unowned(local, members, evidence, affinity, dist, diameter, length, config)


def _group_reduce(matrix: np.ndarray, group: np.ndarray, ufunc: np.ufunc) -> np.ndarray:
    """``ufunc`` of ``matrix`` over every (group a rows, group b columns) block: (groups, groups)."""
    order = np.argsort(group, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(group[order]) != 0])
    rows = ufunc.reduceat(matrix[order], starts, axis=0)
    return ufunc.reduceat(rows[:, order], starts, axis=1)


def attach_unowned(
    local: np.ndarray, members: np.ndarray, evidence: Evidence, affinity: np.ndarray, dist: np.ndarray,
    diameter: float, length: float, config: CountingConfig,
) -> np.ndarray:
    """Join each community that never owns a mask region to its most affine adjacent community.

    A community owns the mask region under its dominant label in a view when it
    covers at least ``min_ownership`` of the visible crop area there. A real
    instance does so in some view; a piece of an instance (a subcluster across
    a contact, rim points labelled with the neighbour) never does, or only with
    a sliver (less than ``min_seen_area`` of the area of one instance of
    ``diameter``). Smallest first; the union must fit in one instance
    (``max_span`` lengths).
    """
    if local.max(initial=-1) < 1:
        return local
    side = config.subcluster_size * diameter
    ownership = _ownership(local, members, evidence, diameter, config.min_seen_area)
    sizes = np.bincount(local[local >= 0])
    for c in np.argsort(sizes, kind="stable"):
        inside = local == c
        if ownership[c] >= config.min_ownership or not inside.any():
            continue
        others = (local >= 0) & ~inside
        near = others & (dist[inside].min(axis=0) <= config.adjacency * side)
        if not near.any():
            continue
        targets = np.unique(local[near])
        span = [dist[np.ix_(inside, local == t)].max() for t in targets]
        score = [affinity[np.ix_(inside, local == t)].sum() for t in targets]
        fits = [k for k in range(len(targets)) if span[k] <= config.max_span * length]
        if fits:
            best = max(fits, key=lambda k: score[k])
            local[inside] = targets[best]
    return relabel(local, first_seen=False)


def _ownership(
    local: np.ndarray, members: np.ndarray, evidence: Evidence, diameter: float, min_seen_area: float
) -> np.ndarray:
    """Per community, the largest share over views of the visible crop under a mask region that it covers,
    counting only views where it covers at least ``min_seen_area`` of an instance's area."""
    n_comm = int(local.max()) + 1
    label = evidence.label[:, members]
    area = evidence.label_area[:, members]
    total = evidence.region_area[:, members]
    view, node = np.nonzero(label > 0)
    keep = local[node] >= 0
    view, node = view[keep], node[keep]
    share = np.zeros(n_comm)
    if len(view) == 0:
        return share
    span = int(label.max()) + 1
    keys = (view * n_comm + local[node]) * span + label[view, node]
    uniq, inverse = np.unique(keys, return_inverse=True)
    covered = np.bincount(inverse.reshape(-1), weights=area[view, node])
    region = np.zeros(len(uniq))
    region[inverse.reshape(-1)] = total[view, node]
    key_view = uniq // (span * n_comm)
    instance_cells = np.pi / 4 * (diameter / np.maximum(evidence.cell_size[key_view], 1e-12)) ** 2
    ratio = np.where(covered >= min_seen_area * instance_cells, covered / np.maximum(region, 1), 0.0)
    np.maximum.at(share, (uniq // span) % n_comm, ratio)
    return share


def drop_sparse_instances(labels: np.ndarray, min_share: float) -> np.ndarray:
    """Instance per point (``labels``, -1 = none) with every instance holding fewer than ``min_share`` times the
    median instance's points set to -1 (floaters and shreds: a share of a count, so scale-free)."""
    kept = labels >= 0
    if not kept.any():
        return labels
    ids, sizes = np.unique(labels[kept], return_counts=True)
    sparse = ids[sizes < min_share * np.median(sizes)]
    return np.where(np.isin(labels, sparse), -1, labels)
