"""Partition of the crop cloud: point spacing, DBSCAN superclusters and k-means subclusters."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from cropnerf_ns.counting.labels import relabel

_SPACING_NEIGHBOURS = 8
_SPACING_SAMPLE = 200_000


def point_spacing(points: np.ndarray, seed: int = 0) -> float:
    """Typical distance between neighbouring points of a surface cloud (same units as ``points``).

    ``sqrt(pi / k) r_k`` with ``r_k`` the median distance to the k-th neighbour
    (k = 8): the side of the area each point stands for on a sampled surface,
    for regular and random samplings alike. Large clouds are subsampled and the
    result rescaled as for a surface (spacing grows as ``1 / sqrt(density)``).
    """
    n = len(points)
    if n < 2:
        return 0.0
    fraction = 1.0
    if n > _SPACING_SAMPLE:
        rng = np.random.default_rng(seed)
        points = points[rng.choice(n, _SPACING_SAMPLE, replace=False)]
        fraction = _SPACING_SAMPLE / n
    k = min(_SPACING_NEIGHBOURS, len(points) - 1)
    query = points[:: max(1, len(points) // 20_000)]
    dist, _ = cKDTree(points).query(query, k=k + 1)
    r_k = float(np.median(dist[:, k]))
    return r_k * np.sqrt(np.pi / k) * np.sqrt(fraction)


def local_spacing(points: np.ndarray, typical: float, cap: float) -> np.ndarray:
    """Per-point spacing (N,) from the number of points around it, at most ``cap * typical``.

    Points are counted in the 3 x 3 x 3 voxels of side ``h = 3 typical`` around
    each point's voxel; a surface crossing that cube has an area of about
    ``10 h^2``, so the spacing is ``h sqrt(10 / n)``. Sparse parts of a cloud (a
    rarely seen wall, a thin leaf) then get larger footprints than dense ones,
    so they still hide what lies behind them.
    """
    n = len(points)
    if n < 2 or typical <= 0:
        return np.full(n, typical, dtype=np.float32)
    side = 3.0 * typical
    cells = np.floor((points - points.min(axis=0)) / side).astype(np.int64) + 1
    span = cells.max(axis=0) + 2
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    uniq, voxel, counts = np.unique(keys, return_inverse=True, return_counts=True)
    around = np.zeros(len(uniq), dtype=np.int64)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                other = uniq + (dx * span[1] + dy) * span[2] + dz
                pos = np.minimum(np.searchsorted(uniq, other), len(uniq) - 1)
                around += np.where(uniq[pos] == other, counts[pos], 0)
    spacing = side * np.sqrt(10.0 / around)
    return np.minimum(spacing, cap * typical).astype(np.float32)[voxel.reshape(-1)]


def voxel_index(points: np.ndarray, side: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Occupied voxels of ``side``: ``(keys (V,) sorted, counts (V,), voxel of each point (N,))``."""
    cells = np.floor((points - points.min(axis=0)) / side).astype(np.int64)
    span = cells.max(axis=0) + 1
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    uniq, voxel, counts = np.unique(keys, return_inverse=True, return_counts=True)
    return uniq, counts, voxel.reshape(-1)


def superclusters(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """DBSCAN labels (N,): 0..n-1 ordered by each cluster's first point, -1 for outliers.

    ``eps`` is in the units of ``points``. Points are first pooled into voxels of
    side ``eps / 4`` (weighted by their count, so ``min_points`` still counts
    points): a dense cloud then costs what its extent costs, not its size.
    """
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    centroids, weights, voxel = _voxel_pool(points, eps / 4.0)
    raw = DBSCAN(eps=eps, min_samples=min_points).fit(centroids, sample_weight=weights).labels_[voxel]
    return relabel(raw)


def _voxel_pool(points: np.ndarray, side: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids (V, 3) and point counts (V,) of the occupied voxels of ``side``, and each point's voxel (N,)."""
    _, counts, voxel = voxel_index(points, side)
    centroids = np.stack([np.bincount(voxel, weights=points[:, k]) for k in range(3)], axis=1)
    return centroids / counts[:, None], counts, voxel


def kmeans_subclusters(points: np.ndarray, k: int, seed: int, resolution: float) -> np.ndarray:
    """k-means labels (N,) of one supercluster into at most ``min(k, N)`` subclusters (k-means++ start, seeded).

    Runs on the points pooled into voxels of side ``resolution`` (weighted by count),
    then gives each point its voxel's cluster.
    """
    k = int(min(k, len(points)))
    if k <= 1:
        return np.zeros(len(points), dtype=np.int64)
    centroids, weights, voxel = _voxel_pool(points, resolution)
    k = min(k, len(weights))
    start = _kmeans_pp(centroids, weights, k, np.random.default_rng(seed))
    return relabel(lloyd(centroids, weights, start)[voxel], first_seen=False)


def voxel_subclusters(points: np.ndarray, side: float, resolution: float) -> np.ndarray:
    """Subclusters of about ``side`` across: k-means started from the occupied voxels' centroids.

    The number of subclusters follows the supercluster's extent rather than a
    fixed K, so a chain of many instances is never capped, and it does not
    depend on the point density. Deterministic (no random start). Like
    :func:`kmeans_subclusters`, runs on points pooled at ``resolution``.
    """
    if len(points) < 2:
        return np.zeros(len(points), dtype=np.int64)
    centroids, weights, voxel = _voxel_pool(points, resolution)
    seeds, _, seed_of = _voxel_pool(centroids, side)
    if len(seeds) <= 1:
        return np.zeros(len(points), dtype=np.int64)
    start = np.zeros((len(seeds), 3))
    np.add.at(start, seed_of, centroids * weights[:, None])
    start /= np.bincount(seed_of, weights=weights)[:, None]
    return relabel(lloyd(centroids, weights, start)[voxel], first_seen=False)


def lloyd(points: np.ndarray, weights: np.ndarray, centroids: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Weighted Lloyd iterations from ``centroids``; returns each point's cluster (an emptied cluster stays empty)."""
    centroids = centroids.copy()
    labels = np.full(len(points), -1, dtype=np.int64)
    for _ in range(iterations):
        _, new = cKDTree(centroids).query(points)
        if np.array_equal(new, labels):
            break
        labels = new
        mass = np.bincount(labels, weights=weights, minlength=len(centroids))
        sums = np.zeros_like(centroids)
        np.add.at(sums, labels, points * weights[:, None])
        filled = mass > 0
        centroids[filled] = sums[filled] / mass[filled, None]
    return labels


def _kmeans_pp(points: np.ndarray, weights: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Weighted k-means++ seeding (Arthur and Vassilvitskii 2007)."""
    first = rng.choice(len(points), p=weights / weights.sum())
    centres = [points[first]]
    dist2 = np.sum((points - centres[0]) ** 2, axis=1)
    for _ in range(1, k):
        mass = dist2 * weights
        total = mass.sum()
        pick = rng.choice(len(points), p=mass / total) if total > 0 else rng.integers(len(points))
        centres.append(points[pick])
        dist2 = np.minimum(dist2, np.sum((points - points[pick]) ** 2, axis=1))
    return np.asarray(centres)
