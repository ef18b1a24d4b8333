"""Counting error against the number of masked views on the full path: train, ``--load-config``, count.

    python benchmarks/sparse_masks_nerf.py --work /tmp/sparse-nerf                 # N = 5, 10, 20, 40 and all
    python benchmarks/sparse_masks_nerf.py --work /tmp/sparse-nerf --views 5 20    # a part (runs are reused)
    python benchmarks/sparse_masks_nerf.py --work DIR --scenes --blender-dev rgb_cotton_42_moderate --views 10 20 all

The scenes are those of ``sparse_masks.py`` (:data:`sparse_masks.SPECS`: the generator filmed along the
real capture path, 147 views at 320x240), generated with the generator's own mask noise. For each N, a copy
of the scene keeps the instance masks of the N views ``cropnerf-pick-views`` picks and drops the others
(images and ground truth are linked, not copied); that copy is a user's scene with N labelled views. Each
copy is then run as in ``nerf_accuracy.py``: ``ns-train cropnerf-cpu`` on all 147 images with masks on N,
``ns-cropcount --load-config`` (the model's clouds, the N masks), and points mode on the reference clouds
with the same N masks. ``--blender-dev`` adds RGB scenes of the blender-dev set (another renderer, its own
masks), copied the same way. Writes ``sparse_masks_nerf.md`` and ``.json`` into ``--results``, merging rows of
earlier runs of other N or scenes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from counting_accuracy import BLENDER_DEV
from nerf_accuracy import evaluate
from sparse_masks import SPECS

from cropnerf_ns.outputs.atomic import write_json_atomic, write_text_atomic
from cropnerf_ns.cli.pick_views import pick_views
from cropnerf_ns.data import load_scene
from cropnerf_ns.data.scene import MASKS_DIR
from cropnerf_ns.synthetic import MASK_NOISE_PRESETS, generate_scene

VIEW_COUNTS = (5, 10, 20, 40)


def masked_copy(scene: Path, n: int | None, folder: Path) -> Path:
    """``folder``: ``scene`` with the masks of the N picked views only (all masks when ``n`` is None)."""
    if (folder / "transforms.json").is_file():
        return folder
    loaded = load_scene(scene)
    keep = range(len(loaded.views)) if n is None else pick_views(loaded, n)
    staging = folder.parent / f".{folder.name}.partial"
    shutil.rmtree(staging, ignore_errors=True)
    (staging / MASKS_DIR).mkdir(parents=True)
    for entry in scene.iterdir():
        if entry.name not in (MASKS_DIR, "transforms.json"):
            (staging / entry.name).symlink_to(entry.absolute())
    shutil.copy2(scene / "transforms.json", staging / "transforms.json")
    for index in keep:
        mask = loaded.views[index].mask_path
        shutil.copy2(mask, staging / MASKS_DIR / mask.name)
    staging.rename(folder)
    return folder


def write_results(rows: list[dict], results: Path) -> None:
    """Markdown table (count and F1 per N, per path) and the rows as JSON (each row names its command)."""
    columns = [str(n) for n in sorted({r["views"] for r in rows if r["views"] != "all"})] + ["all"]
    commands = "; ".join(f"`{c}`" for c in dict.fromkeys(r["command"] for r in rows))
    lines = ["# Counting against the number of masked views, full path (CPU preset) beside points mode", "",
             f"Commands (rows merged; finished runs are reused): {commands}", "",
             "Count (centroid F1) with masks on N views picked by cropnerf-pick-views (of 147 along the real "
             "capture path; of its own views for a blender-dev scene):", "",
             "| scene | path | true | " + " | ".join(f"N = {c}" for c in columns) + " |",
             "|---|---|---|" + "---|" * len(columns)]
    for scene, path in dict.fromkeys((r["scene"], r["path"]) for r in rows):
        found = {str(r["views"]): r for r in rows if (r["scene"], r["path"]) == (scene, path)}
        true = next(iter(found.values()))["true"]
        cells = [f"{found[c]['pred']} ({found[c]['f1']:.2f})" if c in found else "" for c in columns]
        lines.append(f"| {scene} | {path} | {true} | " + " | ".join(cells) + " |")
    lines += ["", "| path | " + " | ".join(f"MAPE % N = {c}" for c in columns) + " |", "|---|" + "---|" * len(columns)]
    for path in dict.fromkeys(r["path"] for r in rows):
        cells = []
        for c in columns:
            sub = [r for r in rows if r["path"] == path and str(r["views"]) == c]
            cells.append(f"{100 * np.mean([r['ape'] for r in sub]):.1f}" if sub else "")
        lines.append(f"| {path} | " + " | ".join(cells) + " |")
    lines += ["", "Scenes: `sparse_masks.SPECS` (the generator along the real capture path, 147 views at 320x240) with the "
              "generator's moderate masks, the masked views picked by `cropnerf-pick-views`; CPU preset, one training per "
              "row and N, on this project's 2-core CPU machine; blender-dev scenes with their own masks. A dev split: "
              "`ns-cropcount --load-config` warns below a quarter of the views or 20 masked because of this table."]
    write_text_atomic(results / "sparse_masks_nerf.md", "\n".join(lines) + "\n")
    write_json_atomic(results / "sparse_masks_nerf.json", {"rows": rows})
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True, help="folder for scenes, runs and counts (reused)")
    parser.add_argument("--views", nargs="+", default=[*map(str, VIEW_COUNTS), "all"],
                        help="masked view counts N ('all' for every view)")
    parser.add_argument("--scenes", nargs="*", default=["sparse-cotton-21"], help="names of sparse_masks.SPECS")
    parser.add_argument("--blender-dev", nargs="*", default=[], metavar="SCENE",
                        help="also these RGB scenes of the blender-dev set (their own masks, e.g. rgb_cotton_42_moderate)")
    parser.add_argument("--preset", default="moderate", choices=list(MASK_NOISE_PRESETS),
                        help="the generator's mask noise preset")
    parser.add_argument("--results", type=Path, default=Path(__file__).parent / "results")
    args = parser.parse_args()
    if any(v != "all" and (not v.isdigit() or int(v) < 1) for v in args.views):
        parser.error("--views: each N is a positive whole number or 'all'")
    specs = {s.name: s for s, _ in SPECS}
    unknown = [s for s in args.scenes if s not in specs]
    if unknown:
        parser.error(f"--scenes: unknown {', '.join(unknown)}; choose from {', '.join(specs)}")
    work = args.work.absolute()
    command = "python benchmarks/sparse_masks_nerf.py " + " ".join(sys.argv[1:])
    fresh: list[dict] = []
    for name in args.scenes:
        scene = work / "scenes" / f"{name}-{args.preset}"
        if not (scene / "ground_truth.json").is_file():
            generate_scene(scene, replace(specs[name].config, mask_noise=args.preset), overwrite=True)
        for views in args.views:
            n = None if views == "all" else int(views)
            label = f"{name}-{args.preset}-{views}"
            subset = masked_copy(scene, n, work / "scenes" / label)
            fresh += [{**r, "scene": f"{name} ({args.preset})", "views": n or "all", "command": command}
                      for r in evaluate(label, subset, work, [])]
    for name in args.blender_dev:
        scene = BLENDER_DEV / name
        if not (scene / "transforms.json").is_file():
            parser.error(f"--blender-dev: no scene {name} in the blender-dev set")
        for views in args.views:
            n = None if views == "all" else int(views)
            subset = masked_copy(scene, n, work / "scenes" / f"{name}-{views}")
            fresh += [{**r, "scene": f"{name} (blender-dev)", "views": n or "all", "command": command}
                      for r in evaluate(f"{name}-{views}", subset, work, [])]
    earlier = args.results / "sparse_masks_nerf.json"  # read only now: another run may have written it meanwhile
    rows = json.loads(earlier.read_text())["rows"] if earlier.is_file() else []
    keep = {(r["scene"], r["path"], str(r["views"])) for r in fresh}
    rows = [r for r in rows if (r["scene"], r["path"], str(r["views"])) not in keep] + fresh
    rows.sort(key=lambda r: (r["scene"], r["path"], np.inf if r["views"] == "all" else r["views"]))
    write_results(rows, args.results)


if __name__ == "__main__":
    main()
