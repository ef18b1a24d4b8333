"""Counting crop instances in a crop point cloud, with an environment cloud, cameras and 2D instance masks.

Pipeline (``method.md`` sections 3 to 5): DBSCAN superclusters of the crop
cloud (outliers dropped); subclusters of each supercluster; per masked view a
raster z-buffer of the environment and crop clouds (made once per count: its
cells' nearest crop points serve every partition) giving each subcluster's
occlusion-free and occlusion-aware areas and its mask label; signed affinity
between the subclusters of a supercluster; a partition of that signed graph;
the count is the number of communities over all superclusters.

The paper variants (``baseline`` ... ``full``) split each supercluster into K
k-means subclusters. ``cropnerf+`` (the default) changes six things, each
scale-free and with no per-crop parameter:

1. *Instance size from the data*: the diameter ``d`` of a crop is estimated
   from the visible crop each unoccluded mask region holds, at the depth of
   that crop, reduced so that neither fragments nor merged masks move it far
   (:mod:`cropnerf_ns.counting.size`). Subclusters
   are about ``subcluster_size * d`` across (k-means started from the occupied
   voxels of that side), so their number follows the supercluster's extent
   instead of a fixed K that caps the count of chained clusters. The
   partition (after steps 2 to 7) then measures ``d`` against the 3D extent
   of the instances it found (an instance held only in part, a cap, by the
   sphere it lies on: :func:`cropnerf_ns.counting.size.cap_diameter`) and
   re-runs with a corrected size when they
   disagree (crops cut in pieces: a median extent above ``1 + size_pieces``
   times ``d``, or the instances holding the fewest points above ``1 +
   size_pieces_weighted``; merged neighbours: isolated crops, the lower
   quartile, below ``d / (1 + size_tolerance)``, and holding points, not
   fragments; :func:`cropnerf_ns.counting.size.corrected_size`, a
   correction that turns back halved, a smaller size no lower than the
   masks' estimate over ``1 + size_tolerance``,
   :func:`cropnerf_ns.counting.size.bounded_landing`). The size they settle on is probed
   at ``size_probe`` times itself where that stays above the same bound, and
   given up when the probe's crops are whole
   (:func:`cropnerf_ns.counting.size.next_partition`). So a size
   wrong by half or twice costs a re-run, not a multiplied count.
2. *Votes by real visibility*: a view votes on a pair only with labels that
   hold a majority of each subcluster's visible area, weighted by both
   reliabilities (``r = v c``); a same-label vote counts less when the mask
   region is larger than one instance (``(trusted_region d / D)^agreement_power``: merged masks), a
   different-label vote counts fully.
3. *Correlation clustering*: greedy additive edge contraction of the signed
   graph (instead of label propagation, which stops in local optima), never
   joining subclusters more than ``max_span`` crop lengths apart (two touching
   round crops are about ``2 d`` across; the length is ``d`` for round crops and
   grows with the elongation of the mask regions for long ones,
   :func:`cropnerf_ns.counting.size.length_factor`).
4. *Mask support*: communities seen mostly off the masks (floaters, leaks onto
   leaves) are dropped; adjacent communities with no evidence against each
   other (a trace below ``min_disagreement`` votes per pair of their
   subclusters is none: with few masked views a crop's halves share only the
   votes of rim cells under a neighbour's mask) are joined while they fit in
   one instance.
5. *Ownership*: a real instance covers, in some view, most of the crop seen
   under its mask region (and a fair share of an instance's area); pieces of
   an instance (a subcluster across a contact, rim points with a neighbour's
   label) never do, and join their most affine neighbour
   (:mod:`cropnerf_ns.counting.refine`).
6. *Shape*: an instance long, elongated and narrow in its middle, as two
   touching crops are and no single crop is, is cut there
   (:mod:`cropnerf_ns.counting.shape`); then, as at the end of step 5, every
   community of the supercluster that owns no mask region (a piece of a cut
   above all) joins its most affine neighbour. The span limit of step 3 moves
   with the size estimate; the shape does not.
7. *Slivers*: an instance holding a small share of the median instance's
   points (``min_instance_points``; floaters and shreds of NeRF clouds, which
   the masks keep) is dropped, before the size check reads the partition.

Last, the kept partition's votes and merge steps are redone on resamples of its masked views (no raster is
made again): each instance's confidence and the interval on the count
(:mod:`cropnerf_ns.counting.confidence`); they change no count.

Every value that can change a count is a field of :class:`CountingConfig`.
"""

