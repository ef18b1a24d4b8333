"""Speed and peak memory of the counting module on a paper-sized input, and how both grow.

    python benchmarks/counting_speed.py                 # 150 views, 2M env, 300k crop + growth table
    python benchmarks/counting_speed.py --only-full     # just the paper-sized run

The input is synthesised directly (no rendering): about 20 clusters of one to three touching spheres
(crops) on a plant-sized volume, leaves (discs) and a ground disk for the environment, 150 cameras on a
hemisphere at 1 m with the real capture's intrinsics (1920x1440, f = 1442.5 px), and instance masks
drawn by projecting the spheres (nearest first) and written as 8-bit PNGs, loaded lazily one view at a
time as ``ns-cropcount`` does. Each configuration runs in a fresh process, so its peak resident memory
(``ru_maxrss``) is its own. Time excludes the synthesis and counts everything from the clouds and mask
files to the result.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from cropnerf_ns.counting import VARIANTS, CountingConfig, count_instances
from cropnerf_ns.data.cameras import Camera
from cropnerf_ns.data.scene import read_instance_mask

WIDTH, HEIGHT, FOCAL = 1920, 1440, 1442.5


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, np.cross(back, right), back, eye
    return c2w


def synthesise(folder: Path, views: int, env_points: int, crop_points: int, seed: int = 0):
    """Clouds, cameras and mask files of the benchmark scene (mask PNGs written into ``folder``)."""
    rng = np.random.default_rng(seed)
    centres, radii = [], []
    for _ in range(20):
        base = rng.uniform([-0.3, -0.3, 0.2], [0.3, 0.3, 0.8])
        r = rng.uniform(0.02, 0.03)
        for k in range(rng.integers(1, 4)):
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            centres.append(base + (2 * r * direction if k else 0))
            radii.append(r)
    centres, radii = np.array(centres), np.array(radii)
    area = 4 * np.pi * radii**2
    per = rng.multinomial(crop_points, area / area.sum())
    crop = np.concatenate([
        c + r * (v / np.linalg.norm(v, axis=1, keepdims=True))
        for c, r, n in zip(centres, radii, per) for v in [rng.normal(size=(n, 3))]
    ])
    n_leaf = env_points - crop_points
    leaves = 500
    leaf_centre = rng.uniform([-0.4, -0.4, 0.1], [0.4, 0.4, 0.9], (leaves, 3))
    leaf_normal = rng.normal(size=(leaves, 3))
    leaf_normal /= np.linalg.norm(leaf_normal, axis=1, keepdims=True)
    which = rng.integers(0, leaves, n_leaf)
    u = np.cross(leaf_normal[which], [0.0, 0.0, 1.0])
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    w = np.cross(leaf_normal[which], u)
    rad = 0.04 * np.sqrt(rng.random(n_leaf))
    ang = rng.uniform(0, 2 * np.pi, n_leaf)
    env = leaf_centre[which] + rad[:, None] * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w)
    ground = n_leaf // 5
    env[:ground] = np.c_[rng.uniform(-1, 1, (ground, 2)), np.zeros(ground)]
    env = np.concatenate([env, crop])

    cameras, paths = [], []
    golden = np.pi * (3 - np.sqrt(5))
    target = np.array([0.0, 0.0, 0.5])
    for j in range(views):
        z = 0.15 + 0.75 * (j + 0.5) / views
        eye = target + np.array([np.cos(golden * j) * np.sqrt(1 - z * z), np.sin(golden * j) * np.sqrt(1 - z * z), z])
        cam = Camera(FOCAL, FOCAL, WIDTH / 2, HEIGHT / 2, WIDTH, HEIGHT, look_at(eye, target))
        uv, depth = cam.project(centres)
        mask = np.zeros((HEIGHT, WIDTH), np.uint8)
        for i in np.argsort(-depth):
            if depth[i] > 0:
                cv2.circle(mask, (int(uv[i, 0]), int(uv[i, 1])), int(FOCAL * radii[i] / depth[i]), int(i % 250) + 1, -1)
        path = folder / f"mask_{j:03d}.png"
        cv2.imwrite(str(path), mask)
        cameras.append(cam)
        paths.append(path)
    return crop, env, cameras, paths, len(centres)


def run_single(views: int, env_points: int, crop_points: int, variant: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        crop, env, cameras, paths, truth = synthesise(Path(tmp), views, env_points, crop_points)
        masks = [lambda p=p: read_instance_mask(p, (WIDTH, HEIGHT)) for p in paths]
        base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        start = time.perf_counter()
        result = count_instances(crop, env, cameras, masks, CountingConfig(variant=variant), normalisation_scale=1.0)
        seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return dict(views=views, env_points=env_points, crop_points=crop_points, seconds=seconds,
                peak_rss_mib=peak / 1024, rss_before_count_mib=base_rss / 1024, count=result.count, truth=truth,
                superclusters=result.num_superclusters, subclusters=result.total_subclusters)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only-full", action="store_true", help="only the paper-sized configuration")
    parser.add_argument("--variant", default="cropnerf+", choices=VARIANTS)
    parser.add_argument("--single", nargs=3, type=int, metavar=("VIEWS", "ENV", "CROP"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.single:
        print(json.dumps(run_single(*args.single, args.variant)))
        return
    print(f"variant {args.variant}")
    configs = [(150, 2_000_000, 300_000)]
    if not args.only_full:
        configs += [(50, 2_000_000, 300_000), (100, 2_000_000, 300_000), (150, 1_000_000, 150_000),
                    (150, 4_000_000, 600_000)]
    print(f"{'views':>6} {'env pts':>10} {'crop pts':>9} {'time s':>8} {'peak RSS MiB':>13} {'(before)':>9}"
          f" {'count/truth':>12} {'super':>6} {'sub':>6}")
    for views, env_points, crop_points in configs:
        out = subprocess.run([sys.executable, __file__, "--single", str(views), str(env_points), str(crop_points),
                              "--variant", args.variant],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{r['views']:>6} {r['env_points']:>10} {r['crop_points']:>9} {r['seconds']:>8.1f}"
              f" {r['peak_rss_mib']:>13.0f} {r['rss_before_count_mib']:>9.0f} {r['count']:>5}/{r['truth']:<6}"
              f" {r['superclusters']:>6} {r['subclusters']:>6}", flush=True)


if __name__ == "__main__":
    main()
