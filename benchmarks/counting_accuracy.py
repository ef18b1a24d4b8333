"""Counting accuracy in points mode: MAPE / RMSE per split x mask-noise preset x variant, plus robustness sweeps.

    python benchmarks/counting_accuracy.py --cache-dir /tmp/cropnerf-scenes                 # dev and blender-dev
    python benchmarks/counting_accuracy.py --cache-dir DIR --splits test                    # the frozen test split
    python benchmarks/counting_accuracy.py --cache-dir DIR --sensitivity                    # every parameter +-30 %
    python benchmarks/counting_accuracy.py --cache-dir DIR --sensitivity --parameters size_probe  # some of them
    python benchmarks/counting_accuracy.py --cache-dir DIR --size-scale                     # diameter x 0.5 .. 2
    python benchmarks/counting_accuracy.py --cache-dir DIR --size-curve                     # one partition per size
    python benchmarks/counting_accuracy.py --cache-dir DIR --ablation                       # each step switched off

Three splits:

- ``dev``: scenes from :mod:`cropnerf_ns.synthetic` (our generator and noise model: lobed cotton, oblate
  apples, pears, spheres, elongated fruit, trees, several resolutions and camera paths). Looked at while
  designing.
- ``blender-dev``: the points-mode cases of the independent Blender renders (``shared/data/blender-dev``
  beside the repository; another renderer, other crop
  meshes, another mask-noise model; the preset is the case's suffix, ``rgb_cotton_42_moderate`` counts as
  moderate). Looked at while designing.
- ``test``: the frozen split, generated with seeds and settings that no design decision looked at
  (:data:`TEST_SPECS`; fixed on 2026-12-14 before its first run). Run it only to report a frozen method;
  once a decision is taken after looking at it, it has become a dev split and must be replaced.
- ``test-realistic``: a second frozen split for the ``realistic`` presets only (:data:`REALISTIC_TEST_SPECS`;
  fixed on 2026-12-22 before its first run), under the same rule.

The ``realistic`` presets (``realistic``, and ``realistic-severe`` when asked for with ``--presets``) model the
errors published segmenters make (see :mod:`cropnerf_ns.synthetic.noise`), and their crop clouds are labelled
the way an export labels them: the points of the scene cloud that the noisy masks vote crop
(:func:`cropnerf_ns.synthetic.votes.voted_crop`), with leaf fringe, holes and strays, instead of the true crop
surface.

Generated scenes are rendered once with exact masks (cached in ``--cache-dir``); each preset's noisy
masks come from the generator's own noise model (``apply_mask_noise``, seeded per scene, view and
preset). Their ground-truth surface clouds stand in for NeRF exports; ``--degradations nerf`` also makes
them messier the way NeRF exports are (points through the surface thickness, uneven density, holes on
the undersides, crop points leaking onto touching leaves, floaters). Two mask degradations apply to every
split, blender-dev included: ``masks-x2`` upsamples every mask twofold (nearest; the cameras scaled alike, so
480x360 cases read as 960x720 ones with footprints and boundary noise twice as many pixels across) and
``masks-every5`` keeps the masks of every fifth view only (sparse masks, as on held-out scenes masked on every
fifth view).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import open3d as o3d
from PIL import Image
from scipy.spatial import cKDTree

from cropnerf_ns.outputs.atomic import write_text_atomic
from cropnerf_ns.counting import TUNABLE, VARIANTS, CountingConfig, count_instances
from cropnerf_ns.counting.config import FRACTIONS
from cropnerf_ns.data import load_scene
from cropnerf_ns.data.normalisation import normalisation_scale
from cropnerf_ns.synthetic import MASK_NOISE_PRESETS, SceneConfig, apply_mask_noise, generate_scene, read_points
from cropnerf_ns.synthetic.generate import VISIBILITY_FILE, read_visibility
from cropnerf_ns.synthetic.votes import voted_crop

PRESETS = ("clean", "moderate", "severe", "oversplit", "realistic", "realistic-severe")
DEFAULT_PRESETS = PRESETS[:5]
"""Presets counted unless ``--presets`` says otherwise (``realistic-severe`` only when asked for)."""
VOTED = ("realistic", "realistic-severe")
"""Presets whose crop cloud is the scene cloud voted crop by their masks, as an export labels it."""
DEGRADATIONS = {
    "none": "ground-truth surfaces",
    "nerf": "NeRF-like",
    "masks-x2": "ground-truth surfaces, masks upsampled x2",
    "masks-every5": "ground-truth surfaces, every 5th view masked",
}
"""Name -> how the clouds and masks are given (``nerf`` needs a generated scene's instance ids)."""
BLENDER_DEV = Path(__file__).resolve().parents[2] / "shared" / "data" / "blender-dev"


@dataclass(frozen=True)
class Spec:
    """A generated scene of a split."""

    name: str
    split: str
    config: SceneConfig


DEV_SPECS = (
    Spec("dev-cotton-11", "dev", SceneConfig(crop="cotton", seed=11)),
    Spec("dev-cotton-12", "dev", SceneConfig(crop="cotton", seed=12, width=480, height=360, num_views=90)),
    Spec("dev-cotton-13", "dev", SceneConfig(crop="cotton", seed=13, max_cluster_size=4, leaf_density=1.5)),
    Spec("dev-apple-11", "dev", SceneConfig(crop="apple", seed=11)),
    Spec("dev-pear-11", "dev", SceneConfig(crop="pear", seed=11, camera_path="ring")),
    Spec("dev-generic-11", "dev", SceneConfig(crop="generic", seed=11, num_instances=30, camera_path="hemisphere")),
    Spec("dev-generic-12", "dev", SceneConfig(crop="generic", crop_shape="elongated", seed=12)),
    Spec("dev-apple-tree-11", "dev", SceneConfig(crop="apple", plant="tree", seed=11)),
)
TEST_SPECS = (
    Spec("test-cotton-901", "test", SceneConfig(crop="cotton", seed=901, width=480, height=360, num_views=90)),
    Spec("test-cotton-902", "test", SceneConfig(crop="cotton", seed=902, max_cluster_size=4, clustered_fraction=0.7)),
    Spec("test-cotton-903", "test", SceneConfig(crop="cotton", seed=903, width=960, height=720, num_views=40)),
    Spec("test-apple-901", "test", SceneConfig(crop="apple", seed=901, width=480, height=360, num_views=90)),
    Spec("test-pear-901", "test", SceneConfig(crop="pear", seed=901, leaf_density=1.5)),
    Spec("test-generic-901", "test", SceneConfig(crop="generic", crop_shape="lobed", seed=901, camera_model="OPENCV")),
    Spec("test-pear-tree-901", "test", SceneConfig(crop="pear", plant="tree", seed=901)),
    Spec("test-apple-tree-901", "test", SceneConfig(crop="apple", plant="tree", seed=901, width=480, height=360,
                                                    num_views=90)),
)
REALISTIC_TEST_SPECS = (
    Spec("test-real-cotton-1001", "test-realistic", SceneConfig(crop="cotton", seed=1001)),
    Spec("test-real-cotton-1002", "test-realistic", SceneConfig(crop="cotton", seed=1002, camera_path="ring")),
    Spec("test-real-cotton-1003", "test-realistic", SceneConfig(crop="cotton", seed=1003, width=480, height=360,
                                                                num_views=90, leaf_density=1.3)),
    Spec("test-real-apple-1001", "test-realistic", SceneConfig(crop="apple", seed=1001)),
    Spec("test-real-pear-1001", "test-realistic", SceneConfig(crop="pear", seed=1001, camera_path="hemisphere")),
    Spec("test-real-generic-1001", "test-realistic", SceneConfig(crop="generic", seed=1001, num_instances=25)),
    Spec("test-real-apple-tree-1001", "test-realistic", SceneConfig(crop="apple", plant="tree", seed=1001)),
)
"""Frozen split of the realistic presets (fixed on 2026-12-22 before its first run; no decision looks at it)."""
SENSITIVITY_CASES = ("dev-cotton-11", "dev-pear-11", "cotton_61_moderate", "pear_81_moderate")
"""Scenes of the sensitivity and size-scale sweeps (moderate masks)."""


@dataclass
class Case:
    """One scene ready to count: its clouds, cameras, masks per preset and the truth."""

    name: str
    split: str
    truth: int
    crop: np.ndarray
    env: np.ndarray
    cameras: list
    masks: dict
    scale: float
    crops: dict = field(default_factory=dict)
    """Preset -> its own crop cloud where it has one (the voted presets); others count ``crop``."""


def blender_cases() -> list[tuple[str, str]]:
    """(name, preset) of every points-mode case of the independent Blender renders (blender-dev)."""
    if not BLENDER_DEV.is_dir():
        return []
    out = []
    for folder in sorted(p for p in BLENDER_DEV.iterdir() if (p / "crop.ply").is_file()):
        out.append((folder.name, preset_of(folder.name)))
    return out


def load_blender(name: str, degradation: str = "none") -> Case:
    folder = BLENDER_DEV / name
    scene = load_scene(folder)
    views = scene.masked_views
    preset = preset_of(name)
    poses = np.stack([v.camera.camera_to_world for v in scene.views])
    return degraded_masks(Case(
        name=name, split="blender-dev", truth=json.loads((folder / "gt.json").read_text())["count"],
        crop=np.asarray(o3d.io.read_point_cloud(str(folder / "crop.ply")).points),
        env=np.asarray(o3d.io.read_point_cloud(str(folder / "env.ply")).points),
        cameras=[v.camera for v in views], masks={preset: [v.load_mask for v in views]},
        scale=normalisation_scale(poses, scene.metadata),
    ), degradation)


def degraded_masks(case: Case, degradation: str) -> Case:
    """``case`` with the mask degradation applied (``masks-x2``, ``masks-every5``); others return it as is."""
    if degradation == "masks-every5":
        keep = range(0, len(case.cameras), 5)
        return replace(case, cameras=[case.cameras[j] for j in keep],
                       masks={p: [m[j] for j in keep] for p, m in case.masks.items()})
    if degradation == "masks-x2":
        def upsampled(mask) -> Callable[[], np.ndarray]:
            return lambda: np.repeat(np.repeat(mask() if callable(mask) else mask, 2, axis=0), 2, axis=1)
        return replace(case, cameras=[c.scaled(2.0) for c in case.cameras],
                       masks={p: [upsampled(m) for m in ms] for p, ms in case.masks.items()})
    return case


def ensure_scene(cache: Path, spec: Spec) -> Path:
    root = cache / spec.name
    if not (root / "ground_truth.json").is_file() or not (root / VISIBILITY_FILE).is_file():
        generate_scene(root, spec.config, overwrite=True)  # scenes cached before visibility was written are redone
    return root


def load_generated(cache: Path, spec: Spec, presets: tuple[str, ...], degradation: str) -> Case:
    root = ensure_scene(cache, spec)
    scene = load_scene(root)
    crop, crop_inst = read_points(root / "ground_truth" / "crop_points.ply")
    env, env_inst = read_points(root / "ground_truth" / "scene_points.ply")
    names = [v.image_path.name for v in scene.views]
    exact = [np.asarray(Image.open(root / "ground_truth" / "instances" / n), dtype=np.int32) for n in names]
    if any(MASK_NOISE_PRESETS[p].needs_visibility or MASK_NOISE_PRESETS[p].needs_leaves for p in presets):
        visible = read_visibility(root)
        leaves = [np.asarray(Image.open(root / "ground_truth" / "leaves" / n)) > 0 for n in names]
    else:
        visible, leaves = [None] * len(exact), [None] * len(exact)
    masks = {
        p: exact if p == "clean" else [
            apply_mask_noise(m, MASK_NOISE_PRESETS[p], np.random.default_rng([spec.config.seed, j, k + 1]),
                             visible[j], leaves[j])
            for j, m in enumerate(exact)
        ]
        for k, p in enumerate(PRESETS) if p in presets
    }
    if degradation == "nerf":
        crop, env = nerf_like(crop, crop_inst, env, env_inst, spec.config.seed)
    poses = np.stack([v.camera.camera_to_world for v in scene.views])
    case = degraded_masks(Case(
        name=spec.name, split=spec.split, truth=json.loads((root / "ground_truth.json").read_text())["count"],
        crop=crop, env=env, cameras=[v.camera for v in scene.views], masks=masks,
        scale=normalisation_scale(poses, scene.metadata),
    ), degradation)
    case.crops = {p: env[voted_crop(env, case.cameras, ms)] for p, ms in case.masks.items() if p in VOTED}
    return case


def nerf_like(
    crop: np.ndarray, inst: np.ndarray, env: np.ndarray, env_inst: np.ndarray, seed: int, spacing: float = 0.004
) -> tuple[np.ndarray, np.ndarray]:
    """Crop and environment clouds degraded the way NeRF exports are (seeded by the scene)."""
    rng = np.random.default_rng([seed, 777])
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    phase = rng.uniform(0, 2 * np.pi)
    keep_p = 0.35 + 0.65 * (0.5 + 0.5 * np.sin(2 * np.pi * (crop @ u) / 0.25 + phase))  # uneven density
    centres = np.zeros((inst.max() + 1, 3))
    np.add.at(centres, inst, crop)
    centres /= np.maximum(np.bincount(inst, minlength=len(centres)), 1)[:, None]
    rel = crop - centres[inst]
    underside = rel[:, 2] < -0.5 * np.linalg.norm(rel, axis=1).mean()
    keep_p = np.where(underside, 0.25 * keep_p, keep_p)  # holes where views are rare
    crop = crop[rng.random(len(crop)) < keep_p]
    non_crop = env[env_inst == 0]
    dist, _ = cKDTree(crop).query(non_crop, distance_upper_bound=2.5 * spacing)
    leaks = non_crop[(dist < np.inf) & (rng.random(len(non_crop)) < 0.4)]  # crop leaking onto touching leaves
    lo, hi = crop.min(axis=0), crop.max(axis=0)
    scattered = rng.uniform(lo, hi, (len(crop) // 200, 3))
    clumps = rng.uniform(lo, hi, (8, 1, 3)) + rng.normal(scale=1.5 * spacing, size=(8, 20, 3))
    crop = np.concatenate([crop, leaks, scattered, clumps.reshape(-1, 3)])
    crop = crop + rng.normal(scale=0.6 * spacing, size=crop.shape)  # thickness
    env = env + rng.normal(scale=0.6 * spacing, size=env.shape)
    env = np.concatenate([env, rng.uniform(env.min(axis=0), env.max(axis=0), (len(env) // 500, 3)), crop])
    return crop, env


def run_case(task: tuple) -> list[dict]:
    """Every (preset, config) count of one case; configs are (name, CountingConfig, diameter factor or None)."""
    cache, kind, spec, presets, degradation, configs = task
    if kind == "blender":
        case = load_blender(spec, degradation)
    else:
        case = load_generated(Path(cache), spec, presets, degradation)
    rows = []
    for preset, masks in case.masks.items():
        estimated = None
        crop = case.crops.get(preset, case.crop)
        for name, config, factor in configs:
            if factor is not None:
                if estimated is None:
                    estimated = count_instances(crop, case.env, case.cameras, masks, config, case.scale)
                config = replace(config, instance_diameter=factor * estimated.diameter_passes[0])
            start = time.perf_counter()
            result = count_instances(crop, case.env, case.cameras, masks, config, case.scale)
            rows.append(dict(scene=case.name, split=case.split, preset=preset, degradation=degradation,
                             config=name, truth=case.truth, count=result.count,
                             diameter=result.instance_diameter, elongation=result.elongation,
                             seconds=time.perf_counter() - start))
    return rows


def summarise(rows: list[dict]) -> dict:
    """MAPE %, RMSE, mean signed error % and n, grouped by (split, degradation, preset, config)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["split"], r["degradation"], r["preset"], r["config"]), []).append(r)
    out = {}
    for key, rs in groups.items():
        t = np.array([r["truth"] for r in rs], float)
        c = np.array([r["count"] for r in rs], float)
        out[key] = (100 * np.mean(np.abs(c - t) / t), float(np.sqrt(np.mean((c - t) ** 2))),
                    100 * np.mean((c - t) / t), len(rs))
    return out


def table(rows: list[dict], names: list[str]) -> str:
    """Markdown tables: MAPE % (RMSE) [bias %] per split and degradation, a row per config."""
    stats = summarise(rows)
    lines = []
    for split in ("dev", "blender-dev", "test", "test-realistic"):
        for degradation in DEGRADATIONS:
            cells = {k: v for k, v in stats.items() if k[0] == split and k[1] == degradation}
            if not cells:
                continue
            presets = [p for p in PRESETS if any(k[2] == p for k in cells)]
            n = {p: max(v[3] for k, v in cells.items() if k[2] == p) for p in presets}
            lines += ["", f"**{split}** scenes, clouds: {DEGRADATIONS[degradation]}"
                      " | MAPE % (RMSE) [bias %]", "",
                      "| config | " + " | ".join(f"{p} (n={n[p]})" for p in presets) + " |",
                      "|---|" + "---|" * len(presets)]
            for name in names:
                row = [f"{v[0]:.1f} ({v[1]:.1f}) [{v[2]:+.1f}]" if (v := cells.get((split, degradation, p, name)))
                       else "" for p in presets]
                lines.append(f"| {name} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def sweep_table(rows: list[dict], names: list[str]) -> str:
    """Per config: mean and largest count change % against ``cropnerf+`` (the default), over the sweep's cases."""
    base = {(r["scene"], r["preset"]): r["count"] for r in rows if r["config"] == "cropnerf+"}
    lines = ["| config | mean change % | largest change % | MAPE % |", "|---|---|---|---|"]
    for name in names:
        rs = [r for r in rows if r["config"] == name]
        change = [100 * (r["count"] - base[(r["scene"], r["preset"])]) / max(base[(r["scene"], r["preset"])], 1)
                  for r in rs]
        mape = 100 * np.mean([abs(r["count"] - r["truth"]) / r["truth"] for r in rs])
        worst = max(change, key=abs)
        lines.append(f"| {name} | {np.mean(np.abs(change)):.1f} | {worst:+.1f} | {mape:.1f} |")
    return "\n".join(lines)


def case_table(rows: list[dict], names: list[str]) -> str:
    """Per case (scene and preset): the truth, and the count (diameter used) of every config."""
    cases = sorted({(r["scene"], r["preset"], r["truth"]) for r in rows})
    by = {(r["scene"], r["preset"], r["config"]): r for r in rows}
    lines = ["| case | truth | " + " | ".join(names) + " |", "|---|---:|" + "---|" * len(names)]
    for scene, preset, truth in cases:
        cells = [f"{r['count']} ({r['diameter']:.3f})" if (r := by.get((scene, preset, n))) else "" for n in names]
        lines.append(f"| {scene} {preset} | {truth} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


ABLATIONS: tuple[tuple[str, dict], ...] = (
    ("no size check", dict(size_passes=1)),
    ("no size probe", dict(size_probe=0.999)),
    ("no span limit", dict(max_span=1e6)),
    ("no mask support", dict(min_support=0.0, min_disagreement=0.0)),
    ("no ownership", dict(min_ownership=0.0, min_seen_area=0.0)),
    ("no shape cuts", dict(max_elongation=1e6)),
    ("no sliver drop", dict(min_instance_points=0.0)),
)
"""``--ablation``: each step of ``cropnerf+`` switched off in turn by the fields that turn it off (the probe
at 0.999 of the size settled on, the same partition; mask support both drops no community and joins none)."""


def sweep_configs(
    kind: str, parameters: Sequence[str] = TUNABLE
) -> list[tuple[str, CountingConfig, float | None]]:
    """``sensitivity``: each of ``parameters`` at 0.7 and 1.3 times its default; ``size``: the estimated
    diameter replaced by 0.5 .. 2 times itself (then checked and corrected as always); ``curve``: one
    partition at each of 0.5 .. 2 times the estimate, no correction (how steep the count is in the size)."""
    default = CountingConfig()
    configs = [("cropnerf+", default, None)]
    if kind == "size":
        return configs + [(f"diameter x{f}", default, f) for f in (0.5, 0.7, 1.4, 2.0)]
    if kind == "curve":
        fixed = replace(default, size_passes=1)
        return configs + [(f"fixed x{f}", fixed, f) for f in (0.5, 0.7, 0.85, 1.0, 1.2, 1.4, 2.0)]
    for name in parameters:
        value = getattr(default, name)
        for f in (0.7, 1.3):
            moved = type(value)(round(value * f)) if isinstance(value, int) else value * f
            if name in FRACTIONS:
                moved = min(moved, 1.0)
            configs.append((f"{name} x{f}", replace(default, **{name: moved}), None))
    return configs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache-dir", type=Path, default=Path.home() / ".cache" / "cropnerf_ns" / "scenes")
    parser.add_argument("--splits", nargs="+", default=["dev", "blender-dev"],
                        choices=("dev", "blender-dev", "test", "test-realistic"))
    parser.add_argument("--variants", nargs="+", default=["cropnerf+", "full", "baseline"], choices=VARIANTS)
    parser.add_argument("--presets", nargs="+", choices=PRESETS,
                        help="mask presets (default: all but realistic-severe; sweeps: moderate)")
    parser.add_argument("--degradations", nargs="+", default=["none"], choices=tuple(DEGRADATIONS),
                        help="how clouds and masks are given (nerf: generated scenes only)")
    parser.add_argument("--scenes", nargs="*", help="only these scene or case names")
    sweep = parser.add_mutually_exclusive_group()
    sweep.add_argument("--sensitivity", action="store_true", help="each parameter at 0.7 and 1.3 x its default")
    sweep.add_argument("--size-scale", action="store_true", help="the estimated diameter x 0.5, 0.7, 1.4, 2")
    sweep.add_argument("--size-curve", action="store_true",
                       help="one partition at 0.5 .. 2 x the estimated diameter, no size correction")
    sweep.add_argument("--ablation", action="store_true",
                       help="cropnerf+ and each of its steps switched off in turn, on the splits and presets given")
    parser.add_argument("--parameters", nargs="+", choices=TUNABLE, default=list(TUNABLE), metavar="NAME",
                        help="--sensitivity: only these CountingConfig fields (default: every tunable one)")
    parser.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE",
                        help="override CountingConfig fields for every config (e.g. max_span=1.8)")
    add_output_arguments(parser)
    args = parser.parse_args()

    overrides = {k: type(getattr(CountingConfig(), k))(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    sweeping = args.sensitivity or args.size_scale or args.size_curve
    if sweeping:
        configs = sweep_configs("size" if args.size_scale else "curve" if args.size_curve else "sensitivity",
                                args.parameters)
        names = args.scenes or list(SENSITIVITY_CASES)
        presets, degradations = tuple(args.presets or ("moderate",)), ["none"]
    else:
        configs = [(v, CountingConfig(variant=v), None) for v in args.variants]
        if args.ablation:
            configs = [("cropnerf+", CountingConfig(), None)] + [(n, CountingConfig(**c), None) for n, c in ABLATIONS]
        names = args.scenes
        presets, degradations = tuple(args.presets or DEFAULT_PRESETS), args.degradations
    configs = [(n, replace(c, **overrides), f) for n, c, f in configs]
    specs = [s for s in DEV_SPECS + TEST_SPECS + REALISTIC_TEST_SPECS
             if (s.split in args.splits or args.scenes) and (not names or s.name in names)]
    blender = [n for n, p in blender_cases() if ("blender-dev" in args.splits or args.scenes)
               and (not names or n in names) and p in presets]
    if "blender-dev" in args.splits and not BLENDER_DEV.is_dir():
        print(f"warning: {BLENDER_DEV} not found (it lies beside the repository, in shared/data); "
              "the blender-dev split is skipped", file=sys.stderr)
    start = time.perf_counter()
    for spec in specs:  # render missing scenes first, one at a time (rendering uses both cores)
        ensure_scene(args.cache_dir, spec)
    tasks = [(str(args.cache_dir), "generated", s, split_presets(s.split, presets), d, configs)
             for s in specs for d in degradations if split_presets(s.split, presets)]
    tasks += [(str(args.cache_dir), "blender", n, presets, d, configs) for n in blender for d in degradations
              if d != "nerf"]
    if not tasks:
        parser.error("no scene or case matches the --splits, --presets and --scenes given")
    rows = map_cases(run_case, tasks, args.workers, lambda r: f"{r['split']:12s} {r['scene']:24s} {r['preset']:9s} "
                     f"{r['config']:28s} truth {r['truth']:4d} count {r['count']:4d}")
    config_names = [n for n, _, _ in configs]
    text = sweep_table(rows, config_names) if sweeping else table(rows, config_names)
    if args.ablation:
        text += "\n\nCount change against cropnerf+ over every case above:\n\n" + sweep_table(rows, config_names)
    if args.size_scale or args.size_curve:
        text = case_table(rows, config_names) + "\n\n" + text
    footer = (f"\n\n{len(rows)} counts over {len(specs) + len(blender)} scenes in {time.perf_counter() - start:.0f} s "
              f"(mean {np.mean([r['seconds'] for r in rows]):.1f} s per count)")
    write_results(args, "counting_accuracy.py", text + footer, rows)


def map_cases(work: Callable[[tuple], list], tasks: list[tuple], workers: int, line: Callable[[object], str]) -> list:
    """``work`` over ``tasks`` in ``workers`` processes, printing ``line(row)`` for every row as it comes."""
    rows: list = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for part in pool.map(work, tasks):
            rows.extend(part)
            for row in part:
                print(line(row), flush=True)
    return rows


def split_presets(split: str, presets: tuple[str, ...]) -> tuple[str, ...]:
    """The presets of ``presets`` a split counts: ``test-realistic`` the voted ones only, ``test`` the others
    (the presets it was frozen with), ``dev`` all."""
    if split == "test-realistic":
        return tuple(p for p in presets if p in VOTED)
    if split == "test":
        return tuple(p for p in presets if p not in VOTED)
    return presets


def preset_of(case: str) -> str:
    """The mask preset of a blender-dev case: its name's suffix (``rgb_cotton_42_moderate`` is moderate)."""
    return next((p for p in PRESETS if case.endswith(p)), "moderate")


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--output`` and ``--json``, shared by the benchmarks that count many cases."""
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--output", type=Path, help="also write the tables (markdown) to this file")
    parser.add_argument("--json", type=Path, help="also write every count to this file")


def write_results(args: argparse.Namespace, script: str, text: str, records: list[dict]) -> None:
    """Print ``text``; write it (headed by the command that made it) to ``--output`` and ``records`` to ``--json``."""
    print(text)
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        command = " ".join(["python", f"benchmarks/{script}", *sys.argv[1:]])
        write_text_atomic(args.output, f"`{command}`\n\n{text}\n")
    if args.json:
        write_text_atomic(args.json, json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
