"""Accuracy on NeRF clouds, the full path: generate, train the CPU preset, export, count; beside points mode.

For every scene: ``cropnerf-synth``-style generation (or an existing scene
with ``--scene``), ``ns-train cropnerf-cpu`` (seeded, no viewer),
``ns-cropcount --load-config`` (the model's own clouds), and
``ns-cropcount`` in points mode on the scene's reference clouds (perfect
surface samples) with the same masks, so the cost of NeRF clouds over
perfect clouds shows row by row. Reports per scene and path the true and
predicted count and the centroid precision, recall and F1 (Hungarian
matching to the true centres, a match within one radius), and the MAPE per
path; and, for the NeRF path, the held-out crop IoU against the scene's
masks (what ``ns-eval`` reports), against exact masks (the generator's
``ground_truth/instances``; for blender-dev scenes, proxies rendered from the
true clouds by ``exact_masks.py``) and the exact masks' own IoU against the
scene's (what a model that rendered the true crops exactly would score as the
first), from ``heldout_iou.py``; scenes with neither source get no IoU. Writes
``nerf_accuracy.md`` and ``nerf_accuracy.json`` into ``--results`` (default
``benchmarks/results``).

    python benchmarks/nerf_accuracy.py --work /tmp/nerf-accuracy                     # the seven generated scenes
    python benchmarks/nerf_accuracy.py --work /tmp/nerf-accuracy --only cotton-20 apple
    python benchmarks/nerf_accuracy.py --work /tmp/nerf-accuracy --only none \\
        --scene $BLENDER_DEV/rgb_cotton_42_moderate        # an existing scene (blender-dev's RGB scene)
    python benchmarks/nerf_accuracy.py --work /tmp/nerf-accuracy-cf25 --only cotton-20 \\
        --train-args="--pipeline.datamanager.pixel-sampler.crop-fraction 0.25"         # a preset option changed

Each CPU training run takes about ten minutes on 2 cores; finished runs in
``--work`` are reused.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from cropnerf_ns.outputs.atomic import write_json_atomic, write_text_atomic
from cropnerf_ns.export.scoring import centroid_scores
from cropnerf_ns.synthetic import SceneConfig, generate_scene

BIN = Path(sys.executable).parent
HERE = Path(__file__).resolve().parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
"""One thread per process: nerfstudio's data process and the trainer share 2 cores."""


@dataclass(frozen=True)
class Spec:
    name: str
    config: SceneConfig


def scene_specs() -> list[Spec]:
    """Cotton plants of different boll counts and sizes, an apple and a pear plant (moderate masks), and the
    default cotton plant with exact and with severe masks. Seeds differ from the default scene's."""
    cotton = SceneConfig(mask_noise="moderate", seed=101)
    return [
        Spec("cotton-20", cotton),
        Spec("cotton-12-large", replace(cotton, num_instances=12, crop_diameter=0.055, seed=102)),
        Spec("cotton-30-small", replace(cotton, num_instances=30, crop_diameter=0.035, seed=103)),
        Spec("apple", replace(cotton, crop="apple", num_instances=12, seed=104)),
        Spec("pear", replace(cotton, crop="pear", num_instances=10, seed=105)),
        Spec("cotton-20-exact", replace(cotton, mask_noise="clean")),
        Spec("cotton-20-severe", replace(cotton, mask_noise="severe")),
    ]


def run(args: list[str], cwd: Path, log: Path, timeout: float) -> float:
    """Run a command of this environment, its output into ``log``; seconds taken (exits on failure)."""
    start = time.perf_counter()
    with log.open("w") as out:
        done = subprocess.run([str(BIN / args[0]), *args[1:]], cwd=cwd, stdout=out, stderr=subprocess.STDOUT,
                              env=ENV, timeout=timeout)
    if done.returncode != 0:
        sys.exit(f"error: {' '.join(args)} failed; see {log}")
    return time.perf_counter() - start


