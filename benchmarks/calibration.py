"""Is the 90 % interval on a count calibrated? Coverage and mean width per split and mask-noise kind, points mode.

    python benchmarks/calibration.py --cache-dir /tmp/cropnerf-scenes --json counts.json   # count every case
    python benchmarks/calibration.py --from-json counts.json --output benchmarks/results/calibration.md

Every case is counted once with the default :class:`CountingConfig` (its view resamples included,
:mod:`cropnerf_ns.counting.confidence`); what a count's interval needs (the count, the resampled counts, the
instances' confidences) is kept, so the interval's two parameters are fitted afterwards without counting again:

- ``interval_relative`` and ``interval_width`` are fitted on our generator's **dev** split only (the
  conformal quantile of ``|truth - count| / scale`` at the 90 % level, with the finite-sample correction;
  ``interval_relative`` is the value of :data:`RELATIVE_GRID` giving the narrowest mean width there);
- the coverage (the share of cases whose interval holds the true count) and the mean width are reported on
  every split with those values: **blender-dev** (another renderer; not used for the fit) and the generator's
  frozen **test** split (:data:`counting_accuracy.TEST_SPECS`; not used for the fit) beside dev itself.

Noise kinds: the mask presets ``clean`` (exact), ``moderate``, ``severe``, ``oversplit`` with every masked view,
and every 5th view masked (``masks-every5``, each preset). Clouds: the ground-truth surfaces (points mode).

``--nerf`` measures the full path instead: ``ns-cropcount --load-config`` on trained runs, each counted into
``--work``/counts/NAME (kept and reused while newer than its checkpoint), with the interval it writes in
``count.json`` (the shipped parameters; nothing is fitted on these counts):

    python benchmarks/calibration.py --nerf --work /tmp/cal-nerf --train all        # train NERF_SPECS, count
    python benchmarks/calibration.py --nerf --work /tmp/cal-nerf --runs rgb=/tmp/a/outputs/x/cropnerf-cpu/run/config.yml

``--train`` generates the scenes of :data:`NERF_SPECS` and trains ``ns-train cropnerf-cpu`` on each (seeded, as
``nerf_accuracy.py`` does; a finished run in ``--work`` is reused); ``--runs`` adds existing runs, each
``[NAME=]CONFIG``, counted from the folder above their ``outputs/`` (config.yml's paths are relative to it).
A run's kind is read from its scene: the generator's ``ground_truth.json`` or blender-dev's ``gt.json`` give the
mask noise, and a scene with fewer than half of its views masked is "few masked views". A run whose export
stops (one line, no count) is listed, not counted in the coverage.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from counting_accuracy import (  # noqa: E402
    DEV_SPECS, PRESETS, TEST_SPECS, Spec, add_output_arguments, blender_cases, load_blender, load_generated,
    map_cases, write_results,
)
from nerf_accuracy import BIN, ENV, truth_of  # noqa: E402
from nerf_accuracy import run as run_logged  # noqa: E402

from cropnerf_ns.outputs.atomic import write_text_atomic  # noqa: E402
from cropnerf_ns.counting import CountingConfig, count_instances  # noqa: E402
from cropnerf_ns.counting.confidence import INTERVAL_LEVEL, count_interval, interval_scale  # noqa: E402
from cropnerf_ns.data.scene import MASKS_DIR  # noqa: E402
from cropnerf_ns.synthetic import SceneConfig, generate_scene  # noqa: E402

RELATIVE_GRID = (0.0, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.16, 0.25)
"""Values of ``interval_relative`` tried on the dev split."""
KINDS = ("clean", "moderate", "severe", "oversplit", "every 5th view")
NERF_KINDS = ("clean", "moderate", "severe", "oversplit", "few masked views")
NERF_SPECS = (
    Spec("cotton-severe-201", "new seeds", SceneConfig(crop="cotton", mask_noise="severe", seed=201)),
    Spec("cotton-oversplit-202", "new seeds", SceneConfig(crop="cotton", mask_noise="oversplit", seed=202)),
    Spec("pear-clean-204", "new seeds", SceneConfig(crop="pear", mask_noise="clean", seed=204)),
    Spec("apple-moderate-every5-203", "new seeds", SceneConfig(crop="apple", mask_noise="moderate", mask_every=5,
                                                               seed=203)),
    Spec("generic-moderate-205", "new seeds", SceneConfig(crop="generic", mask_noise="moderate", seed=205)),
    Spec("apple-severe-206", "new seeds", SceneConfig(crop="apple", mask_noise="severe", seed=206)),
    Spec("pear-oversplit-207", "new seeds", SceneConfig(crop="pear", mask_noise="oversplit", seed=207)),
)
"""Generated plants (60 views at 320x240, 20 crops) of seeds no count, fit or decision had used before this
table; trained in this order (``--train all``) as far as time allows."""


def run_case(task: tuple) -> list[dict]:
    """Count one case under each of its presets; the rows keep what an interval needs."""
    cache, kind, spec, degradation = task
    case = load_blender(spec, degradation) if kind == "blender" else load_generated(Path(cache), spec, PRESETS,
                                                                                      degradation)
    rows = []
    for preset, masks in case.masks.items():
        start = time.perf_counter()
        result = count_instances(case.crop, case.env, case.cameras, masks, CountingConfig(), case.scale)
        rows.append(dict(
            scene=case.name, split=case.split, preset=preset, degradation=degradation, truth=case.truth,
            count=result.count, resampled=list(result.resampled_counts),
            confidence=[i.confidence for i in result.instances], seconds=time.perf_counter() - start,
        ))
    return rows


def kind_of(row: dict) -> str:
    return "every 5th view" if row["degradation"] == "masks-every5" else row["preset"]


def scale_of(row: dict, relative: float) -> float:
    return interval_scale(row["count"], np.array(row["resampled"]), np.array(row["confidence"]), relative)


def fit(rows: list[dict]) -> tuple[float, float]:
    """(interval_relative, interval_width) from ``rows`` (the dev split): for each relative the conformal
    quantile of the scores, and the relative of the narrowest mean width."""
    best = None
    for relative in RELATIVE_GRID:
        scores = np.sort([abs(r["truth"] - r["count"]) / scale_of(r, relative) for r in rows])
        rank = min(len(scores), math.ceil((len(scores) + 1) * INTERVAL_LEVEL))
        width = float(scores[rank - 1])
        mean = np.mean([_width(r, relative, width) / max(r["truth"], 1) for r in rows])
        if best is None or mean < best[0] - 1e-12:
            best = (mean, relative, width)
    return best[1], best[2]


def _interval(row: dict, relative: float, width: float) -> tuple[int, int]:
    return count_interval(row["count"], scale_of(row, relative), width)


def _width(row: dict, relative: float, width: float) -> int:
    lo, hi = _interval(row, relative, width)
    return hi - lo


def table(rows: list[dict], relative: float, width: float) -> str:
    """Coverage % (covered / n) and mean width (and as % of the truth) per split and kind."""
    lines = ["Coverage % (cases whose interval holds the truth / cases), mean width in counts (% of the truth)", "",
             "| split | " + " | ".join(KINDS) + " |", "|---|" + "---|" * len(KINDS)]
    for split in ("dev", "blender-dev", "test"):
        cells = []
        for kind in KINDS:
            rs = [r for r in rows if r["split"] == split and kind_of(r) == kind]
            if not rs:
                cells.append("")
                continue
            inside = [lo <= r["truth"] <= hi for r in rs for lo, hi in [_interval(r, relative, width)]]
            widths = [_width(r, relative, width) for r in rs]
            share = 100 * np.mean([w / max(r["truth"], 1) for w, r in zip(widths, rs)])
            cells.append(f"{100 * np.mean(inside):.0f} % ({sum(inside)}/{len(rs)}), width {np.mean(widths):.1f}"
                         f" ({share:.0f} %)")
        lines.append(f"| {split} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def case_table(rows: list[dict], relative: float, width: float) -> str:
    """Every case: truth, count, interval, resampled counts' range and the doubtful instances."""
    lines = ["| split | case | kind | truth | count | interval | resampled | doubtful (conf < 0.8) |",
             "|---|---|---|---:|---:|---|---|---:|"]
    for r in sorted(rows, key=lambda r: (r["split"], r["scene"], r["degradation"], r["preset"])):
        lo, hi = _interval(r, relative, width)
        mark = "" if lo <= r["truth"] <= hi else " **miss**"
        doubtful = sum(c < 0.8 for c in r["confidence"])
        kind = f"every 5th view, {r['preset']}" if r["degradation"] == "masks-every5" else r["preset"]
        lines.append(f"| {r['split']} | {r['scene']} | {kind} | {r['truth']} | {r['count']} | {lo}-{hi}{mark} |"
                     f" {min(r['resampled'])}-{max(r['resampled'])} | {doubtful} |")
    return "\n".join(lines)


