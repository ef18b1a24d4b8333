"""Counting accuracy on generated scenes: MAPE / RMSE per mask-noise preset x variant, dev and held-out scenes.

    python benchmarks/counting_accuracy.py --cache-dir /tmp/cropnerf-scenes            # full table
    python benchmarks/counting_accuracy.py --cache-dir DIR --split dev --variants full cropnerf+
    python benchmarks/counting_accuracy.py --cache-dir DIR --sensitivity               # K / subcluster size

Scenes come from :mod:`cropnerf_ns.synthetic` (cached in ``--cache-dir``; first run renders them).
Each scene is rendered once with exact masks; the noisy masks of each preset are made from the exact
ones with the generator's own noise model (``apply_mask_noise``, seeded per scene, view and preset).
The ground-truth surface clouds stand in for NeRF exports; ``--degradations nerf`` also makes them
messier the way NeRF exports are: points spread through the surface thickness, uneven density, holes
on the undersides, crop points leaking onto touching leaves, and floaters.

Split: ``dev`` scenes were used while designing cropnerf+; ``heldout`` scenes (other seeds, an unseen
crop kind, other camera paths and lens, denser leaves, bigger clusters) were held out at first, but a few
were inspected in the last design rounds; ``fresh`` scenes were added after the design was frozen.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial import cKDTree

from cropnerf_ns.counting import VARIANTS, CountingConfig, count_instances
from cropnerf_ns.data import load_scene
from cropnerf_ns.data.normalisation import normalisation_scale
from cropnerf_ns.synthetic import MASK_NOISE_PRESETS, SceneConfig, apply_mask_noise, generate_scene, read_points

PRESETS = ("clean", "moderate", "severe")


@dataclass(frozen=True)
class Spec:
    name: str
    split: str
    config: SceneConfig = field(default_factory=SceneConfig)


def scene_specs() -> list[Spec]:
    """The benchmark's scenes (small renders: 60 views at 320x240)."""
    dev = [
        Spec("dev-cotton-11", "dev", SceneConfig(crop="cotton", seed=11)),
        Spec("dev-cotton-12", "dev", SceneConfig(crop="cotton", seed=12)),
        Spec("dev-cotton-13", "dev", SceneConfig(crop="cotton", seed=13, max_cluster_size=4)),
        Spec("dev-apple-11", "dev", SceneConfig(crop="apple", seed=11)),
        Spec("dev-pear-11", "dev", SceneConfig(crop="pear", seed=11)),
        Spec("dev-apple-tree-11", "dev", SceneConfig(crop="apple", plant="tree", seed=11)),
    ]
    held = [
        Spec("held-cotton-21", "heldout", SceneConfig(crop="cotton", seed=21)),
        Spec("held-cotton-22", "heldout", SceneConfig(crop="cotton", seed=22)),
        Spec("held-cotton-23", "heldout", SceneConfig(crop="cotton", seed=23, leaf_density=2.0)),
        Spec("held-cotton-24", "heldout", SceneConfig(crop="cotton", seed=24, camera_path="hemisphere",
                                                    camera_model="OPENCV")),
        Spec("held-cotton-25", "heldout", SceneConfig(crop="cotton", seed=25, max_cluster_size=5,
                                                    clustered_fraction=0.8)),
        Spec("held-apple-21", "heldout", SceneConfig(crop="apple", seed=21)),
        Spec("held-pear-21", "heldout", SceneConfig(crop="pear", seed=21)),
        Spec("held-pear-22", "heldout", SceneConfig(crop="pear", seed=22, camera_path="ring")),
        Spec("held-generic-21", "heldout", SceneConfig(crop="generic", seed=21, num_instances=30)),
        Spec("held-pear-tree-21", "heldout", SceneConfig(crop="pear", plant="tree", seed=21)),
        Spec("held-apple-tree-21", "heldout", SceneConfig(crop="apple", plant="tree", seed=21, leaf_density=1.5)),
    ]
    fresh = [  # added last, never looked at while designing: the unbiased held-out figure
        Spec("fresh-cotton-31", "fresh", SceneConfig(crop="cotton", seed=31)),
        Spec("fresh-cotton-32", "fresh", SceneConfig(crop="cotton", seed=32, leaf_density=1.5)),
        Spec("fresh-apple-31", "fresh", SceneConfig(crop="apple", seed=31, max_cluster_size=4)),
        Spec("fresh-pear-31", "fresh", SceneConfig(crop="pear", seed=31)),
        Spec("fresh-generic-31", "fresh", SceneConfig(crop="generic", seed=31, camera_path="ring")),
        Spec("fresh-apple-tree-31", "fresh", SceneConfig(crop="apple", plant="tree", seed=31)),
    ]
    return dev + held + fresh


