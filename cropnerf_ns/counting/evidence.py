"""Per-view evidence: which raster cells each subcluster covers, with and without occlusion, and under which mask label.

For subcluster ``S_i`` and view ``j`` (areas are cell counts in the view's raster; a region's area counts
the rim cells of the crop's silhouette half, :func:`region_diameters`):

- ``projected``  ``|P_j(S_i)|``: cells covered by ``S_i``'s footprints, occlusion ignored;
- ``visible``    ``|V_j(S_i)|``: cells where ``S_i`` is the nearest surface of the crop and
  environment clouds (a cell belongs to the subcluster owning the nearest crop point, and is
  visible when no environment point is nearer by more than the depth tolerance);
- ``label``      ``lambda_ij``: the mask label with the largest overlap with ``V_j(S_i)`` (0 = none);
- ``label_area`` ``max_l |V_j(S_i) ∩ M_jl|``;
- ``region_area``: the visible crop area (any subcluster) under that mask region;
- ``region_diameter``: the world size of the mask region ``M_j,lambda`` (to spot merged masks).

Visibility ``v = visible / projected``, consistency ``c = label_area / visible`` and
reliability ``r = v c = label_area / projected`` follow (:class:`Evidence`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from cropnerf_ns.counting.config import CountingConfig
from cropnerf_ns.counting.partition import voxel_index
from cropnerf_ns.counting.raster import Grid, cell_order, depth_buffer, in_image, own_cells, project, splat
from cropnerf_ns.data.cameras import Camera

DEPTH_MARGIN = 1e-4
"""Relative slack of the environment culling's depth test (float32 rounding of a block's and its points' depths)."""


@dataclass(frozen=True)
class Clouds:
    """The clouds of one count, in one frame (float32), with their point spacings (same units)."""

    crop: np.ndarray
    """(N, 3) crop points kept in superclusters."""
    subcluster: np.ndarray
    """(N,) global subcluster index of each crop point."""
    num_subclusters: int
    env: np.ndarray
    """(M, 3) environment points."""
    crop_spacing: float
    env_spacing: float
    """Typical spacings (:func:`point_spacing`): raster cell size and depth tolerance."""
    crop_footprint: np.ndarray
    env_footprint: np.ndarray
    """(N,) and (M,) per-point local spacings (:func:`local_spacing`): footprint radii."""
    blocks: Blocks
    """``env`` sorted into blocks (:meth:`Blocks.sort`)."""


@dataclass(frozen=True)
class ViewRaster:
    """One view rasterised: per cell the nearest crop point, its depth and visibility, and the mask.

    Nothing in it depends on how the crop points are grouped: a count rasterises
    each view once and keeps its :class:`ViewCells` for every partition.
    """

    grid: Grid
    owner: np.ndarray
    """(cells,) index into ``clouds.crop`` of the nearest crop point in the cell, -1 where no crop point falls."""
    owner_depth: np.ndarray
    visible: np.ndarray
    """(cells,) bool: the owner is the nearest surface (within the depth tolerance)."""
    labels: np.ndarray
    """(cells,) mask label at the cell centre."""
    point: np.ndarray
    """(n,) indices into ``clouds.crop`` of the crop points inside the view."""
    point_cell: np.ndarray
    """(n,) the cell each of them falls in."""
    focal: float
    cell_size: float
    """World side of a cell at the view's median crop depth."""


def rasterise_view(camera: Camera, mask: np.ndarray, clouds: Clouds, config: CountingConfig) -> ViewRaster | None:
    """Rasterise one view; None when no crop point falls in it.

    ``config`` gives the cell side (``raster_cell`` crop spacings at the median
    crop depth, at most ``max_raster_width`` cells across), the footprint radius
    and the depth tolerance (in spacings).
    Areas count the cells the points fall in; the footprints only fill the
    z-buffers (crop and environment), so that a sampled surface hides what lies
    behind it without inflating any silhouette. ``clouds.subcluster`` is not read.
    """
    uv, depth = project(camera, clouds.crop)
    idx = np.flatnonzero(in_image(camera, uv, depth))
    if len(idx) == 0:
        return None
    uv, depth = np.take(uv, idx, axis=0), depth[idx]
    spacing = clouds.crop_footprint[idx]
    focal = 0.5 * (camera.fx + camera.fy)
    median_depth = float(np.median(depth))
    grid = Grid.for_camera(
        camera,
        max(config.raster_cell * clouds.crop_spacing * focal / median_depth, camera.width / config.max_raster_width),
    )
    tol = config.depth_tolerance * max(clouds.crop_spacing, clouds.env_spacing)
    footprint = config.footprint

    own = own_cells(grid, uv)
    own_z = depth_buffer(grid, own, depth)
    nearest = depth == own_z[own]
    owner = np.full(grid.size, -1, dtype=np.int64)
    owner[own[nearest]] = idx[nearest]

    max_cells = config.max_footprint_cells
    front = surface_depth(grid, own, own_z, nearest, footprint * spacing * focal, focal, max_cells)
    env_z = _environment_depth(camera, grid, clouds, own_z - tol, float(depth.max()) + tol, footprint, max_cells)
    np.minimum(front, env_z, out=front)
    visible = (owner >= 0) & (own_z <= front + tol)
    return ViewRaster(
        grid=grid,
        owner=owner,
        owner_depth=own_z,
        visible=visible,
        labels=grid.sample_mask(mask),
        point=idx,
        point_cell=own,
        focal=focal,
        cell_size=grid.cell * median_depth / focal,
    )