def training_folder(config: Path) -> Path:
    """The folder a run was trained from: the one above the ``outputs`` folder holding its config.yml."""
    for parent in config.parents:
        if parent.name == "outputs":
            return parent.parent
    sys.exit(f"error: {config} is not inside an outputs/ folder; give the config.yml that ns-train wrote")


def train_spec(spec: Spec, work: Path) -> Path:
    """Generate ``spec``'s scene and train the CPU preset on it in ``work``/NAME, as ``nerf_accuracy.py`` does
    (a finished run is reused); its config.yml."""
    scene = work / "scenes" / spec.name
    if not (scene / "ground_truth.json").is_file():
        generate_scene(scene, spec.config, overwrite=True)
    folder = work / spec.name
    folder.mkdir(parents=True, exist_ok=True)
    config = folder / "outputs" / spec.name / "cropnerf-cpu" / "run" / "config.yml"
    if not list((config.parent / "nerfstudio_models").glob("step-*.ckpt")):
        run_logged(["ns-train", "cropnerf-cpu", "--data", str(scene), "--vis", "tensorboard", "--output-dir",
                    "outputs", "--timestamp", "run", "--machine.seed", "0"], folder, folder / "train.log", 7200)
    return config


def scene_of(config: Path) -> Path:
    """The scene a run was trained on (config.yml's ``data``, relative to the training folder)."""
    import yaml  # nerfstudio's own format; loading it imports the run's config classes

    data = Path(yaml.load(config.read_text(), Loader=yaml.Loader).data)
    return data if data.is_absolute() else training_folder(config) / data


