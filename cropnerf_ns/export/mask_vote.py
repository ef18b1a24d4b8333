"""Crop labels of exported surface points by multi-view mask votes (numpy only).

A surface point of the environment cloud is crop when, among the masked views
that see it, most put it inside a crop mask. Seeing is decided with a z-buffer
of the cloud itself: each point covers a disk of ``footprint`` point spacings
(projected at its depth) in a one-pixel raster of the view, and a point is seen
when no surface is nearer than it by more than ``depth_tolerance`` spacings,
the same visibility rule as the counting module's (:mod:`cropnerf_ns.counting.raster`).

The vote uses the geometry only, so it does not depend on how well the crop
head has learnt; a view whose mask dilates or erodes a crop by a few pixels
moves the boundary's votes, not the majority. Points that fewer than
``min_views`` masked views see keep the crop field's probability only next to
a point the votes call crop (:func:`voted_crop_probability`).

Frames: points and cameras in the scene's ``transforms.json`` frame (scene
units); masks at their view's full resolution.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from cropnerf_ns.counting.partition import local_spacing, point_spacing
from cropnerf_ns.counting.raster import Grid, depth_buffer, in_image, own_cells, project, splat
from cropnerf_ns.data.cameras import Camera


def mask_votes(
    points: np.ndarray,
    cameras: Sequence[Camera],
    masks: Sequence[Callable[[], np.ndarray]],
    footprint: float,
    depth_tolerance: float,
    footprint_cap: float,
    max_footprint_px: int,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(crop, seen)``: for each point (N,), how many masked views see it inside a crop mask, and see it at all.

    ``masks[i]()`` loads view ``i``'s (H, W) labels (0 = background). ``footprint``
    and ``depth_tolerance`` are in point spacings of ``points``; ``footprint_cap`` caps a point's own spacing in
    typical spacings and ``max_footprint_px`` its disk's radius in pixels, as ``CountingConfig.footprint_cap``
    and ``max_footprint_cells`` do in the counting module.
    """
    points = np.asarray(points, dtype=np.float32)
    crop = np.zeros(len(points), dtype=np.int32)
    seen = np.zeros(len(points), dtype=np.int32)
    if len(points) < 2:
        return crop, seen
    spacing = point_spacing(points)
    radius = footprint * local_spacing(points, spacing, footprint_cap)
    tol = depth_tolerance * spacing
    for index, (camera, load) in enumerate(zip(cameras, masks)):
        uv, depth = project(camera, points)
        idx = np.flatnonzero(in_image(camera, uv, depth))
        if len(idx):
            grid = Grid.for_camera(camera, 1.0)
            focal = 0.5 * (camera.fx + camera.fy)
            point, cell, _ = splat(grid, uv[idx], radius[idx] * focal / depth[idx], max_footprint_px)
            zbuf = depth_buffer(grid, cell, depth[idx][point])
            own = own_cells(grid, uv[idx])
            visible = depth[idx] <= zbuf[own] + tol
            labels = grid.sample_mask(load())[own]
            seen[idx[visible]] += 1
            crop[idx[visible & (labels > 0)]] += 1
        if progress is not None:
            progress(index + 1, len(cameras))
    return crop, seen


def voted_crop_probability(
    points: np.ndarray, crop: np.ndarray, seen: np.ndarray, field_probability: np.ndarray, min_views: int,
    support: float, threshold: float,
) -> np.ndarray:
    """Each point's crop share of the masked views that see it; where fewer than ``min_views`` masked views see
    it, its field probability if a point voted crop (share above ``threshold``) lies within ``support`` point
    spacings of it, else 0 (N,).

    The field learns from the masked views only; away from them it takes leaves for crops. Next to a voted crop
    it completes the crop's unseen side, which the votes alone leave out (the bolls then come in pieces;
    ``benchmarks/results/sparse_masks_export.md``).
    """
    share = crop / np.maximum(seen, 1)
    voted = seen >= min_views
    probability = np.where(voted, share, 0.0)
    anchors = np.asarray(points)[voted & (share > threshold)]
    unvoted = np.flatnonzero(~voted & (field_probability > threshold))
    if len(anchors) and len(unvoted):
        reach = support * point_spacing(points)
        distance, _ = cKDTree(anchors).query(np.asarray(points)[unvoted], distance_upper_bound=reach)
        near = unvoted[np.isfinite(distance)]
        probability[near] = field_probability[near]
    return probability


__all__ = ["mask_votes", "voted_crop_probability"]