def truth_of(scene: Path) -> tuple[int, np.ndarray, np.ndarray]:
    """True count, centres (M, 3) and radii (M,): ``ground_truth.json`` (generator) or ``gt.json`` (blender-dev)."""
    if (scene / "ground_truth.json").is_file():
        gt = json.loads((scene / "ground_truth.json").read_text())
        items = gt["instances"]
        return gt["count"], np.array([i["center"] for i in items]), np.array([i["diameter"] / 2 for i in items])
    gt = json.loads((scene / "gt.json").read_text())
    items = gt["fruits"]
    return gt["count"], np.array([i["center"] for i in items]), np.array([i["radius"] for i in items])


def reference_clouds(scene: Path) -> tuple[Path, Path] | None:
    """The scene's perfect clouds for points mode (generator or blender-dev layout), if it has them."""
    for crop, env in (("ground_truth/crop_points.ply", "ground_truth/scene_points.ply"), ("crop.ply", "env.ply")):
        if (scene / crop).is_file() and (scene / env).is_file():
            return scene / crop, scene / env
    return None


def heldout_scores(scene: Path, folder: Path, config: Path) -> dict:
    """``heldout_iou.py``'s result for the run of ``config`` ({} for a scene without exact masks or true clouds),
    kept in ``folder`` until the run is trained again or its exact masks change."""
    exact = scene / "ground_truth" / "instances"
    if not exact.is_dir():
        if not ((scene / "crop.ply").is_file() and (scene / "env.ply").is_file()):
            return {}
        exact = folder / "exact_masks"
        if not exact.is_dir():  # rendered aside, then moved: a run stopped half-way leaves no partial folder here
            partial = folder / "exact_masks.partial"
            shutil.rmtree(partial, ignore_errors=True)
            run(["python", str(HERE / "exact_masks.py"), str(scene), str(partial)], folder, folder / "exact_masks.log", 1800)
            partial.rename(exact)
    result = folder / "heldout_iou.json"
    inputs = [*(config.parent / "nerfstudio_models").glob("step-*.ckpt"), *exact.glob("*.png")]
    if result.is_file() and result.stat().st_mtime > max(p.stat().st_mtime for p in inputs):
        cached = json.loads(result.read_text())
        if cached.get("exact_masks") == str(exact) and all(key in cached for key in IOU_KEYS):
            return cached
    run(["python", str(HERE / "heldout_iou.py"), "--load-config", str(config), "--exact-masks", str(exact), "--json",
         str(result)], folder, folder / "heldout_iou.log", 3600)
    return json.loads(result.read_text())


def evaluate(name: str, scene: Path, work: Path, train_args: list[str]) -> list[dict]:
    """Train (the preset, ``train_args`` appended), count both ways and score one scene; one row per path."""
    folder = work / name
    folder.mkdir(parents=True, exist_ok=True)
    config = folder / "outputs" / scene.name / "cropnerf-cpu" / "run" / "config.yml"
    train_s = 0.0
    if not list((config.parent / "nerfstudio_models").glob("step-*.ckpt")):
        train_s = run(["ns-train", "cropnerf-cpu", "--data", str(scene), "--vis", "tensorboard", "--output-dir",
                       "outputs", "--timestamp", "run", "--machine.seed", "0", *train_args],
                      folder, folder / "train.log", 7200)
    count_s = run(["ns-cropcount", "--load-config", str(config), "--output-dir", str(folder / "nerf")], folder,
                  folder / "count_nerf.log", 3600)
    paths = [("NeRF (--load-config)", folder / "nerf", train_s, count_s)]
    reference = reference_clouds(scene)
    if reference is not None:
        points_s = run(["ns-cropcount", "--data", str(scene), "--crop-cloud", str(reference[0]), "--env-cloud",
                        str(reference[1]), "--output-dir", str(folder / "points")], folder, folder / "count_points.log", 3600)
        paths.append(("reference clouds (points mode)", folder / "points", 0.0, points_s))
    iou = heldout_scores(scene, folder, config)
    true_count, centres, radii = truth_of(scene)
    rows = []
    for path, out, train_time, count_time in paths:
        result = json.loads((out / "count.json").read_text())
        predicted = np.array([i["centroid"] for i in result["instances"]]).reshape(-1, 3)
        precision, recall, f1 = centroid_scores(predicted, centres, radii)
        rows.append({"scene": name, "path": path, "true": true_count, "pred": result["count"],
                     "ape": abs(result["count"] - true_count) / max(true_count, 1), "precision": precision,
                     "recall": recall, "f1": f1, "train_s": round(train_time), "count_s": round(count_time),
                     **({k: iou[k] for k in IOU_KEYS} if out.name == "nerf" and iou else {})})
        print(f"{name:<20} {path:<32} true {true_count:>3} pred {result['count']:>3}  P {precision:.2f} R {recall:.2f}"
              f" F1 {f1:.2f}  ({train_time:.0f} s training, {count_time:.0f} s counting)", flush=True)
    return rows