def scene_kind(scene: Path) -> tuple[str, str, int, int]:
    """(source, mask noise, masked views, views) of a generated or a blender-dev scene."""
    views = len(json.loads((scene / "transforms.json").read_text())["frames"])
    masked = len(list((scene / MASKS_DIR).glob("*.png")))
    if (scene / "ground_truth.json").is_file():
        config = json.loads((scene / "ground_truth.json").read_text())["config"]
        return f"generator, seed {config['seed']}", config["mask_noise"], masked, views
    return "blender-dev", json.loads((scene / "gt.json").read_text())["noise"], masked, views


def nerf_kind(row: dict) -> str:
    """The row's noise kind: "few masked views" below half of the views masked, else the masks' noise."""
    return "few masked views" if row["masked"] < row["views"] / 2 else row["noise"]


def count_run(name: str, config: Path, work: Path) -> dict:
    """``ns-cropcount --load-config`` on one run into ``work``/counts/NAME (its row is kept beside it and reused
    while newer than the checkpoint); the row: scene, kind, truth, count, interval, or why the count stopped."""
    config = config.absolute()
    checkpoints = sorted((config.parent / "nerfstudio_models").glob("step-*.ckpt"))
    if not checkpoints:
        sys.exit(f"error: {config}: no checkpoint in nerfstudio_models/; train the run first")
    kept = work / "counts" / f"{name}.json"
    if kept.is_file() and kept.stat().st_mtime > checkpoints[-1].stat().st_mtime:
        return json.loads(kept.read_text())
    out, log = work / "counts" / name, work / "counts" / f"{name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with log.open("w") as stream:
        done = subprocess.run([str(BIN / "ns-cropcount"), "--load-config", str(config), "--output-dir", str(out)],
                              cwd=training_folder(config), stdout=stream, stderr=subprocess.STDOUT, env=ENV,
                              timeout=7200)
    scene = scene_of(config)
    source, noise, masked, views = scene_kind(scene)
    row = dict(name=name, config=str(config), scene=str(scene), source=source, noise=noise, masked=masked,
               views=views, iterations=int(checkpoints[-1].stem.split("-")[1]) + 1, truth=truth_of(scene)[0],
               seconds=round(time.perf_counter() - start), commit=_commit(), count=None, interval=None,
               doubtful=None, stopped=None)
    if done.returncode != 0:
        lines = [line for line in log.read_text().splitlines() if line.strip()]
        row["stopped"] = lines[-1] if lines else f"exit status {done.returncode}"
    else:
        result = json.loads((out / "count.json").read_text())
        row.update(count=result["count"], interval=result["count_interval"],
                   doubtful=sum(i["confidence"] < 0.8 for i in result["instances"]))
    write_text_atomic(kept, json.dumps(row, indent=1))
    return row