from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence, Union

import numpy as np

from cropnerf_ns.counting.confidence import Confidence, assess
from cropnerf_ns.counting.config import CountingConfig
from cropnerf_ns.counting.evidence import (
    Blocks,
    Clouds,
    Evidence,
    ViewCells,
    rasterise_view,
    region_diameters,
    subcluster_areas,
)
from cropnerf_ns.counting.labels import relabel
from cropnerf_ns.counting.merge import signed_affinity
from cropnerf_ns.counting.partition import (
    kmeans_subclusters,
    local_spacing,
    point_spacing,
    superclusters,
    voxel_subclusters,
)
from cropnerf_ns.counting.refine import attach_unowned, drop_sparse_instances, resolve_fragments
from cropnerf_ns.counting.shape import split_elongated
from cropnerf_ns.counting.variants import STRATEGIES
from cropnerf_ns.counting.size import (
    corrected_size,
    estimate_size,
    extent_diameter,
    instance_extents,
    length_factor,
    measured_views,
    next_partition,
    size_regions,
)
from cropnerf_ns.data.cameras import Camera

MaskSource = Union[np.ndarray, Callable[[], np.ndarray]]
"""An (H, W) integer instance mask, or a function that loads it (masks are read one view at a time)."""
Progress = Callable[[str, int, int], None]
"""Called as ``progress(stage, done, total)``."""

VIEW_WORKERS = 2
"""Views rasterised at once (threads; changes the time, never the count)."""
BLOCK_SPACINGS = 16.0
"""Side of the environment blocks culled per view, in crop point spacings (changes the time, never the count)."""


class CountingError(ValueError):
    """The inputs cannot be counted; the message says what is wrong and how to fix it."""


@dataclass(frozen=True)
class InstanceStats:
    """One counted instance, in the frame and units of the input clouds."""

    id: int
    centroid: np.ndarray
    num_points: int
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    diameter: float
    """Equivalent diameter (:func:`cropnerf_ns.counting.size.extent_diameter`): mean of the two largest principal
    extents (5-95 % range / 0.9, exact for a sphere)."""
    confidence: float = 1.0
    """Share of the view resamples in which it survives as one instance (:mod:`cropnerf_ns.counting.confidence`)."""
    views_seen: int = 0
    """Masked views in which some of it is visible."""
    mean_reliability: float = 0.0
    """Mean over those views of its visible share under its mask labels (``r = v c``, 0..1)."""


@dataclass(frozen=True)
class CountingResult:
    """The count, a per-point instance label (-1 = noise) for the input crop cloud, and per-instance stats."""

    count: int
    labels: np.ndarray
    instances: tuple[InstanceStats, ...]
    config: CountingConfig
    num_superclusters: int = 0
    total_subclusters: int = 0
    instance_diameter: float | None = None
    """cropnerf+: the instance diameter the count used (scene units); None for the paper variants."""
    diameter_passes: tuple[float, ...] = ()
    """cropnerf+: the diameter of every partition, in order: the estimate from the masks (or
    ``config.instance_diameter``), then each size the previous partition's instances measured, or a probe at
    ``config.size_probe`` times the size they settled on (:func:`cropnerf_ns.counting.size.next_partition`)."""
    elongation: float | None = None
    """cropnerf+: the elongation of the crop's mask regions (1: round; span limits grow beyond
    ``1 + round_excess``, :func:`cropnerf_ns.counting.size.length_factor`)."""
    warnings: tuple[str, ...] = field(default_factory=tuple)
    count_interval: tuple[int, int] | None = None
    """[lo, hi] holding the true count at :data:`cropnerf_ns.counting.confidence.INTERVAL_LEVEL` (None: empty count)."""
    resampled_counts: tuple[int, ...] = ()
    """The count of every view resample (:mod:`cropnerf_ns.counting.confidence`)."""
    visible_area: np.ndarray | None = None
    """(masked views, instances) raster cells in which each instance is visible (None: empty count)."""


