"""Camera paths around the plant, in the scene frame (metres, z up, plant stem at the origin).

``capture`` replays a real phone capture around a cotton plant (the poses of
``cotton_capture_path.json``, from the public CropNeRF repository by
robotic-vision-lab, Apache-2.0). Its cameras are moved into the scene frame:
the capture's look-at point (the least-squares point nearest to all optical
axes) goes to ``(0, 0, plant height / 2)``, and its up direction (the normal of
the plane fitted to the camera centres, turned towards the cameras) becomes +z.
The path is scaled by ``plant height / 0.9 m`` (1 for the cotton plant it was
recorded around, about 3 for a tree), resampled evenly by arc length, and the
intrinsics are scaled to the chosen resolution. The phone was held sideways,
so the plant's height runs along the images' long side, as in the real data.

``ring`` (one circle at 30 degrees elevation) and ``hemisphere`` (a spiral from
10 to 70 degrees) keep the capture's field of view and mean distance ratio.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from cropnerf_ns.data.cameras import Camera, look_at, look_at_point, orbit_up
from cropnerf_ns.synthetic.config import SceneConfig

REFERENCE_PLANT_HEIGHT = 0.9
"""Plant height (m) the real capture path is used at without scaling."""
DISTANCE_PER_HEIGHT = 1.13
"""Mean camera distance over plant height of the real capture (1.02 m around a plant of about 0.9 m)."""
OPENCV_DISTORTION = np.array([-0.08, 0.02, 0.0, 0.0, 0.0008, -0.0005])
"""``[k1, k2, k3, k4, p1, p2]`` rendered when ``camera_model = OPENCV``: a mild phone-like barrel lens."""


@lru_cache(maxsize=1)
def capture_path() -> dict:
    """The embedded real capture: ``w, h, fl_x, fl_y, cx, cy`` and ``poses`` (N, 3, 4) in its own frame."""
    text = resources.files("cropnerf_ns.synthetic").joinpath("cotton_capture_path.json").read_text()
    data = json.loads(text)
    data["poses"] = np.asarray(data["poses"], dtype=np.float64)
    return data


def make_cameras(config: SceneConfig, plant_height: float) -> list[Camera]:
    """The ``config.num_views`` cameras of ``config.camera_path`` around a plant of ``plant_height`` metres."""
    data = capture_path()
    factor = config.width / data["w"]
    intrinsics = dict(
        fx=data["fl_x"] * factor,
        fy=data["fl_y"] * factor,
        cx=data["cx"] * factor,
        cy=data["cy"] * config.height / data["h"],
        width=config.width,
        height=config.height,
    )
    target = np.array([0.0, 0.0, 0.5 * plant_height])
    if config.camera_path == "capture":
        poses = _capture_poses(config.num_views, plant_height / REFERENCE_PLANT_HEIGHT, target)
    else:
        poses = _synthetic_poses(config.camera_path, config.num_views, DISTANCE_PER_HEIGHT * plant_height, target)
    distortion = OPENCV_DISTORTION if config.camera_model == "OPENCV" else np.zeros(6)
    return [Camera(camera_to_world=pose, distortion=distortion, **intrinsics) for pose in poses]


def _capture_poses(count: int, scale: float, target: np.ndarray) -> list[np.ndarray]:
    """The real capture moved into the scene frame (see the module docstring), ``count`` poses by arc length."""
    poses = capture_path()["poses"]
    origin = look_at_point(poses)
    up = orbit_up(poses, origin)
    x = poses[0, :3, 0] - up * (poses[0, :3, 0] @ up)
    x /= np.linalg.norm(x)
    to_scene = np.stack([x, np.cross(up, x), up])  # rows: scene axes in capture coordinates
    centers = (poses[:, :3, 3] - origin) @ to_scene.T * scale + target
    rotations = Rotation.from_matrix(to_scene[None] @ poses[:, :3, :3])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centers, axis=0), axis=1))])
    samples = np.linspace(0.0, arc[-1], count) if count > 1 else np.array([0.0])
    slerp = Slerp(arc, rotations)
    out = []
    for s, rot in zip(samples, slerp(samples).as_matrix()):
        pose = np.eye(4)
        pose[:3, :3] = rot
        pose[:3, 3] = [np.interp(s, arc, centers[:, k]) for k in range(3)]
        out.append(pose)
    return out


def _synthetic_poses(kind: str, count: int, distance: float, target: np.ndarray) -> list[np.ndarray]:
    """``ring``: ``count`` cameras on a circle at 30 degrees; ``hemisphere``: a spiral from 10 to 70 degrees."""
    i = np.arange(count)
    if kind == "ring":
        elevation = np.full(count, np.radians(30.0))
        azimuth = 2.0 * np.pi * i / count
    else:
        low, high = np.sin(np.radians(10.0)), np.sin(np.radians(70.0))
        elevation = np.arcsin(low + (high - low) * (i + 0.5) / count)
        azimuth = i * np.pi * (3.0 - np.sqrt(5.0))
    offsets = np.stack(
        [np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)], axis=1
    )
    return [look_at(target + distance * o, target) for o in offsets]