@dataclass(frozen=True)
class ViewCells:
    """What the evidence of any partition needs of one :class:`ViewRaster`, small enough to keep for every view.

    The raster (its z-buffers, environment depth and mask sample) is the costly
    part of a count and does not change between the partitions of the size
    check; only the owners' subclusters do (:func:`subcluster_areas`).
    """

    point: np.ndarray
    """(n,) int32 crop points inside the view (indices into ``clouds.crop``), in the order of their cells."""
    point_cell: np.ndarray
    """(n,) int32 the cell each falls in (ascending)."""
    visible_point: np.ndarray
    """(v,) int32 the crop point owning each visible cell."""
    visible_label: np.ndarray
    """(v,) int64 the mask label of each visible cell."""
    region_diameter: np.ndarray
    """(labels,) world equivalent diameter of the crop under each mask label (:func:`region_diameters`)."""
    cell_size: float
    """World side of a cell at the view's median crop depth."""

    @classmethod
    def of(cls, view: ViewRaster, region_diameter: np.ndarray) -> ViewCells:
        """Keep what :func:`subcluster_areas` reads of ``view`` and its :func:`region_diameters` (the first array)."""
        cells = np.flatnonzero(view.visible)
        order = cell_order(view.point_cell)
        return cls(
            point=view.point[order].astype(np.int32),
            point_cell=view.point_cell[order].astype(np.int32),
            visible_point=view.owner[cells].astype(np.int32),
            visible_label=view.labels[cells].astype(np.int64),
            region_diameter=region_diameter,
            cell_size=view.cell_size,
        )


@dataclass(frozen=True)
class Blocks:
    """An environment cloud sorted into cubic blocks, so a view reads only the blocks that can hide a crop.

    Block ``b`` holds points ``start[b] : start[b] + count[b]`` of the sorted
    cloud; ``centre`` and ``radius`` bound it by a sphere.
    """

    start: np.ndarray
    count: np.ndarray
    centre: np.ndarray
    radius: np.ndarray

    @classmethod
    def sort(cls, points: np.ndarray, side: float) -> tuple[Blocks, np.ndarray]:
        """Blocks of ``side`` over ``points``, and the order that sorts the points by block."""
        if len(points) == 0:
            empty = np.zeros(0, dtype=np.int64)
            return cls(empty, empty, np.zeros((0, 3), np.float32), np.zeros(0, np.float32)), empty
        _, count, block = voxel_index(points, side)
        order = np.argsort(block, kind="stable")
        start = np.r_[0, np.cumsum(count)[:-1]]
        centre = np.stack([np.bincount(block, weights=points[:, k]) for k in range(3)], axis=1) / count[:, None]
        reach = np.linalg.norm(points - centre[block], axis=1)
        radius = np.zeros(len(count))
        np.maximum.at(radius, block, reach)
        return cls(start, count, centre.astype(np.float32), radius.astype(np.float32)), order

    def points_of(self, blocks: np.ndarray) -> np.ndarray:
        """Indices (into the sorted cloud) of the points of ``blocks``."""
        lengths = self.count[blocks]
        if lengths.sum() == 0:
            return np.zeros(0, dtype=np.int64)
        shift = np.repeat(self.start[blocks] - np.r_[0, np.cumsum(lengths)[:-1]], lengths)
        return shift + np.arange(lengths.sum())