def ensure_scene(cache: Path, spec: Spec) -> Path:
    root = cache / spec.name
    if not (root / "ground_truth.json").is_file():
        generate_scene(root, spec.config, overwrite=True)
    return root


@dataclass
class LoadedScene:
    truth: int
    crop: np.ndarray
    crop_instance: np.ndarray
    env: np.ndarray
    env_instance: np.ndarray
    cameras: list
    exact_masks: list
    scale: float
    seed: int


def load(root: Path, seed: int) -> LoadedScene:
    scene = load_scene(root)
    crop, crop_inst = read_points(root / "ground_truth" / "crop_points.ply")
    env, env_inst = read_points(root / "ground_truth" / "scene_points.ply")
    exact = [np.asarray(Image.open(root / "ground_truth" / "instances" / v.image_path.name), dtype=np.int32)
             for v in scene.views]
    poses = np.stack([v.camera.camera_to_world for v in scene.views])
    return LoadedScene(
        truth=json.loads((root / "ground_truth.json").read_text())["count"],
        crop=crop, crop_instance=crop_inst, env=env, env_instance=env_inst,
        cameras=[v.camera for v in scene.views], exact_masks=exact,
        scale=normalisation_scale(poses, scene.metadata), seed=seed,
    )


def noisy_masks(scene: LoadedScene, preset: str) -> list[np.ndarray]:
    if preset == "clean":
        return scene.exact_masks
    level = PRESETS.index(preset) if preset in PRESETS else 9
    return [
        apply_mask_noise(m, MASK_NOISE_PRESETS[preset], np.random.default_rng([scene.seed, j, level]))
        for j, m in enumerate(scene.exact_masks)
    ]


