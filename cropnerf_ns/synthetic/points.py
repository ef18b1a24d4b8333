"""Ground-truth surface point clouds: uniform samples on meshes, written as PLY with an ``instance`` property."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d

from cropnerf_ns.synthetic.meshes import Mesh


def sample_surface(mesh: Mesh, spacing: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """About one point per ``spacing``^2 of area, uniform on the surface; returns (points, unit normals)."""
    areas = mesh.areas()
    count = int(round(areas.sum() / spacing**2))
    if count == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    tri = mesh.triangles[rng.choice(len(areas), size=count, p=areas / areas.sum())]
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    w = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)
    points = np.einsum("nk,nkj->nj", w, mesh.vertices[tri])
    normals = np.einsum("nk,nkj->nj", w, mesh.normals[tri])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return points, normals


def sample_disk(radius: float, spacing: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Uniform points on the ground disk z = 0 of ``radius`` around the origin, normals +z."""
    count = int(round(np.pi * radius**2 / spacing**2))
    r = radius * np.sqrt(rng.random(count))
    a = rng.uniform(0.0, 2.0 * np.pi, count)
    points = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(count)], axis=1)
    return points, np.tile([0.0, 0.0, 1.0], (count, 1))


def write_points(path: Path, points: np.ndarray, normals: np.ndarray, instance: np.ndarray) -> None:
    """Binary PLY with float positions and normals and an int32 ``instance`` per point (0 = not a crop)."""
    cloud = o3d.t.geometry.PointCloud()
    cloud.point.positions = o3d.core.Tensor(np.asarray(points, np.float32))
    cloud.point.normals = o3d.core.Tensor(np.asarray(normals, np.float32))
    cloud.point.instance = o3d.core.Tensor(np.asarray(instance, np.int32).reshape(-1, 1))
    if not o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"{path}: could not write the point cloud")


def read_points(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a ground-truth PLY: (points (N, 3) float64, instance (N,) int32)."""
    cloud = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in cloud.point or "instance" not in cloud.point:
        raise ValueError(f"{path}: not a ground-truth point cloud (needs positions and an instance property)")
    return cloud.point.positions.numpy().astype(np.float64), cloud.point.instance.numpy().reshape(-1).astype(np.int32)
