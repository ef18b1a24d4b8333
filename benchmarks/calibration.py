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
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from counting_accuracy import (  # noqa: E402
    DEV_SPECS, PRESETS, TEST_SPECS, add_output_arguments, blender_cases, load_blender, load_generated, map_cases,
    write_results,
)

from cropnerf_ns.outputs.atomic import write_text_atomic  # noqa: E402
from cropnerf_ns.counting import CountingConfig, count_instances  # noqa: E402
from cropnerf_ns.counting.confidence import INTERVAL_LEVEL, count_interval, interval_scale  # noqa: E402

RELATIVE_GRID = (0.0, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.16, 0.25)
"""Values of ``interval_relative`` tried on the dev split."""
KINDS = ("clean", "moderate", "severe", "oversplit", "every 5th view")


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache-dir", type=Path, default=Path.home() / ".cache" / "cropnerf_ns" / "scenes")
    parser.add_argument("--splits", nargs="+", default=["dev", "blender-dev", "test"],
                        choices=("dev", "blender-dev", "test"))
    parser.add_argument("--from-json", type=Path, help="fit and tabulate the counts of an earlier --json")
    parser.add_argument("--cases", action="store_true", help="also list every case")
    add_output_arguments(parser)
    args = parser.parse_args()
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
