"""Small analytic scenes for the counting tests: spheres (crops), walls (occluders), ring cameras, exact masks."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image

from cropnerf_ns.counting import CountingConfig
from cropnerf_ns.counting.evidence import Blocks, Clouds
from cropnerf_ns.counting.partition import local_spacing, point_spacing
from cropnerf_ns.counting.pipeline import BLOCK_SPACINGS
from cropnerf_ns.data.cameras import Camera


def sphere_points(center, radius: float, spacing: float, rng: np.random.Generator) -> np.ndarray:
    """Random points on a sphere surface, about one per ``spacing**2``."""
    n = max(8, int(4 * np.pi * radius**2 / spacing**2))
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.asarray(center, float) + radius * v


def wall_points(center, half_width: float, half_height: float, spacing: float, rng) -> np.ndarray:
    """Random points on a vertical wall (plane y = center[1]), x and z within the half sizes."""
    n = max(8, int(4 * half_width * half_height / spacing**2))
    x = rng.uniform(-half_width, half_width, n)
    z = rng.uniform(-half_height, half_height, n)
    return np.asarray(center, float) + np.stack([x, np.zeros(n), z], axis=1)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world (OpenGL axes: the camera looks along -z) from ``eye`` towards ``target``."""
    eye, target, up = (np.asarray(a, float) for a in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, true_up, back, eye
    return c2w


def ring_cameras(n: int, radius: float, height: float, target=(0, 0, 0), width=160, height_px=120, fov_deg=40.0,
                 start_deg: float = 0.0, distortion=None) -> list[Camera]:
    """``n`` cameras on a horizontal circle looking at ``target``."""
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    cams = []
    for a in np.radians(start_deg) + np.linspace(0, 2 * np.pi, n, endpoint=False):
        eye = np.asarray(target, float) + [radius * np.cos(a), radius * np.sin(a), height]
        cams.append(
            Camera(fx=f, fy=f, cx=width / 2, cy=height_px / 2, width=width, height=height_px,
                   camera_to_world=look_at(eye, target),
                   distortion=np.zeros(6) if distortion is None else np.asarray(distortion, float))
        )
    return cams


def render_mask(camera: Camera, centers, radii, walls=(), stretches=None) -> tuple[np.ndarray, np.ndarray]:
    """Exact instance mask by ray casting: ``(labels (H, W) int32 with sphere i as i + 1, hit sphere index or -1)``.

    ``walls`` are ``(center, half_width, half_height)`` of planes y = const that hide what lies behind them;
    ``stretches`` (one (3,) axis scale per sphere) make the spheres axis-aligned ellipsoids.
    """
    origins, dirs = camera.pixel_rays()
    best = np.full(len(dirs), np.inf)
    hit = np.full(len(dirs), -1)
    stretches = np.ones((len(radii), 3)) if stretches is None else np.asarray(stretches, float)
    for i, (c, r, s) in enumerate(zip(np.asarray(centers, float), radii, stretches)):
        oc, d = (origins - c) / s, dirs / s  # the ellipsoid is a sphere of radius r in these coordinates
        a = np.sum(d * d, axis=1)
        b = np.sum(oc * d, axis=1)
        disc = b**2 - a * (np.sum(oc * oc, axis=1) - r**2)
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        ok = (disc > 0) & (t > 0) & (t < best)
        best[ok], hit[ok] = t[ok], i
    for center, hw, hh in walls:
        center = np.asarray(center, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (center[1] - origins[:, 1]) / dirs[:, 1]
        p = origins + t[:, None] * dirs
        ok = (t > 0) & (t < best) & (np.abs(p[:, 0] - center[0]) <= hw) & (np.abs(p[:, 2] - center[2]) <= hh)
        best[ok], hit[ok] = t[ok], -2
    labels = np.where(hit >= 0, hit + 1, 0).reshape(camera.height, camera.width).astype(np.int32)
    return labels, hit.reshape(camera.height, camera.width)


def write_ply(path: Path, points: np.ndarray) -> Path:
    """``points`` (N, 3) as a PLY of float32 positions (an empty cloud as a header-only ASCII PLY)."""
    import open3d as o3d

    if len(points) == 0:  # open3d refuses to write an empty cloud
        path.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                        "property float z\nend_header\n")
        return path
    cloud = o3d.t.geometry.PointCloud()
    cloud.point.positions = o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))
    o3d.t.io.write_point_cloud(str(path), cloud)
    return path


def sphere_scene(root: Path, centers, radii, width: int, height: int, rng: np.random.Generator,
                 photo: Callable[[], np.ndarray] | None = None) -> Path:
    """A scene folder of spheres seen by 12 ring cameras: images (``photo()`` each, else black), exact instance
    masks, transforms.json, and ``crop.ply`` = ``env.ply`` = the spheres' surface points (3 mm spacing)."""
    (root / "images").mkdir(parents=True)
    (root / "instances").mkdir()
    cams = ring_cameras(12, 0.6, 0.15, width=width, height_px=height)
    frames = []
    for j, cam in enumerate(cams):
        name = f"frame_{j:03d}.png"
        image = photo() if photo is not None else np.zeros((height, width, 3), np.uint8)
        Image.fromarray(image).save(root / "images" / name)
        Image.fromarray(render_mask(cam, centers, radii)[0].astype(np.uint8)).save(root / "instances" / name)
        frames.append({"file_path": f"images/{name}", "transform_matrix": cam.camera_to_world.tolist()})
    c = cams[0]
    meta = {"camera_model": "PINHOLE", "fl_x": c.fx, "fl_y": c.fy, "cx": c.cx, "cy": c.cy, "w": width, "h": height,
            "frames": frames}
    (root / "transforms.json").write_text(json.dumps(meta))
    crop = np.concatenate([sphere_points(cc, r, 0.003, rng) for cc, r in zip(centers, radii)])
    write_ply(root / "crop.ply", crop)
    write_ply(root / "env.ply", crop)
    return root


def counting_clouds(crop: np.ndarray, env: np.ndarray, groups: np.ndarray, config: CountingConfig,
                    block_spacings: float = BLOCK_SPACINGS) -> Clouds:
    """:class:`Clouds` of ``crop`` grouped by ``groups`` beside ``env``, as ``count_instances`` builds them
    (environment blocks of ``block_spacings`` crop spacings)."""
    cs, es = point_spacing(crop), point_spacing(env)
    blocks, order = Blocks.sort(env, block_spacings * cs)
    env = env[order].astype(np.float32)
    cap = config.footprint_cap
    return Clouds(crop.astype(np.float32), groups, int(groups.max()) + 1, env,
                  cs, es, local_spacing(crop, cs, cap), local_spacing(env, es, cap), blocks)
