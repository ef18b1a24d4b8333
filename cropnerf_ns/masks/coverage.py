"""Where the masked views are around the plant, and which views to label (farthest-point sampling).

Frame: the plant is the point nearest (least squares) to every camera's optical axis, the up axis the
normal of the plane that best fits the camera centres, turned towards the cameras (a capture circles
the plant above the ground). Azimuths are angles about that axis through the plant, in degrees.

Views to label are picked by farthest-point sampling on a feature per camera that holds where it is
and where it looks: its centre relative to the plant divided by the median camera distance, and its
unit viewing direction. Both halves are unit-free and of similar size, so views are spread around the
plant, over heights and over what they see, and near-duplicate frames (a paused phone) are never both
picked.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cropnerf_ns.data.cameras import Camera, look_at_point, orbit_up

SURROUND_GAP_DEG = 90.0
"""Masked views "surround the plant" when no azimuth gap between them exceeds this (degrees): a crop
seen by no masked view from within 45 degrees of its side gets its labels from oblique views only."""


@dataclass(frozen=True)
class PlantFrame:
    """The plant's position and up axis in the scene frame (scene units)."""

    centre: np.ndarray
    up: np.ndarray


@dataclass(frozen=True)
class Coverage:
    """How a set of views spreads around the plant."""

    largest_gap_deg: float
    """Largest azimuth interval (degrees) with no view of the set; 360 for fewer than 2 views."""
    gap_between: tuple[int, int]
    """Positions (in the arrays given to :func:`coverage`) of the two views on either side of that gap,
    counter-clockwise about up: from the first to the second."""
    elevation_range_deg: tuple[float, float]
    """Lowest and highest camera elevation above the plant's horizontal plane (degrees)."""


def plant_frame(cameras: Sequence[Camera]) -> PlantFrame | None:
    """The plant frame of a capture, or None when the cameras do not look at a common point."""
    if len(cameras) < 3:
        return None
    c2w = np.stack([c.camera_to_world for c in cameras])
    try:
        centre = look_at_point(c2w)
    except ValueError:
        return None
    return PlantFrame(centre=centre, up=orbit_up(c2w, centre))


def azimuths_and_elevations(cameras: Sequence[Camera], frame: PlantFrame) -> tuple[np.ndarray, np.ndarray]:
    """Each camera's azimuth in [0, 360) and elevation in [-90, 90] about ``frame`` (degrees)."""
    offsets = np.stack([c.center for c in cameras]) - frame.centre
    east = np.cross(frame.up, [1.0, 0.0, 0.0] if abs(frame.up[0]) < 0.9 else [0.0, 1.0, 0.0])
    east /= np.linalg.norm(east)
    north = np.cross(frame.up, east)
    height = offsets @ frame.up
    azimuth = np.degrees(np.arctan2(offsets @ north, offsets @ east)) % 360.0
    elevation = np.degrees(np.arctan2(height, np.linalg.norm(offsets - height[:, None] * frame.up, axis=1)))
    return azimuth, elevation


def coverage(azimuth: np.ndarray, elevation: np.ndarray) -> Coverage:
    """The largest azimuth gap and the elevation range of views with these angles (degrees)."""
    if azimuth.size == 0:
        return Coverage(360.0, (-1, -1), (float("nan"), float("nan")))
    order = np.argsort(azimuth, kind="stable")
    ordered = azimuth[order]
    gaps = np.diff(np.append(ordered, ordered[0] + 360.0))
    widest = int(np.argmax(gaps))
    between = (int(order[widest]), int(order[(widest + 1) % order.size]))
    return Coverage(float(gaps[widest]), between, (float(elevation.min()), float(elevation.max())))


def view_features(cameras: Sequence[Camera], frame: PlantFrame | None) -> np.ndarray:
    """(n, 6) features: centre relative to the plant over the median distance, and viewing direction."""
    centres = np.stack([c.center for c in cameras])
    directions = -np.stack([c.camera_to_world[:3, 2] for c in cameras])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origin = frame.centre if frame is not None else centres.mean(axis=0)
    offsets = centres - origin
    scale = float(np.median(np.linalg.norm(offsets, axis=1))) or 1.0
    return np.hstack([offsets / scale, directions])


def farthest_point_views(features: np.ndarray, count: int, start: Sequence[int] = ()) -> list[int]:
    """Indices of ``count`` rows of ``features`` picked by farthest-point sampling, in pick order.

    Starts from ``start`` (views already chosen, not counted or returned), else from the row farthest
    from the mean. Deterministic: ties go to the lowest index.
    """
    n = features.shape[0]
    count = min(count, n - len(set(start)))
    nearest = np.full(n, np.inf)
    for index in start:
        nearest = np.minimum(nearest, np.linalg.norm(features - features[index], axis=1))
    picked: list[int] = []
    if not start and count > 0:
        first = int(np.argmax(np.linalg.norm(features - features.mean(axis=0), axis=1)))
        picked.append(first)
        nearest = np.linalg.norm(features - features[first], axis=1)
    while len(picked) < count:
        candidate = int(np.argmax(nearest))
        picked.append(candidate)
        nearest = np.minimum(nearest, np.linalg.norm(features - features[candidate], axis=1))
    return picked
