"""Triangle-mesh primitives of the procedural plant: a UV sphere, tubes, leaves, rotations (numpy only, metres)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CROP_DIAMETERS: dict[str, tuple[float, float]] = {
    "cotton": (0.03, 0.06),
    "apple": (0.06, 0.09),
    "pear": (0.06, 0.10),
    "generic": (0.04, 0.07),
}
"""Range of equivalent-sphere diameters per crop kind, metres."""


@dataclass
class Mesh:
    """Vertices (V, 3) in metres, triangles (T, 3) indexing them, unit vertex normals (V, 3)."""

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray

    @classmethod
    def from_triangles(cls, vertices: np.ndarray, triangles: np.ndarray) -> Mesh:
        """A mesh whose vertex normals are the area-weighted mean of its face normals."""
        vertices = np.asarray(vertices, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.int64)
        a, b, c = (vertices[triangles[:, i]] for i in range(3))
        face = np.cross(b - a, c - a)
        normals = np.zeros_like(vertices)
        for i in range(3):
            np.add.at(normals, triangles[:, i], face)
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.where(length > 0, normals / np.maximum(length, 1e-12), [0.0, 0.0, 1.0])
        return cls(vertices, triangles, normals)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> Mesh:
        """The mesh rotated by ``rotation`` (3, 3) then moved by ``translation`` (3,)."""
        return Mesh(self.vertices @ rotation.T + translation, self.triangles.copy(), self.normals @ rotation.T)

    def volume_and_centroid(self) -> tuple[float, np.ndarray]:
        """Enclosed volume (m^3) and its centroid of a closed, outward-oriented mesh."""
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        signed = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
        volume = float(signed.sum())
        centroid = ((a + b + c) / 4.0 * signed[:, None]).sum(axis=0) / volume
        return volume, centroid

    def areas(self) -> np.ndarray:
        """Area of each triangle, m^2."""
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def uv_sphere(rings: int, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-sphere vertices and outward triangles; returns ``(vertices, triangles)``."""
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    body = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    vertices = np.vstack([[0.0, 0.0, 1.0], body, [0.0, 0.0, -1.0]])
    south = len(vertices) - 1
    tris = []
    for j in range(segments):
        k = (j + 1) % segments
        tris.append([0, 1 + j, 1 + k])
        last = 1 + (rings - 2) * segments
        tris.append([south, last + k, last + j])
    for i in range(rings - 2):
        for j in range(segments):
            k = (j + 1) % segments
            a, b = 1 + i * segments + j, 1 + i * segments + k
            c, d = a + segments, b + segments
            tris += [[a, c, d], [a, d, b]]
    return vertices, np.array(tris, dtype=np.int64)


def tube(points: np.ndarray, radii: np.ndarray, sides: int = 8) -> Mesh:
    """A tube along the polyline ``points`` (K, 3) with radius ``radii`` (K,) at each point, end capped."""
    points = np.asarray(points, dtype=np.float64)
    tangents = np.gradient(points, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    helper = np.array([1.0, 0.0, 0.0]) if abs(tangents[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    normal = np.cross(tangents[0], helper)
    normal /= np.linalg.norm(normal)
    angles = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    rings = []
    for point, tangent, radius in zip(points, tangents, radii):
        normal = normal - tangent * (normal @ tangent)  # parallel transport of the ring frame
        normal /= np.linalg.norm(normal)
        binormal = np.cross(tangent, normal)
        rings.append(point + radius * (np.cos(angles)[:, None] * normal + np.sin(angles)[:, None] * binormal))
    vertices = np.vstack(rings + [points[:1], points[-1:]])
    k = len(points)
    tris = []
    for i in range(k - 1):
        for j in range(sides):
            a, b = i * sides + j, i * sides + (j + 1) % sides
            tris += [[a, b, b + sides], [a, b + sides, a + sides]]
    start, end = k * sides, k * sides + 1
    for j in range(sides):
        tris.append([start, (j + 1) % sides, j])
        tris.append([end, (k - 1) * sides + j, (k - 1) * sides + (j + 1) % sides])
    return Mesh.from_triangles(vertices, np.array(tris, dtype=np.int64))


def leaf_mesh(length: float, width: float, rng: np.random.Generator) -> Mesh:
    """An ovate, slightly cupped and arched leaf blade; the midrib runs along +x from the origin, normal ~ +z."""
    s = np.linspace(0.0, 1.0, 9)
    w = np.linspace(-1.0, 1.0, 5)
    ss, ww = np.meshgrid(s, w, indexing="ij")
    half_width = 0.5 * width * np.sin(np.pi * ss) ** 0.8 * (1.0 - 0.35 * ss)
    cup = rng.uniform(0.1, 0.3) * width
    arch = rng.uniform(-0.25, 0.1) * length
    xs = ss * length
    ys = ww * half_width
    zs = cup * ww**2 * np.sin(np.pi * ss) + arch * ss**2
    vertices = np.stack([xs, ys, zs], axis=-1).reshape(-1, 3)
    rows, cols = ss.shape
    tris = []
    for i in range(rows - 1):
        for j in range(cols - 1):
            a, b = i * cols + j, i * cols + j + 1
            tris += [[a, a + cols, b + cols], [a, b + cols, b]]
    return Mesh.from_triangles(vertices, np.array(tris, dtype=np.int64))


def rotation_to(direction: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """A rotation taking +x to unit ``direction``, turned by ``roll`` radians about it."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
    side = np.cross(helper, d)
    side /= np.linalg.norm(side)
    up = np.cross(d, side)
    c, s = np.cos(roll), np.sin(roll)
    side, up = c * side + s * up, -s * side + c * up
    return np.stack([d, side, up], axis=1)


def random_rotation(rng: np.random.Generator, max_tilt: float) -> np.ndarray:
    """A rotation about z by a random angle, then tilted by at most ``max_tilt`` radians."""
    yaw = rng.uniform(0.0, 2.0 * np.pi)
    tilt = rng.uniform(0.0, max_tilt)
    tilt_axis = rng.uniform(0.0, 2.0 * np.pi)
    cz, sz = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    axis = np.array([np.cos(tilt_axis), np.sin(tilt_axis), 0.0])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rt = np.eye(3) + np.sin(tilt) * k + (1 - np.cos(tilt)) * (k @ k)
    return rt @ rz