IOU_KEYS = ("iou_masks", "iou_exact", "iou_perfect", "psnr")


def _value(row: dict, key: str) -> str:
    value = row.get(key)
    return "" if value is None else f"{value:.2f}" if key == "psnr" else f"{value:.3f}"


def write_results(rows: list[dict], results: Path, command: str) -> None:
    lines = ["# Accuracy on NeRF clouds (CPU preset) beside points mode on the reference clouds", "",
             f"Command: `{command}`", "",
             "Held-out crop IoU (NeRF path; probability > 0.5, pooled over nerfstudio's held-out views): against the"
             " scene's masks (`ns-eval`), against exact masks, and the exact masks against the scene's (what a model"
             " that rendered the true crops exactly would score as the first).", "",
             "| scene | path | true | pred | F1 | precision | recall | IoU masks | IoU exact | perfect model | PSNR (dB) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['path']} | {r['true']} | {r['pred']} | {r['f1']:.2f} | {r['precision']:.2f}"
                     f" | {r['recall']:.2f} | " + " | ".join(_value(r, k) for k in IOU_KEYS) + " |")
    lines += ["", "| path | MAPE % | mean F1 | mean IoU masks | mean IoU exact | scenes |", "|---|---|---|---|---|---|"]
    for path in dict.fromkeys(r["path"] for r in rows):
        sub = [r for r in rows if r["path"] == path]
        scored = {k: [r[k] for r in sub if r.get(k) is not None] for k in IOU_KEYS[:2]}
        means = {k: float(np.mean(v)) if v else None for k, v in scored.items()}
        lines.append(f"| {path} | {100 * np.mean([r['ape'] for r in sub]):.1f} | {np.mean([r['f1'] for r in sub]):.2f}"
                     f" | {_value(means, 'iou_masks')} | {_value(means, 'iou_exact')} | {len(sub)} |")
    write_text_atomic(results / "nerf_accuracy.md", "\n".join(lines) + "\n")
    write_json_atomic(results / "nerf_accuracy.json", {"command": command, "rows": rows})
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True, help="folder for scenes, runs and counts (reused)")
    parser.add_argument("--only", nargs="+", help="generated scenes to run (names of scene_specs(); 'none' for none)")
    parser.add_argument("--scene", type=Path, nargs="*", default=[], help="existing scenes to add")
    parser.add_argument("--results", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--train-args", default="",
                        help="ns-train options appended to the preset's, one string (--train-args=\"...\");"
                             " use a --work of their own")
    args = parser.parse_args()
    train_args = shlex.split(args.train_args)
    specs = [s for s in scene_specs() if args.only is None or s.name in args.only]
    rows = []
    for spec in specs:
        scene = args.work / "scenes" / spec.name
        if not (scene / "ground_truth.json").is_file():
            generate_scene(scene, spec.config, overwrite=True)
        rows += evaluate(spec.name, scene, args.work.absolute(), train_args)
    for scene in args.scene:
        rows += evaluate(scene.name, scene.absolute(), args.work.absolute(), train_args)
    write_results(rows, args.results, "python benchmarks/nerf_accuracy.py " + shlex.join(sys.argv[1:]))


if __name__ == "__main__":
    main()
