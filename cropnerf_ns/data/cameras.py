"""Camera model of the dataset convention, in numpy (no nerfstudio import).

Frames and units:

- world: the frame of ``transforms.json`` (scene units, usually metres);
- camera: OpenGL axes as in nerfstudio (x right, y up, the camera looks along -z);
  ``camera_to_world`` is the 4x4 matrix of a frame's ``transform_matrix``;
- pixels: column ``u`` and row ``v`` in pixels, pixel ``(i, j)`` covers
  ``[i, i + 1) x [j, j + 1)``, so its centre is at ``i + 0.5`` (nerfstudio's
  ray convention).

Distortion follows nerfstudio's ``OPENCV`` model: radial polynomial
``1 + k1 r^2 + k2 r^4 + k3 r^6 + k4 r^8`` plus tangential ``p1, p2``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

SUPPORTED_CAMERA_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV")
"""Camera models of ``transforms.json`` that this package can project with."""

_OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class Camera:
    """One view's intrinsics (pixels), distortion and pose (camera-to-world, OpenGL axes)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    camera_to_world: np.ndarray = field(repr=False)
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(6), repr=False)
    """``[k1, k2, k3, k4, p1, p2]``; all zero for a pinhole camera."""

    def __post_init__(self) -> None:
        c2w = np.asarray(self.camera_to_world, dtype=np.float64)
        if c2w.shape == (3, 4):
            c2w = np.vstack([c2w, [0.0, 0.0, 0.0, 1.0]])
        if c2w.shape != (4, 4) or not np.all(np.isfinite(c2w)):
            raise ValueError(f"camera_to_world must be a finite 3x4 or 4x4 matrix, got shape {c2w.shape}")
        dist = np.asarray(self.distortion, dtype=np.float64).reshape(-1)
        if dist.shape != (6,):
            raise ValueError(f"distortion must hold [k1, k2, k3, k4, p1, p2], got {dist.size} values")
        object.__setattr__(self, "camera_to_world", c2w)
        object.__setattr__(self, "distortion", dist)

    @property
    def is_distorted(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return bool(np.any(self.distortion != 0.0))

    @property
    def center(self) -> np.ndarray:
        """Optical centre in world coordinates, shape (3,)."""
        return self.camera_to_world[:3, 3].copy()

    def scaled(self, factor: float) -> Camera:
        """The same camera for a raster resized by ``factor`` (0.5 halves each side)."""
        return replace(
            self,
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=self.cx * factor,
            cy=self.cy * factor,
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
        )

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) to OpenCV camera coordinates (x right, y down, z forward)."""
        rot = self.camera_to_world[:3, :3]
        local = (np.asarray(points, dtype=np.float64) - self.camera_to_world[:3, 3]) @ rot
        return local @ _OPENGL_TO_OPENCV

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (N, 3).

        Returns ``(uv, depth)``: pixel coordinates (N, 2) and the depth along the
        optical axis (N,) in world units. Points with ``depth <= 0`` are behind the
        camera and their ``uv`` is meaningless (set to NaN).
        """
        cam = self.world_to_camera(points)
        depth = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = cam[:, 0] / depth
            y = cam[:, 1] / depth
        if self.is_distorted:
            x, y = distort(x, y, self.distortion)
        uv = np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=1)
        uv[depth <= 0] = np.nan
        return uv, depth

    def pixel_rays(self, uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World-space rays through pixel coordinates ``uv`` (N, 2); all pixel centres if None.

        Returns ``(origins, directions)``, each (N, 3); directions have unit
        length. Without ``uv`` the rays are ordered row by row (``v`` major).
        """
        if uv is None:
            u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
            uv = np.stack([u.ravel(), v.ravel()], axis=1)
        uv = np.asarray(uv, dtype=np.float64)
        x = (uv[:, 0] - self.cx) / self.fx
        y = (uv[:, 1] - self.cy) / self.fy
        if self.is_distorted:
            x, y = undistort(x, y, self.distortion)
        dirs_cv = np.stack([x, y, np.ones_like(x)], axis=1)
        dirs = (dirs_cv @ _OPENGL_TO_OPENCV) @ self.camera_to_world[:3, :3].T
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        origins = np.broadcast_to(self.camera_to_world[:3, 3], dirs.shape).copy()
        return origins, dirs


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world 4x4 (OpenGL axes) of a camera at ``eye`` looking at ``target``, image up along ``up``."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    back = eye - target
    back = back / np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
    c2w[:3, 3] = eye
    return c2w


FOCUS_MAX_CONDITION = 1e6
"""Largest condition number of the least-squares system of :func:`look_at_point` (above it the optical axes
are near parallel and meet nowhere in particular)."""


def look_at_point(camera_to_worlds: np.ndarray) -> np.ndarray:
    """The point (3,) with the least summed squared distance to every camera's optical axis (OpenGL -z).

    ``camera_to_worlds`` is (n, 3, 4) or (n, 4, 4). ValueError when the axes do not meet near one point
    (fewer than two cameras, or axes near parallel): such cameras look at nothing in common.
    """
    centres = camera_to_worlds[:, :3, 3]
    axes = -camera_to_worlds[:, :3, 2]
    projectors = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    system = projectors.sum(axis=0)
    if len(centres) < 2 or np.linalg.cond(system) > FOCUS_MAX_CONDITION:
        raise ValueError(f"the optical axes of these {len(centres)} cameras do not meet near one point")
    return np.linalg.solve(system, np.einsum("nij,nj->i", projectors, centres))


def orbit_up(camera_to_worlds: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Unit normal (3,) of the plane best fitting the camera centres, on the cameras' side of ``target``.

    For cameras circling an object above the ground (a capture around a plant) this is the up direction.
    """
    centres = camera_to_worlds[:, :3, 3]
    _, _, vt = np.linalg.svd(centres - centres.mean(axis=0))
    normal = vt[2]
    return normal if (centres - target).mean(axis=0) @ normal >= 0 else -normal


def distort(x: np.ndarray, y: np.ndarray, coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apply OPENCV distortion to normalised image coordinates ``(x, y)``."""
    k1, k2, k3, k4, p1, p2 = coeffs
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * (k3 + r2 * k4)))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y)
    return xd, yd


def undistort(
    xd: np.ndarray, yd: np.ndarray, coeffs: np.ndarray, iterations: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort` by fixed-point iteration (accurate for the mild lenses of phones and DSLRs)."""
    k1, k2, k3, k4, p1, p2 = coeffs
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * (k3 + r2 * k4)))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y)
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return x, y