def _environment_depth(
    camera: Camera, grid: Grid, clouds: Clouds, relevant: np.ndarray, max_depth: float, footprint: float,
    max_cells: int,
) -> np.ndarray:
    """Z-buffer of the environment cloud over the cells near crop-occupied cells (``inf`` elsewhere).

    ``relevant`` (cells,) is the depth below which an environment surface can hide the crop point of a cell
    (``inf`` where no crop point falls). Only blocks whose screen disk reaches a crop-occupied cell and whose
    nearest point lies in front of the farthest such depth there are projected: every other block's points,
    footprints included, lie behind all they could cover, so culling them changes nothing where it is read.
    """
    reach = int(max_cells) + 1
    bound = np.where(np.isfinite(relevant), relevant, -np.inf).astype(np.float32).reshape(grid.height, grid.width)
    bound = ndimage.maximum_filter(bound, size=2 * reach + 1, mode="constant", cval=-np.inf)
    near_crop = np.isfinite(bound)
    focal = 0.5 * (camera.fx + camera.fy)
    blocks = clouds.blocks
    uvb, zb = project(camera, blocks.centre)
    keep = (zb + blocks.radius > 0) & (zb - blocks.radius < max_depth)
    straddle = keep & (zb - blocks.radius <= 1e-3 * max_depth)
    test = np.flatnonzero(keep & ~straddle)
    nearest_depth = zb[test] - blocks.radius[test]
    pixel_radius = 1.5 * blocks.radius[test] * focal / nearest_depth
    behind = _square_max(bound, uvb[test] / grid.cell, pixel_radius / grid.cell)
    keep[test] = nearest_depth * (1.0 - DEPTH_MARGIN) < behind
    idx = blocks.points_of(np.flatnonzero(keep | straddle))
    uv, depth = project(camera, np.take(clouds.env, idx, axis=0))
    inside = np.flatnonzero(in_image(camera, uv, depth) & (depth < max_depth))
    cells = own_cells(grid, np.take(uv, inside, axis=0))
    hit = near_crop.ravel()[cells]
    cells, inside = cells[hit], inside[hit]
    depth, idx = depth[inside], idx[inside]
    if len(idx) == 0:
        return np.full(grid.size, np.inf, dtype=np.float32)
    zbuf = depth_buffer(grid, cells, depth)
    nearest = depth == zbuf[cells]
    return surface_depth(grid, cells, zbuf, nearest, footprint * clouds.env_footprint[idx] * focal, focal, max_cells)