def _commit() -> str:
    done = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                          text=True)
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=Path(__file__).parent,
                           capture_output=True, text=True).stdout.strip()
    return done.stdout.strip() + ("+changes" if dirty else "")


def nerf_table(rows: list[dict]) -> str:
    """Coverage and mean width per noise kind of the ``--load-config`` counts, then every run."""
    counted = [r for r in rows if r["count"] is not None]
    lines = ["| kind | coverage | mean width (% of the truth) | runs whose count stopped |", "|---|---|---|---|"]
    for kind in NERF_KINDS:
        rs = [r for r in counted if nerf_kind(r) == kind]
        stopped = sum(nerf_kind(r) == kind and r["count"] is None for r in rows)
        if not rs and not stopped:
            continue
        inside = [r["interval"][0] <= r["truth"] <= r["interval"][1] for r in rs]
        widths = [r["interval"][1] - r["interval"][0] for r in rs]
        share = np.mean([w / max(r["truth"], 1) for w, r in zip(widths, rs)]) if rs else 0
        cover = f"{100 * np.mean(inside):.0f} % ({sum(inside)}/{len(rs)})" if rs else "none counted"
        width = f"{np.mean(widths):.1f} ({100 * share:.0f} %)" if rs else ""
        lines.append(f"| {kind} | {cover} | {width} | {stopped} |")
    lines += ["", "| run | scene | masked / views | iterations | kind | truth | count | interval"
              " | doubtful (conf < 0.8) | count s | commit |", "|---|---|---|---:|---|---:|---:|---|---:|---:|---|"]
    for r in rows:
        if r["count"] is None:
            result = f"stopped: {r['stopped']} | | |"
        else:
            lo, hi = r["interval"]
            mark = "" if lo <= r["truth"] <= hi else " **miss**"
            result = f"{r['count']} | {lo}-{hi}{mark} | {r['doubtful']} |"
        lines.append(f"| {r['name']} | {r['source']} | {r['masked']} / {r['views']} | {r['iterations']} |"
                     f" {nerf_kind(r)} | {r['truth']} | {result} {r['seconds']} | {r['commit']} |")
    return "\n".join(lines)


