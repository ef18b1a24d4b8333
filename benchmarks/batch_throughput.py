"""Plants per hour of ``ns-cropcount-batch`` with 1 and 2 workers against a plain loop of single ``ns-cropcount``
runs, on this machine, in points mode on the blender-dev cases (``shared/data/blender-dev`` beside the repository).

    python benchmarks/batch_throughput.py                                      # 8 plants, the points cases in turn
    python benchmarks/batch_throughput.py --plants 2 --cases cotton_61_clean   # a smoke run

Each way runs in fresh processes from the same manifest and counts into a folder of its own: the loop runs
``ns-cropcount`` once per plant, one after the other (as a shell loop would); the batch is one
``ns-cropcount-batch --num-cpus W`` (its Ray start included). Every way must give every plant the same count.
Prints a markdown table (wall seconds, plants per hour, speed-up over the loop).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BLENDER_DEV = Path(__file__).resolve().parents[2] / "shared" / "data" / "blender-dev"
BIN = Path(sys.executable).parent


def points_cases() -> list[Path]:
    """The blender-dev case folders with crop and environment clouds."""
    return sorted(p for p in BLENDER_DEV.iterdir() if (p / "crop.ply").is_file()) if BLENDER_DEV.is_dir() else []


def write_manifest(path: Path, cases: list[Path], plants: int) -> list[tuple[str, Path]]:
    """A points-mode manifest of ``plants`` plants (the cases in turn); returns (plant id, case) pairs."""
    chosen = [(f"plant{k:02d}", cases[k % len(cases)]) for k in range(plants)]
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["scene", "plant_id", "plot", "crop_cloud", "env_cloud"])
        for k, (plant_id, case) in enumerate(chosen):
            writer.writerow([case, plant_id, f"plot{k % 2}", case / "crop.ply", case / "env.ply"])
    return chosen


def run(command: list[str]) -> float:
    """Wall seconds of ``command``; stops the benchmark with its output if it fails."""
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"{' '.join(command)} failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return time.perf_counter() - start


def counts_of(folders: list[Path]) -> list[int]:
    return [json.loads((folder / "count.json").read_text())["count"] for folder in folders]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--plants", type=int, default=8)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--cases", nargs="+", help="blender-dev case names (default every points case)")
    args = parser.parse_args()
    cases = [case for case in points_cases() if not args.cases or case.name in args.cases]
    if not cases:
        sys.exit(f"{BLENDER_DEV}: no such blender-dev points case; put shared/data/blender-dev beside the repository"
                 " and name cases with crop.ply and env.ply")
    with tempfile.TemporaryDirectory(prefix="batch-throughput-") as tmp:
        work = Path(tmp)
        plants = write_manifest(work / "field.csv", cases, args.plants)
        rows = []
        loop = 0.0
        for plant_id, case in plants:
            loop += run([str(BIN / "ns-cropcount"), "--data", str(case), "--crop-cloud", str(case / "crop.ply"),
                         "--env-cloud", str(case / "env.ply"), "--output-dir", str(work / "loop" / plant_id)])
        truth = counts_of([work / "loop" / plant_id for plant_id, _ in plants])
        rows.append(("loop of single `ns-cropcount` runs", loop))
        for workers in args.workers:
            field = work / f"batch{workers}"
            seconds = run([sys.executable, "-m", "cropnerf_ns.cli.batch", str(work / "field.csv"), "--output-dir",
                           str(field), "--num-cpus", str(workers)])
            counts = counts_of([field / plant_id / "count" for plant_id, _ in plants])
            if counts != truth:
                sys.exit(f"the batch with {workers} workers counted {counts}, the loop {truth}")
            rows.append((f"`ns-cropcount-batch --num-cpus {workers}`", seconds))
    names = ", ".join(dict.fromkeys(case.name for _, case in plants))
    print(f"{len(plants)} plants in points mode ({names}); counts equal in every way: {truth}\n")
    print("| way | seconds | plants per hour | speed-up over the loop |")
    print("|---|---|---|---|")
    for name, seconds in rows:
        print(f"| {name} | {seconds:.0f} | {3600 * len(plants) / seconds:.0f} | {loop / seconds:.2f}x |")


if __name__ == "__main__":
    main()