def count_instances(
    crop_points: np.ndarray,
    env_points: np.ndarray,
    cameras: Sequence[Camera],
    masks: Sequence[MaskSource],
    config: CountingConfig = CountingConfig(),
    normalisation_scale: float = 1.0,
    progress: Progress | None = None,
    semantic_only: bool = False,
) -> CountingResult:
    """Count the crop instances of ``crop_points``.

    ``crop_points`` (N, 3) and ``env_points`` (M, 3, the whole scene, crop
    included) are in the cameras' world frame and units; ``cameras[j]`` took
    ``masks[j]`` (0 = background, 1..L = instances of that view only).
    ``normalisation_scale`` is nerfstudio's normalised units per scene unit
    (:func:`cropnerf_ns.data.normalisation.normalisation_scale`; 1 for clouds
    already normalised), applied to ``config.dbscan_eps``. ``semantic_only``:
    the masks label connected crop regions, not instances (binary semantic
    masks split into components, FruitNeRF-style), so touching crops share a
    label: the instance size is then taken from such masks without the
    merge-biased statistic (:func:`cropnerf_ns.counting.size.robust_diameter`).
    """
    crop = check_points(crop_points, "crop cloud")
    env = check_points(env_points, "environment cloud")
    if len(cameras) != len(masks):
        raise CountingError(f"got {len(cameras)} cameras but {len(masks)} masks; give one mask per camera")
    if not len(cameras):
        raise CountingError("no masked view; counting needs instance masks for some views (instances/*.png)")
    if not (np.isfinite(normalisation_scale) and normalisation_scale > 0):
        raise CountingError(f"normalisation_scale must be a positive number, got {normalisation_scale}")
    report = progress or (lambda stage, done, total: None)
    n_input = len(crop)
    if n_input == 0:
        return _empty(n_input, config, "the crop cloud is empty: count 0")

    origin = crop.mean(axis=0)
    cameras = [_shifted(cam, origin) for cam in cameras]
    crop_local = (crop - origin).astype(np.float32)
    env_local = (env - origin).astype(np.float32)

    report("superclusters", 0, 1)
    eps = config.dbscan_eps / normalisation_scale
    min_points = config.dbscan_min_points
    sized = STRATEGIES[config.variant].sized
    if sized:
        min_points = _density_min_points(crop_local, eps, min_points, config)
    super_labels = superclusters(crop_local, eps, min_points)
    report("superclusters", 1, 1)
    kept = np.flatnonzero(super_labels >= 0)
    if len(kept) == 0:
        return _empty(n_input, config, "every crop point is a DBSCAN outlier (no supercluster): count 0")
    points = crop_local[kept]
    groups = super_labels[kept]
    num_super = int(groups.max()) + 1
    crop_spacing = point_spacing(points, config.seed)
    env_spacing = point_spacing(env_local, config.seed) if len(env_local) > 1 else crop_spacing
    env_spacing = env_spacing or crop_spacing
    crop_footprint = local_spacing(points, crop_spacing, config.footprint_cap)
    blocks, order = Blocks.sort(env_local, BLOCK_SPACINGS * crop_spacing)
    env_local = env_local[order]
    env_footprint = local_spacing(env_local, env_spacing, config.footprint_cap)

    clouds = Clouds(
        points, groups, num_super, env_local, crop_spacing, env_spacing, crop_footprint, env_footprint, blocks
    )
    views, measured = _rasterise_views(cameras, masks, clouds, config, semantic_only, report)
    diameter, elongation, floor = None, 1.0, None
    if sized:
        estimate = estimate_size(measured, clouds, config, semantic_only)
        diameter, elongation = config.instance_diameter or estimate.diameter, estimate.elongation
        floor = estimate.diameter / (1.0 + config.size_tolerance)
    passes: list[float] = []
    counts: list[int] = []
    partitions: list[tuple[np.ndarray, int, int]] = []
    keep, probed = 0, None
    for _ in range(config.size_passes if sized else 1):
        partitions.append(_partition(views, clouds, eps, diameter, elongation, config, report))
        if diameter is None:
            break
        passes.append(diameter)
        labels_now = partitions[-1][0]
        counts.append(len(np.unique(labels_now[labels_now >= 0])))
        extents, num_points = instance_extents(points, labels_now, diameter)
        proposed = corrected_size(diameter, extents, config, num_points)
        diameter, keep, probed = next_partition(passes, counts, proposed, probed, config.size_probe, floor)
        if diameter is None:
            break
    point_label, num_super, num_sub, evidenced = partitions[keep]
    diameter = passes[keep] if passes else None
    labels = np.full(n_input, -1, dtype=np.int64)
    labels[kept] = point_label
    labels = relabel(labels)
    report("confidence", 0, 1)
    sure = _confidence(evidenced, labels[kept], config)
    report("confidence", 1, 1)
    instances = _instance_stats(crop, labels, sure)
    notes = () if instances else ("no instance found: count 0",)
    for note in notes:
        warnings.warn(note, stacklevel=2)
    return CountingResult(
        count=len(instances),
        labels=labels,
        instances=instances,
        config=config,
        num_superclusters=num_super,
        total_subclusters=num_sub,
        instance_diameter=diameter,
        diameter_passes=tuple(passes),
        elongation=elongation if sized else None,
        warnings=notes,
        count_interval=sure.interval if instances else None,
        resampled_counts=tuple(int(c) for c in sure.resampled_counts),
        visible_area=sure.visible_area,
    )