def nerf_like(scene: LoadedScene, spacing: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """Crop and environment clouds degraded the way NeRF exports are (seeded by the scene)."""
    rng = np.random.default_rng([scene.seed, 777])
    crop, inst, env = scene.crop, scene.crop_instance, scene.env
    # uneven density: smooth keep-probability between 0.35 and 1 over the plant
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    phase = rng.uniform(0, 2 * np.pi)
    keep_p = 0.35 + 0.65 * (0.5 + 0.5 * np.sin(2 * np.pi * (crop @ u) / 0.25 + phase))
    # holes where views are rare: the undersides of the crops lose most points
    centres = np.zeros((inst.max() + 1, 3))
    np.add.at(centres, inst, crop)
    centres /= np.maximum(np.bincount(inst, minlength=len(centres)), 1)[:, None]
    rel = crop - centres[inst]
    radius = np.linalg.norm(rel, axis=1).mean()
    underside = rel[:, 2] < -0.5 * radius
    keep_p = np.where(underside, 0.25 * keep_p, keep_p)
    crop = crop[rng.random(len(crop)) < keep_p]
    # leaks: non-crop points touching a crop are often taken as crop
    non_crop = env[scene.env_instance == 0]
    dist, _ = cKDTree(crop).query(non_crop, distance_upper_bound=2.5 * spacing)
    leaks = non_crop[(dist < np.inf) & (rng.random(len(non_crop)) < 0.4)]
    # floaters: scattered points and small clumps in the crop's bounding box
    lo, hi = crop.min(axis=0), crop.max(axis=0)
    scattered = rng.uniform(lo, hi, (len(crop) // 200, 3))
    clumps = rng.uniform(lo, hi, (8, 1, 3)) + rng.normal(scale=1.5 * spacing, size=(8, 20, 3))
    crop = np.concatenate([crop, leaks, scattered, clumps.reshape(-1, 3)])
    # thickness: points spread through the surface
    crop = crop + rng.normal(scale=0.6 * spacing, size=crop.shape)
    env = env + rng.normal(scale=0.6 * spacing, size=env.shape)
    env_lo, env_hi = env.min(axis=0), env.max(axis=0)
    env = np.concatenate([env, rng.uniform(env_lo, env_hi, (len(env) // 500, 3)), crop])
    return crop, env


def run_scene(task: tuple) -> list[dict]:
    """All (preset, degradation, config) counts of one scene."""
    cache, spec, presets, degradations, configs = task
    scene = load(ensure_scene(Path(cache), spec), spec.config.seed)
    rows = []
    for degradation in degradations:
        crop, env = (scene.crop, scene.env) if degradation == "none" else nerf_like(scene)
        for preset in presets:
            masks = noisy_masks(scene, preset)
            for name, config in configs:
                start = time.perf_counter()
                result = count_instances(crop, env, scene.cameras, masks, config, scene.scale)
                rows.append(dict(scene=spec.name, split=spec.split, preset=preset, degradation=degradation,
                                 config=name, truth=scene.truth, count=result.count,
                                 seconds=time.perf_counter() - start))
    return rows


def summarise(rows: list[dict], key: str) -> dict:
    """MAPE %, RMSE and mean signed error % grouped by (split, degradation, preset, config)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["split"], r["degradation"], r["preset"], r[key]), []).append(r)
    out = {}
    for k, rs in groups.items():
        t = np.array([r["truth"] for r in rs], float)
        c = np.array([r["count"] for r in rs], float)
        out[k] = (100 * np.mean(np.abs(c - t) / t), float(np.sqrt(np.mean((c - t) ** 2))),
                  100 * np.mean((c - t) / t), len(rs))
    return out


def print_table(rows: list[dict], names: list[str], presets, degradations, title: str) -> None:
    stats = summarise(rows, "config")
    for split in ("dev", "heldout", "fresh"):
        for degradation in degradations:
            n = max((v[3] for k, v in stats.items() if k[0] == split and k[1] == degradation), default=0)
            if not n:
                continue
            print(f"\n{title} | {split} scenes (n={n}) | clouds: {degradation} | MAPE % (RMSE) [bias %]")
            print(f"{'':<14}" + "".join(f"{p:>24}" for p in presets))
            for name in names:
                cells = []
                for p in presets:
                    v = stats.get((split, degradation, p, name))
                    cells.append(f"{v[0]:6.1f} ({v[1]:5.1f}) [{v[2]:+6.1f}]" if v else "")
                print(f"{name:<14}" + "".join(f"{c:>24}" for c in cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache-dir", type=Path, default=Path.home() / ".cache" / "cropnerf_ns" / "scenes")
    parser.add_argument("--split", choices=("dev", "heldout", "fresh", "all"), default="all")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(MASK_NOISE_PRESETS))
    parser.add_argument("--degradations", nargs="+", default=["none", "nerf"], choices=("none", "nerf"))
    parser.add_argument("--scenes", nargs="*", help="only these scene names")
    parser.add_argument("--sensitivity", action="store_true",
                        help="K 4..15 for the paper method and subcluster_size for cropnerf+ (moderate masks)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path, help="also write every count to this file")
    args = parser.parse_args()

    specs = [s for s in scene_specs() if args.split in ("all", s.split) and (not args.scenes or s.name in args.scenes)]
    if args.sensitivity:
        configs = [(f"full K={k}", CountingConfig(variant="full", num_subclusters=k)) for k in (4, 6, 8, 10, 12, 15)]
        configs += [(f"+ size={s}", CountingConfig(subcluster_size=s)) for s in (0.35, 0.5, 0.7)]
        presets, degradations = ["moderate"], ["none"]
    else:
        configs = [(v, CountingConfig(variant=v)) for v in args.variants]
        presets, degradations = args.presets, args.degradations
    start = time.perf_counter()
    for spec in specs:  # render missing scenes first, one at a time (rendering uses both cores)
        ensure_scene(args.cache_dir, spec)
    tasks = [(str(args.cache_dir), spec, presets, degradations, configs) for spec in specs]
    rows: list[dict] = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for part in pool.map(run_scene, tasks):
            rows.extend(part)
    names = [n for n, _ in configs]
    print_table(rows, names, presets, degradations, "Counting accuracy")
    if args.sensitivity:
        print("\nCounts per scene (truth: counts by config)")
        for spec in specs:
            rs = [r for r in rows if r["scene"] == spec.name]
            print(f"{spec.name:<22} {rs[0]['truth']:4d}: " + " ".join(f"{r['config']}={r['count']}" for r in rs))
    per_run = np.mean([r["seconds"] for r in rows])
    print(f"\n{len(rows)} counts over {len(specs)} scenes in {time.perf_counter() - start:.0f} s "
          f"(mean {per_run:.2f} s per count)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
