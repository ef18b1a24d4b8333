"""nerfstudio's normalised frame, computed in numpy (no nerfstudio import).

nerfstudio's ``nerfstudio-data`` dataparser orients and centres the poses of
``transforms.json`` and, with ``auto_scale_poses``, scales them so that every
camera centre lies in the unit cube. Lengths in that normalised frame are the
scene's lengths times :func:`normalisation_scale`. The counting module states
its parameters in normalised units so that they mean the same at any scene
scale; this module lets it convert without importing nerfstudio.
"""

from __future__ import annotations

from typing import Literal, Sequence

import numpy as np

OrientationMethod = Literal["pca", "up", "vertical", "none"]
CenterMethod = Literal["poses", "none"]


def normalisation_transform(
    camera_to_worlds: np.ndarray | Sequence[np.ndarray],
    orientation_method: OrientationMethod = "up",
    center_method: CenterMethod = "poses",
    auto_scale: bool = True,
) -> tuple[np.ndarray, float]:
    """Replicate nerfstudio 1.1's pose normalisation (its ``focus`` centring is not supported).

    ``camera_to_worlds`` are the (N, 4, 4) or (N, 3, 4) poses of
    ``transforms.json`` (OpenGL axes). Returns ``(transform, scale)``: the 3x4
    rigid transform from the data frame to the normalised frame (before
    scaling) and the scale factor, so that ``x_norm = scale * (R @ x + t)``.
    """
    poses = np.asarray(camera_to_worlds, dtype=np.float64)[:, :3, :4]
    if poses.ndim != 3 or len(poses) == 0:
        raise ValueError("need at least one camera pose to normalise a scene")
    origins = poses[:, :3, 3]
    mean_origin = origins.mean(axis=0)
    if center_method == "poses":
        translation = mean_origin
    elif center_method == "none":
        translation = np.zeros(3)
    else:
        raise ValueError(f"unknown center_method {center_method!r}")

    if orientation_method == "pca":
        diff = origins - mean_origin
        _, eigvec = np.linalg.eigh(diff.T @ diff)
        eigvec = eigvec[:, ::-1].copy()
        if np.linalg.det(eigvec) < 0:
            eigvec[:, 2] = -eigvec[:, 2]
        transform = np.concatenate([eigvec, eigvec @ -translation[:, None]], axis=1)
        oriented = transform @ _homogeneous(poses)
        if oriented.mean(axis=0)[2, 1] < 0:
            transform[1:3, :] *= -1
    elif orientation_method in ("up", "vertical"):
        up = poses[:, :3, 1].mean(axis=0)
        up /= np.linalg.norm(up)
        if orientation_method == "vertical":
            _, sing, vh = np.linalg.svd(poses[:, :3, 0], full_matrices=False)
            if sing[1] > 0.17 * np.sqrt(len(poses)):
                up = vh[2] if np.dot(vh[2], up) > 0 else -vh[2]
            else:
                up = up - vh[0] * np.dot(up, vh[0])
                up /= np.linalg.norm(up)
        rotation = _rotation_between(up, np.array([0.0, 0.0, 1.0]))
        transform = np.concatenate([rotation, rotation @ -translation[:, None]], axis=1)
    elif orientation_method == "none":
        transform = np.concatenate([np.eye(3), -translation[:, None]], axis=1)
    else:
        raise ValueError(f"unknown orientation_method {orientation_method!r}")

    scale = 1.0
    if auto_scale:
        oriented = transform @ _homogeneous(poses)
        scale = 1.0 / float(np.max(np.abs(oriented[:, :3, 3])))
    return transform, scale


def normalisation_scale(camera_to_worlds: np.ndarray | Sequence[np.ndarray], metadata: dict | None = None) -> float:
    """Normalised units per scene unit for poses as nerfstudio's default dataparser treats them.

    ``metadata`` is the parsed ``transforms.json``; its ``orientation_override``
    is honoured as nerfstudio does, and ``applied_scale`` multiplies the result.
    """
    metadata = metadata or {}
    method = metadata.get("orientation_override", "up")
    _, scale = normalisation_transform(camera_to_worlds, orientation_method=method)
    return scale * float(metadata.get("applied_scale", 1.0))


def _homogeneous(poses: np.ndarray) -> np.ndarray:
    """(N, 3, 4) poses as (N, 4, 4)."""
    bottom = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (len(poses), 1, 4))
    return np.concatenate([poses, bottom], axis=1)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rodrigues rotation taking unit direction ``a`` to ``b`` (nerfstudio's choice of axis)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    if np.sum(np.abs(v)) < 1e-6:
        x = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 1e-6 else np.array([0.0, 1.0, 0.0])
        v = np.cross(a, x)
    v /= np.linalg.norm(v)
    skew = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    theta = np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))
    return np.eye(3) + np.sin(theta) * skew + (1.0 - np.cos(theta)) * (skew @ skew)