@dataclass(frozen=True)
class _Evidenced:
    """What the confidences need of a partition: its subcluster per crop point, its evidence, and the merge
    steps to redo on resampled evidence (instance per crop point, -1 = dropped)."""

    subcluster: np.ndarray
    evidence: Evidence
    repartition: Callable[[Evidence], np.ndarray]


def _confidence(evidenced: _Evidenced, point_instance: np.ndarray, config: CountingConfig) -> Confidence:
    """:func:`cropnerf_ns.counting.confidence.assess` of the kept partition (``point_instance``: final ids)."""
    return assess(
        evidenced.evidence, evidenced.subcluster, point_instance, int(point_instance.max(initial=-1)) + 1,
        evidenced.repartition, config.bootstrap_samples, config.seed, config.survival_jaccard,
        config.interval_width, config.interval_relative,
    )


def _partition(
    views: Sequence[ViewCells | None], clouds: Clouds, eps: float, diameter: float | None, elongation: float,
    config: CountingConfig, report: Progress,
) -> tuple[np.ndarray, int, int, _Evidenced]:
    """Instance per point of ``clouds.crop`` (-1 = dropped), superclusters, subclusters and what the confidences
    need (:class:`_Evidenced`), for one diameter (span limits in :func:`cropnerf_ns.counting.size.length_factor`
    of it and the crop's ``elongation``).

    ``clouds.subcluster`` holds the DBSCAN superclusters; cropnerf+ regroups them
    and cuts subclusters of ``subcluster_size * diameter``, the paper variants
    cut K k-means subclusters per supercluster.
    """
    points, groups, num_super = clouds.crop, clouds.subcluster, clouds.num_subclusters
    sized = STRATEGIES[config.variant].sized
    length = None
    if diameter is not None:
        groups = superclusters(points, max(eps, config.regroup * diameter), 1)
        num_super = int(groups.max()) + 1
        side = config.subcluster_size * diameter
        length = diameter * length_factor(elongation, config)
    else:
        side = None
    sub = _subclusters(points, groups, num_super, config, clouds.crop_spacing, side=side)
    num_sub = int(sub.max()) + 1
    sub_group = np.zeros(num_sub, dtype=np.int64)
    sub_group[sub] = groups
    evidence = _gather_evidence(views, sub, num_sub, report)
    if not evidence.projected.any():
        raise CountingError(
            "the crop cloud projects into none of the masked views; are the clouds in the frame of"
            " transforms.json (scene units, not nerfstudio's normalised frame)?"
        )

    centroids = _subcluster_centroids(points, sub, num_sub)
    members_of = [np.flatnonzero(sub_group == g) for g in range(num_super)]
    dists = [
        np.linalg.norm(centroids[m][:, None] - centroids[m][None], axis=2) if sized else None
        for m in members_of
    ]

    def communities(evidence: Evidence) -> np.ndarray:
        """Instance per crop point (-1 = dropped) from the votes ``evidence`` (rows: views)."""
        community = np.full(num_sub, -1, dtype=np.int64)
        next_id = 0
        for members, dist in zip(members_of, dists):
            local, affinity = _merge(evidence, members, dist, diameter, length, config)
            if sized:
                local = resolve_fragments(local, members, evidence, affinity, dist, diameter, length, config)
                local = split_elongated(local, centroids[members], config.split_span * length, config)
                local = attach_unowned(local, members, evidence, affinity, dist, diameter, length, config)
            next_id = _place(community, members, local, next_id)
        if not sized:
            return community[sub]
        return drop_sparse_instances(community[sub], config.min_instance_points)

    return communities(evidence), num_super, num_sub, _Evidenced(sub, evidence, communities)