def _square_max(values: np.ndarray, centre: np.ndarray, radius: np.ndarray, levels: int = 6) -> np.ndarray:
    """The largest of ``values`` (2-D) in the square of half-side ``radius`` (cells) around each ``centre``
    (cells, x/y), clipped to the raster: ``-inf`` where no cell is in it, ``inf`` (unknown) where it is wider
    than ``2**levels`` cells or not finite. A sparse table of window maxima answers each in four lookups."""
    h, w = values.shape
    table = [values]
    for k in range(levels - 1):
        t, step = table[-1], 2**k
        nxt = np.full_like(t, -np.inf)
        nxt[:-step, :-step] = np.maximum(
            np.maximum(t[:-step, :-step], t[step:, :-step]), np.maximum(t[:-step, step:], t[step:, step:])
        )
        table.append(nxt)
    out = np.full(len(centre), np.inf, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        corners = np.stack([np.floor(centre[:, 0] - radius), np.floor(centre[:, 0] + radius) + 1,
                            np.floor(centre[:, 1] - radius), np.floor(centre[:, 1] + radius) + 1])
    finite = np.isfinite(corners).all(axis=0)
    x0, x1 = (np.clip(c[finite], 0, w).astype(np.int64) for c in corners[:2])
    y0, y1 = (np.clip(c[finite], 0, h).astype(np.int64) for c in corners[2:])
    sx, sy = x1 - x0, y1 - y0
    empty = (sx <= 0) | (sy <= 0)
    level = np.floor(np.log2(np.maximum(np.minimum(sx, sy), 1))).astype(np.int64)
    size = 2**level
    ok = ~empty & (level < levels) & (np.maximum(sx, sy) <= 2 * size)
    best = np.full(len(x0), np.inf, dtype=np.float32)
    best[empty] = -np.inf
    for k in np.unique(level[ok]):
        sel = np.flatnonzero(ok & (level == k))
        t, s = table[k], 2**k
        a, b, c, d = y0[sel], y1[sel] - s, x0[sel], x1[sel] - s
        best[sel] = np.maximum(np.maximum(t[a, c], t[a, d]), np.maximum(t[b, c], t[b, d]))
    out[finite] = best
    return out


def surface_depth(
    grid: Grid, cells: np.ndarray, nearest_depth: np.ndarray, nearest: np.ndarray, footprint_px: np.ndarray,
    focal: float, max_cells: int,
) -> np.ndarray:
    """Z-buffer of a sampled surface, footprints filled in (``inf`` = empty).

    ``cells`` is each point's own cell, ``nearest_depth`` the per-cell nearest
    depth, ``nearest`` marks the points that are nearest in their cell and
    ``footprint_px`` is each point's footprint radius times the focal length (at most ``max_cells`` cells
    once projected).
    Each non-empty cell spreads its nearest depth over a disk of
    ``footprint_px / depth`` pixels around the cell centre (the world footprint
    projected at that depth), so that the holes between samples are filled.
    The splat is a cone: its depth grows by one world unit per unit of lateral
    distance (a surface at 45 degrees), so that a point on a steep surface (a
    crop's rim) is not hidden by its own nearer neighbours' footprints.
    """
    radius = np.zeros(grid.size, dtype=np.float32)
    radius[cells[nearest]] = footprint_px[nearest]
    filled = np.flatnonzero(np.isfinite(nearest_depth))
    depth = nearest_depth[filled]
    centres = np.stack([(filled % grid.width + 0.5) * grid.cell, (filled // grid.width + 0.5) * grid.cell], axis=1)
    pt, covered, dist = splat(grid, centres, radius[filled] / (depth * grid.cell), max_cells)
    return depth_buffer(grid, covered, depth[pt] * (1.0 + dist * (grid.cell / focal)))


@dataclass(frozen=True)
class Evidence:
    """Per view (rows) and subcluster (columns), as defined in the module docstring."""

    projected: np.ndarray
    visible: np.ndarray
    label: np.ndarray
    label_area: np.ndarray
    region_area: np.ndarray
    """Visible crop area (all subclusters) under the mask region ``label`` (0 where no label)."""
    region_diameter: np.ndarray
    """World equivalent diameter of the mask region under ``label`` (0 where no label)."""
    cell_size: np.ndarray
    """(views,) world side of a raster cell at the view's median crop depth (0 for a view without crop)."""

    @property
    def visibility(self) -> np.ndarray:
        """``v_ij = |V| / |P|`` (0 where ``P`` is empty)."""
        return _ratio(self.visible, self.projected)

    @property
    def consistency(self) -> np.ndarray:
        """``c_ij = max_l |V ∩ M_l| / |V|`` (0 where ``V`` is empty)."""
        return _ratio(self.label_area, self.visible)

    @property
    def reliability(self) -> np.ndarray:
        """``r_ij = v_ij c_ij = max_l |V ∩ M_l| / |P|``."""
        return _ratio(self.label_area, self.projected)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    out = np.zeros(num.shape, dtype=np.float64)
    np.divide(num, den, out=out, where=den > 0)
    return out


def subcluster_areas(view: ViewCells, subcluster: np.ndarray, num_subclusters: int) -> tuple[np.ndarray, ...]:
    """One view's row of :class:`Evidence` for the partition ``subcluster`` (subcluster of each crop point):
    ``(projected, visible, label, label_area, region_area, region_diameter)``."""
    # distinct (cell, subcluster) pairs; the points are in cell order, so the keys are nearly sorted already
    keys = np.sort(view.point_cell.astype(np.int64) * num_subclusters + subcluster[view.point], kind="stable")
    distinct = keys[np.r_[True, keys[1:] != keys[:-1]]]  # a view holds at least one point (rasterise_view)
    projected = np.bincount(distinct % num_subclusters, minlength=num_subclusters)
    owner = subcluster[view.visible_point].astype(np.int64)
    labels = view.visible_label
    visible = np.bincount(owner, minlength=num_subclusters)
    label = np.zeros(num_subclusters, dtype=np.int64)
    label_area = np.zeros(num_subclusters, dtype=np.int64)
    region = np.zeros(num_subclusters, dtype=np.float64)
    region_area = np.zeros(num_subclusters, dtype=np.int64)
    fg = labels > 0
    if fg.any():
        span = int(labels.max()) + 1
        pairs, counts = np.unique(owner[fg] * span + labels[fg], return_counts=True)
        subs, labs = pairs // span, pairs % span
        order = np.lexsort((-labs, counts, subs))  # by subcluster, then count, ties to the smaller label last
        subs, labs, counts = subs[order], labs[order], counts[order]
        last = np.flatnonzero(np.r_[subs[1:] != subs[:-1], True])
        label[subs[last]] = labs[last]
        label_area[subs[last]] = counts[last]
        region[subs[last]] = np.nan_to_num(view.region_diameter[labs[last]])
        region_area[subs[last]] = np.bincount(labels[fg], minlength=span)[labs[last]]
    return projected, visible, label, label_area, region_area, region


def _cell_coverage(view: ViewRaster) -> np.ndarray:
    """(cells,) the share of each cell that the crop covers: 1 inside the crop's silhouette, 1/2 on its rim.

    A cell holds crop when any crop point falls in it, so the cells along a
    silhouette's edge count whole though the edge crosses them, half of each
    on average: counted whole, they widened the silhouette by about half a
    cell, and cells grow with the point spacing (``raster_cell``), so sparse
    clouds (NeRF exports) read their crops too large. Rim cells are crop cells
    with a 4-neighbour that holds no crop point (cells whose crop is hidden
    still hold it), so the cells around a hole inside a sparse silhouette count
    half too, and those on the image border (regions cut by the border size no
    instance); closing the occupancy first hardly changes the reading
    (``benchmarks/results/counting_parameters.md``).
    """
    occupied = (view.owner >= 0).reshape(view.grid.height, view.grid.width)
    inner = ndimage.binary_erosion(occupied, structure=ndimage.generate_binary_structure(2, 1), border_value=0)
    return np.where((occupied & ~inner).ravel(), 0.5, 1.0)


def region_diameters(view: ViewRaster, boundary_px: float) -> tuple[np.ndarray, np.ndarray]:
    """World equivalent diameter of the crop under each mask label, and that crop's median depth (NaN: none).

    See :func:`mask_regions` for how a region's area and diameter are measured.
    """
    labels = view.labels.astype(np.int64)
    span = int(labels.max(initial=0)) + 1
    lab2d = labels.reshape(view.grid.height, view.grid.width)
    cells = view.visible * _cell_coverage(view)
    explained = np.bincount(labels, weights=cells, minlength=span)
    if span > 1:
        gap, (rows, cols) = ndimage.distance_transform_edt(lab2d == 0, return_indices=True)
        near = (view.visible.reshape(lab2d.shape) & (lab2d == 0) & (gap <= boundary_px / view.grid.cell)).ravel()
        explained += np.bincount(lab2d[rows, cols].ravel()[near], weights=cells[near], minlength=span)
    vis = view.visible & (labels > 0)
    depth = _median_by_group(labels[vis], view.owner_depth[vis], span)
    angular = 2.0 * np.sqrt(explained * view.grid.cell**2 / np.pi) / view.focal
    return angular * depth / np.maximum(1.0 - angular / 2.0, 1e-3), depth


def mask_regions(
    view: ViewRaster, regions: tuple[np.ndarray, np.ndarray], min_coverage: float = 0.3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World equivalent diameter of the crop each mask label of the view holds, and whether it is a clean measure.

    ``regions`` is the view's :func:`region_diameters` (diameters and depths).
    Returns ``(diameter, usable, blocked)``, indexed by label (diameter NaN where
    no crop is seen under a label). A label's area is not its mask area but the visible crop
    cells it explains: those under it, plus the unlabelled visible crop cells
    within ``boundary_px`` pixels of it (given to the nearest label). A dilated
    mask then adds no area beyond the crop, and an eroded one loses none, so a
    segmenter's boundary error of a few pixels does not bias the size, at any
    footprint. Cells on the rim of the crop's silhouette count half
    (:func:`_cell_coverage`), so the area does not grow with the cell, that is
    with the cloud's point spacing. The angular diameter ``a = 2 sqrt(area / pi) / f`` at the
    front-surface depth ``z`` of the crop under the label gives
    ``d = a z / (1 - a / 2)`` (the silhouette lies half a diameter behind the
    front surface). ``usable`` marks labels that do not touch the image border
    (truncated) and have at least ``min_coverage`` of their mask cells on
    visible crop points (the cloud explains the mask); ``blocked`` is the share
    of the cells around each region where more of the instance could hide (an
    occluded crop shows only part of its silhouette).
    """
    labels = view.labels.astype(np.int64)
    span = int(labels.max(initial=0)) + 1
    lab2d = labels.reshape(view.grid.height, view.grid.width)
    area = np.bincount(labels, minlength=span)
    covered = np.bincount(labels, weights=view.visible, minlength=span)
    diameter, depth = regions
    usable = (area > 0) & (covered >= min_coverage * np.maximum(area, 1)) & np.isfinite(diameter)
    usable[0] = False
    usable[np.unique(np.r_[lab2d[0], lab2d[-1], lab2d[:, 0], lab2d[:, -1]])] = False
    crop_depth = np.where(view.owner >= 0, view.owner_depth, np.nan)
    front = np.nan_to_num(depth - 0.5 * diameter, nan=np.inf)
    blocked = _ring_blocked(lab2d, (view.owner >= 0) & ~view.visible, crop_depth, front, span)
    return diameter, usable, blocked


def region_elongation(view: ViewRaster) -> np.ndarray:
    """How much longer each mask label's region of the view is than its equivalent disc, indexed by label.

    The major-axis length ``4 sqrt(l1)`` over the equivalent diameter ``4 (l1 l2)^(1/4)`` of the region's
    cells (``l1 >= l2``: the variances of their image coordinates along the principal axes, each cell counted
    as a unit square), that is ``(l1 / l2)^(1/4)``: 1 for a disc, ``sqrt(a)`` for an ellipse ``a`` times longer
    than wide, whatever its size. The mask's own cells, not the visible crop under them: holes of a NeRF cloud
    do not make a round crop read long. NaN for the background (label 0) and for labels without cells.
    """
    cells = np.flatnonzero(view.labels > 0)
    labels = view.labels[cells].astype(np.int64)
    span = int(labels.max(initial=0)) + 1
    rows, cols = (axis.astype(np.float64) for axis in np.divmod(cells, view.grid.width))
    count = np.bincount(labels, minlength=span).astype(np.float64)
    has = count > 0
    n = np.maximum(count, 1.0)

    def moment(values: np.ndarray) -> np.ndarray:
        return np.bincount(labels, weights=values, minlength=span) / n

    mx, my = moment(cols), moment(rows)
    sxx = moment(cols**2) - mx**2 + 1.0 / 12.0
    syy = moment(rows**2) - my**2 + 1.0 / 12.0
    sxy = moment(rows * cols) - mx * my
    half_trace = 0.5 * (sxx + syy)
    spread = np.sqrt(np.maximum(half_trace**2 - (sxx * syy - sxy**2), 0.0))
    ratio = (half_trace + spread) / np.maximum(half_trace - spread, 1e-12)
    return np.where(has, ratio**0.25, np.nan)


def _ring_blocked(
    labels: np.ndarray, hidden_crop: np.ndarray, crop_depth: np.ndarray, front: np.ndarray, span: int
) -> np.ndarray:
    """Per label, the fraction of the cells just outside its region that may hide more of it.

    A ring cell may hide the instance when it holds a crop point hidden by the
    environment (a leaf in front of the rest of the fruit), or shows another
    mask label over a crop nearer than ``front`` (per label: its crop's depth
    less half its width; a crop beside it, touching, hides nothing) or over no
    crop point at all (depth unknown). Indexed by label.
    """
    hidden = hidden_crop.reshape(labels.shape)
    depth = crop_depth.reshape(labels.shape)
    ring_total = np.zeros(span)
    ring_blocked = np.zeros(span)
    for shift in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        neighbour = np.roll(labels, shift, axis=(0, 1))
        edge = (neighbour > 0) & (neighbour != labels)
        in_front = ~(depth >= front[neighbour])
        blocked = ((labels > 0) & in_front) | hidden
        ring_total += np.bincount(neighbour[edge], minlength=span)
        ring_blocked += np.bincount(neighbour[edge & blocked], minlength=span)
    return np.divide(ring_blocked, ring_total, out=np.zeros(span), where=ring_total > 0)


def _median_by_group(groups: np.ndarray, values: np.ndarray, span: int) -> np.ndarray:
    """Median of ``values`` per integer group id in ``[0, span)`` (NaN for empty groups)."""
    out = np.full(span, np.nan)
    if len(groups) == 0:
        return out
    order = np.lexsort((values, groups))
    g, v = groups[order], values[order]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    ends = np.r_[starts[1:], len(g)]
    mid_lo = v[(starts + ends - 1) // 2]
    mid_hi = v[(starts + ends) // 2]
    out[g[starts]] = 0.5 * (mid_lo + mid_hi)
    return out
