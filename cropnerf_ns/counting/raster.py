"""Rasterising point clouds in one view: projection, point footprints and z-buffers.

A view is rasterised on a grid of square cells of ``cell`` full-resolution
pixels (cell ``(i, j)`` covers pixels ``[i c, (i+1) c) x [j c, (j+1) c)``).
Each point covers the cells within its footprint, a disk whose radius is a
world length (a multiple of the cloud's point spacing) projected at the
point's depth, so that a sampled surface covers the raster without holes and
far points cannot show through near surfaces. Instance masks are looked up
at the centre pixel of each cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cropnerf_ns.data.cameras import Camera, distort


@dataclass(frozen=True)
class Grid:
    """The raster of one view: ``cell`` pixels per cell side, ``width`` x ``height`` cells."""

    cell: float
    width: int
    height: int

    @classmethod
    def for_camera(cls, camera: Camera, cell: float) -> Grid:
        cell = max(float(cell), 1.0)
        return cls(cell=cell, width=int(np.ceil(camera.width / cell)), height=int(np.ceil(camera.height / cell)))

    @property
    def size(self) -> int:
        return self.width * self.height

    def sample_mask(self, mask: np.ndarray) -> np.ndarray:
        """The label at each cell's centre pixel, flattened row-major (``height * width``,)."""
        h, w = mask.shape
        rows = np.minimum(((np.arange(self.height) + 0.5) * self.cell).astype(np.int64), h - 1)
        cols = np.minimum(((np.arange(self.width) + 0.5) * self.cell).astype(np.int64), w - 1)
        return mask[np.ix_(rows, cols)].ravel()


def project(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Camera.project` for many points in float32: ``(uv (N, 2) pixels, depth (N,))``.

    Same camera model (OpenGL pose, pinhole intrinsics, OPENCV distortion);
    points behind the camera get ``depth <= 0`` and NaN ``uv``.
    """
    c2w = camera.camera_to_world
    rot = (c2w[:3, :3] @ np.diag([1.0, -1.0, -1.0])).astype(np.float32)
    # coordinates as rows: the same products as ``(points - origin) @ rot``, on contiguous arrays
    cam = rot.T @ (np.ascontiguousarray(points.T) - c2w[:3, 3].astype(np.float32)[:, None])
    depth = cam[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(depth > 0, 1.0 / depth, np.nan).astype(np.float32)
        x = cam[0] * inv
        y = cam[1] * inv
    if camera.is_distorted:
        x, y = distort(x, y, camera.distortion.astype(np.float32))
    uv = np.empty((len(points), 2), dtype=np.float32)
    uv[:, 0] = camera.fx * x + camera.cx
    uv[:, 1] = camera.fy * y + camera.cy
    return uv, depth


def in_image(camera: Camera, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Which projected points (``uv`` (N, 2) pixels, ``depth`` (N,) from :func:`project`) lie in front of the
    camera and inside its image (N,)."""
    return (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)


def own_cells(grid: Grid, uv: np.ndarray) -> np.ndarray:
    """Flat index of the cell each point falls in (``uv`` in full-resolution pixels, inside the image)."""
    col = np.minimum((uv[:, 0] / grid.cell).astype(np.int64), grid.width - 1)
    row = np.minimum((uv[:, 1] / grid.cell).astype(np.int64), grid.height - 1)
    return row * grid.width + col


def splat(
    grid: Grid, uv: np.ndarray, radius_cells: np.ndarray, max_radius_cells: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells covered by each point's footprint: its own cell and every cell whose centre is within its radius.

    ``uv`` are full-resolution pixel coordinates (N, 2) of points in front of
    the camera, ``radius_cells`` their footprint radius in cells (clipped to
    ``max_radius_cells``). Returns ``(point_index, cell_index, distance)``
    for every covered cell inside the raster (flat row-major cell index;
    distance from the point to the cell centre, in cells).
    """
    x = uv[:, 0] / grid.cell
    y = uv[:, 1] / grid.cell
    col = np.floor(x).astype(np.int64)
    row = np.floor(y).astype(np.int64)
    # offsets from the cell centres, exact in float64 (x, y are float32 and col, row their floors)
    off_x = col + 0.5 - x
    off_y = row + 0.5 - y
    base = row * grid.width + col
    radius = np.minimum(radius_cells, max_radius_cells).astype(np.float32)
    reach = np.ceil(radius).astype(np.int64)
    points_out, cells_out, dist_out = [], [], []
    for r in np.unique(reach):
        idx = np.flatnonzero(reach == r)
        offsets = np.arange(-r, r + 1)
        dx, dy = (a.ravel() for a in np.meshgrid(offsets, offsets))
        dist2 = (off_x[idx, None] + dx[None, :]) ** 2 + (off_y[idx, None] + dy[None, :]) ** 2
        near = dist2 <= radius[idx, None] ** 2
        near |= (dx == 0) & (dy == 0)
        edge = np.flatnonzero((col[idx] < r) | (col[idx] + r >= grid.width) | (row[idx] < r) | (row[idx] + r >= grid.height))
        if len(edge):
            c = col[idx[edge], None] + dx[None, :]
            w = row[idx[edge], None] + dy[None, :]
            near[edge] &= (c >= 0) & (c < grid.width) & (w >= 0) & (w < grid.height)
        i, k = np.nonzero(near)
        points_out.append(idx[i])
        cells_out.append(base[idx[i]] + (dy * grid.width + dx)[k])
        dist_out.append(np.sqrt(dist2[i, k]))
    if not points_out:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)
    return np.concatenate(points_out), np.concatenate(cells_out), np.concatenate(dist_out).astype(np.float32)


def depth_buffer(grid: Grid, cells: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Z-buffer: the nearest depth over each cell (``inf`` where nothing falls), flat (``grid.size``,)."""
    zbuf = np.full(grid.size, np.inf, dtype=np.float32)
    np.minimum.at(zbuf, cells, depth.astype(np.float32))
    return zbuf


def cell_order(cells: np.ndarray) -> np.ndarray:
    """``np.argsort(cells, kind="stable")`` for flat cell indices in ``[0, 2**32)``, in two 16-bit radix passes."""
    low = np.argsort((cells & 0xFFFF).astype(np.uint16), kind="stable")
    high = np.argsort((cells[low] >> 16).astype(np.uint16), kind="stable")
    return low[high]