def _place(community: np.ndarray, members: np.ndarray, local: np.ndarray, first: int) -> int:
    """Write one supercluster's communities ``local`` (0..m-1, -1 = dropped) into ``community`` at ``members``
    as ids from ``first``; returns the next free id."""
    keep = local >= 0
    community[members[keep]] = local[keep] + first
    return first + int(local.max(initial=-1)) + 1


def check_points(points: np.ndarray, name: str) -> np.ndarray:
    """``points`` as a float64 (N, 3) array; :class:`CountingError` naming ``name`` if not finite 3D points."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise CountingError(f"the {name} must be an (N, 3) array of points, got shape {arr.shape}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise CountingError(
            f"the {name} has {int(bad.sum())} points with NaN or infinite coordinates; remove them before counting"
        )
    return arr


def _density_min_points(points: np.ndarray, eps: float, min_points: int, config: CountingConfig) -> int:
    """``min_points`` lowered for sparse clouds: a surface of spacing ``s`` puts ``pi eps^2 / s^2`` points within
    eps, of which ``min_points_fraction`` are asked for (at least 3, DBSCAN's smallest useful core)."""
    spacing = point_spacing(points, config.seed)
    if spacing <= 0:
        return min_points
    expected = np.pi * eps**2 / spacing**2
    return int(max(3, min(min_points, round(config.min_points_fraction * expected))))


def _shifted(camera: Camera, origin: np.ndarray) -> Camera:
    """The camera in a frame translated by ``-origin`` (keeps float32 projection precise far from 0)."""
    c2w = camera.camera_to_world.copy()
    c2w[:3, 3] -= origin
    return replace(camera, camera_to_world=c2w)


def _load_mask(source: MaskSource, camera: Camera, index: int) -> np.ndarray:
    mask = source() if callable(source) else source
    mask = np.asarray(mask)
    if mask.shape != (camera.height, camera.width):
        raise CountingError(
            f"mask of view {index} is {mask.shape[1] if mask.ndim == 2 else mask.shape}x"
            f"{mask.shape[0] if mask.ndim == 2 else ''} but its camera is {camera.width}x{camera.height};"
            " masks must match the image size"
        )
    if not np.issubdtype(mask.dtype, np.integer):
        raise CountingError(f"mask of view {index} has dtype {mask.dtype}; masks hold integer labels")
    return mask


def _map_views(
    work: Callable[[int, np.ndarray], object],
    masks: Sequence[MaskSource],
    cameras: Sequence[Camera],
    order: Sequence[int],
    stage: str,
    report: Progress,
) -> list:
    """``[work(j, mask_j) for j in order]``, :data:`VIEW_WORKERS` views at a time.

    Each task loads its own mask, so at most one mask per worker is in memory.
    """
    return _threaded(lambda j: work(j, _load_mask(masks[j], cameras[j], j)), order, stage, report)


def _threaded(work: Callable[[int], object], order: Sequence[int], stage: str, report: Progress) -> list:
    """``[work(j) for j in order]`` on :data:`VIEW_WORKERS` threads (numpy releases the GIL in the heavy steps),
    reporting progress as ``stage``."""
    results = []
    with ThreadPoolExecutor(max_workers=VIEW_WORKERS) as pool:
        for done, result in enumerate(pool.map(work, order)):
            results.append(result)
            report(stage, done + 1, len(order))
    return results


def _subclusters(
    points: np.ndarray, groups: np.ndarray, num_super: int, config: CountingConfig, spacing: float,
    side: float | None,
) -> np.ndarray:
    """Global subcluster index per point: K k-means clusters per supercluster, or voxel-seeded of ``side``.

    k-means runs on the points pooled in voxels of two crop spacings (voxel-seeded: a quarter of ``side``).
    """
    sub = np.zeros(len(points), dtype=np.int64)
    order = np.argsort(groups, kind="stable")
    bounds = np.searchsorted(groups[order], np.arange(num_super + 1))
    offset = 0
    for g in range(num_super):
        idx = order[bounds[g] : bounds[g + 1]]
        pts = points[idx].astype(np.float64)
        if side is None:
            local = kmeans_subclusters(pts, config.num_subclusters, config.seed, 2.0 * spacing)
        else:
            local = voxel_subclusters(pts, side, max(2.0 * spacing, side / 4))
        sub[idx] = local + offset
        offset += int(local.max()) + 1
    return sub


def _rasterise_views(
    cameras: Sequence[Camera], masks: Sequence[MaskSource], clouds: Clouds, config: CountingConfig,
    semantic_only: bool, report: Progress,
) -> tuple[list[ViewCells | None], list[list[np.ndarray]]]:
    """Every view rasterised once (None: no crop in it), and cropnerf+'s size samples
    (:func:`cropnerf_ns.counting.size.size_regions`) of the :func:`cropnerf_ns.counting.size.measured_views`
    that hold crop."""
    measure = set(measured_views(len(cameras), config).tolist()) if STRATEGIES[config.variant].sized else set()

    def rasterise(j: int, mask: np.ndarray) -> tuple[ViewCells | None, list[np.ndarray] | None]:
        view = rasterise_view(cameras[j], mask, clouds, config)
        if view is None:
            return None, None
        regions = region_diameters(view, config.boundary_px)
        samples = size_regions(view, regions, config, semantic_only) if j in measure else None
        return ViewCells.of(view, regions[0]), samples

    rasters = _map_views(rasterise, masks, cameras, list(range(len(cameras))), "views", report)
    return [r[0] for r in rasters], [r[1] for r in rasters if r[1] is not None]


def _gather_evidence(
    views: Sequence[ViewCells | None], subcluster: np.ndarray, num_subclusters: int, report: Progress
) -> Evidence:
    """The :class:`Evidence` of the partition ``subcluster`` (subcluster of each crop point) over ``views``."""
    empty = tuple(np.zeros(num_subclusters) for _ in range(6))
    rows = _threaded(
        lambda j: empty if views[j] is None else subcluster_areas(views[j], subcluster, num_subclusters),
        range(len(views)), "evidence", report,
    )
    cells = [0.0 if view is None else view.cell_size for view in views]
    columns = [np.stack([row[k] for row in rows]).astype(np.int32) for k in range(5)]
    return Evidence(
        *columns, region_diameter=np.stack([row[5] for row in rows]).astype(np.float32), cell_size=np.array(cells)
    )


def _subcluster_centroids(points: np.ndarray, sub: np.ndarray, num_sub: int) -> np.ndarray:
    """Centroid (n, 3) of every subcluster."""
    centroids = np.zeros((num_sub, 3))
    np.add.at(centroids, sub, points)
    return centroids / np.bincount(sub, minlength=num_sub)[:, None]


def _merge(
    evidence: Evidence, members: np.ndarray, dist: np.ndarray | None, diameter: float | None,
    length: float | None, config: CountingConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Community per subcluster of one supercluster (``members``: global subcluster indices), and the affinity,
    by the variant's :class:`cropnerf_ns.counting.variants.Strategy` (cropnerf+: ``dist`` between the
    subclusters' centroids, ``diameter`` and ``length`` of a crop, :func:`cropnerf_ns.counting.size.length_factor`)."""
    if len(members) == 1:
        return np.zeros(1, dtype=np.int64), np.zeros((1, 1))
    strategy = STRATEGIES[config.variant]
    weight, agreement = strategy.votes(evidence, members, diameter, config)
    affinity = signed_affinity(weight, evidence.label[:, members], agreement)
    span = config.max_span * length if length is not None else None
    return strategy.partition(affinity, dist, span, config), affinity


def _instance_stats(points: np.ndarray, labels: np.ndarray, sure: Confidence) -> tuple[InstanceStats, ...]:
    stats = []
    for i in range(int(labels.max(initial=-1)) + 1):
        pts = points[labels == i]
        stats.append(
            InstanceStats(
                id=i,
                centroid=pts.mean(axis=0),
                num_points=len(pts),
                bbox_min=pts.min(axis=0),
                bbox_max=pts.max(axis=0),
                diameter=extent_diameter(pts),
                confidence=float(sure.confidence[i]),
                views_seen=int(sure.views_seen[i]),
                mean_reliability=float(sure.mean_reliability[i]),
            )
        )
    return tuple(stats)


def _empty(n: int, config: CountingConfig, note: str) -> CountingResult:
    warnings.warn(note, stacklevel=3)
    return CountingResult(
        count=0, labels=np.full(n, -1, dtype=np.int64), instances=(), config=config, warnings=(note,)
    )