def nerf_main(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """``--nerf``: count the ``--runs`` and the ``--train`` scenes with ``--load-config``; tabulate."""
    if args.work is None:
        parser.error("--nerf needs --work (a folder for the scenes, the runs and the counts)")
    work = args.work.absolute()
    specs = {s.name: s for s in NERF_SPECS}
    names = list(specs) if args.train == ["all"] else args.train
    unknown = [n for n in names if n not in specs]
    if unknown:
        parser.error(f"--train: unknown {', '.join(unknown)}; choose from {', '.join(specs)} or all")
    runs = []
    for item in args.runs:
        name, _, path = item.rpartition("=")
        path = Path(path)
        if not path.is_file():
            parser.error(f"--runs: no config.yml at {path}")
        runs.append((name or path.parents[2].name, path))  # outputs/NAME/METHOD/TIMESTAMP/config.yml
    rows = []
    for name, config in runs:
        rows.append(count_run(name, config, work))
        print(json.dumps(rows[-1]), flush=True)
    for name in names:
        rows.append(count_run(name, train_spec(specs[name], work), work))
        print(json.dumps(rows[-1]), flush=True)
    write_results(args, "calibration.py", nerf_table(rows), rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache-dir", type=Path, default=Path.home() / ".cache" / "cropnerf_ns" / "scenes")
    parser.add_argument("--splits", nargs="+", default=["dev", "blender-dev", "test"],
                        choices=("dev", "blender-dev", "test"))
    parser.add_argument("--from-json", type=Path, help="fit and tabulate the counts of an earlier --json")
    parser.add_argument("--cases", action="store_true", help="also list every case")
    parser.add_argument("--nerf", action="store_true", help="count trained runs with --load-config instead")
    parser.add_argument("--work", type=Path, help="--nerf: folder for scenes, runs and counts (reused)")
    parser.add_argument("--runs", nargs="*", default=[], metavar="[NAME=]CONFIG",
                        help="--nerf: trained runs' config.yml (counted from the folder above their outputs/)")
    parser.add_argument("--train", nargs="*", default=[], metavar="NAME",
                        help="--nerf: scenes of NERF_SPECS to generate, train and count ('all' for every one)")
    add_output_arguments(parser)
    args = parser.parse_args()
    if args.nerf:
        nerf_main(args, parser)
        return
    if args.from_json:
        rows = [r for r in json.loads(args.from_json.read_text()) if r["split"] in args.splits]
    else:
        specs = [s for s in DEV_SPECS + TEST_SPECS if s.split in args.splits]
        degradations = ("none", "masks-every5")
        tasks = [(str(args.cache_dir), "generated", s, d) for s in specs for d in degradations]
        if "blender-dev" in args.splits:
            tasks += [(str(args.cache_dir), "blender", n, d) for n, _ in blender_cases() for d in degradations]
        rows = map_cases(run_case, tasks, args.workers, lambda r: f"{r['split']:12s} {r['scene']:24s}"
                         f" {kind_of(r):15s} truth {r['truth']:4d} count {r['count']:4d}")
    if args.json and not args.from_json:  # the counts first: the fit needs dev counts, perhaps of another run
        write_text_atomic(args.json, json.dumps(rows, indent=1))
    dev = [r for r in rows if r["split"] == "dev"]
    if not dev:
        parser.error("no dev-split count to fit the interval on: merge these counts (--json) with a dev run's")
    relative, width = fit(dev)
    shipped = CountingConfig()
    text = (f"Fitted on these dev counts: `interval_relative` {relative}, `interval_width` {width:.4f}; the defaults"
            f" (used below): {shipped.interval_relative}, {shipped.interval_width}.\n\n")
    relative, width = shipped.interval_relative, shipped.interval_width
    text += table(rows, relative, width)
    if args.cases:
        text += "\n\n" + case_table(rows, relative, width)
    seconds = np.mean([r["seconds"] for r in rows])
    text += f"\n\n{len(rows)} counts (mean {seconds:.1f} s per count, its view resamples included)"
    write_results(args, "calibration.py", text, rows)


if __name__ == "__main__":
    main()
