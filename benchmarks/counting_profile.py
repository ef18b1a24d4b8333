"""Where a count spends its time and memory: wall time and peak resident memory per stage of ``count_instances``.

    python benchmarks/counting_profile.py                          # the paper-sized input and a blender-dev tree
    python benchmarks/counting_profile.py --inputs paper           # one of them
    python benchmarks/counting_profile.py --blender-case pear_81_clean

Inputs: ``paper``, the synthetic input of :mod:`counting_speed` (150 views at 1920x1440, 2M environment and 300k
crop points, masks loaded lazily from PNG files); ``blender``, a points-mode case of the independent Blender
renders (``shared/data/blender-dev`` beside the repository; ``--blender-case``, an apple tree by default). Each
input runs in a fresh process. The stages are the pipeline's own functions, timed by wrapping them in
``cropnerf_ns.counting.pipeline`` (the count is the same as without): their inclusive wall time, summed over calls,
and the peak resident memory (RSS, sampled every 5 ms) while they ran. The steps inside a partition are listed
(``-``) once for the partitions and once for the confidence's resamples, which redo the merge. ``load`` reads
the clouds (and, for blender, the scene); ``outputs`` writes the count folder's files; the size passes are
numbered in order.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))

import cropnerf_ns.counting.pipeline as pipeline  # noqa: E402
from cropnerf_ns.counting import CountingConfig  # noqa: E402
from cropnerf_ns.outputs.count_folder import write_count_files  # noqa: E402

STAGES = {
    "superclusters": "superclusters",
    "point_spacing": "spacings and blocks",
    "local_spacing": "spacings and blocks",
    "_rasterise_views": "rasters and size samples",
    "estimate_size": "size estimate",
    "_subclusters": "subclusters",
    "_gather_evidence": "evidence",
    "_merge": "merge",
    "resolve_fragments": "fragment joins",
    "split_elongated": "shape cuts",
    "attach_unowned": "ownership",
    "instance_extents": "size check",
    "corrected_size": "size check",
    "_confidence": "confidence",
}
"""``cropnerf_ns.counting.pipeline`` function -> the stage it is counted in."""
SAMPLE_S = 0.005
"""Interval of the resident-memory sampler, seconds."""


class Profile:
    """Inclusive wall time and peak RSS per stage; the outermost stage that is running owns the time."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.peak: dict[str, float] = defaultdict(float)
        self.running: list[str] = []
        self.partitions = 0
        self._stop = threading.Event()
        self._sampler = threading.Thread(target=self._sample, daemon=True)

    @staticmethod
    def rss_mib() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 2**20

    def _sample(self) -> None:
        while not self._stop.wait(SAMPLE_S):
            rss = self.rss_mib()
            for stage in self.running:
                self.peak[stage] = max(self.peak[stage], rss)

    def start(self) -> None:
        self._sampler.start()

    def stop(self) -> None:
        self._stop.set()
        self._sampler.join()

    @contextmanager
    def stage(self, name: str):
        self.running.append(name)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.running.pop()
            if name not in self.running:  # a stage inside itself counts once
                self.seconds[name] += time.perf_counter() - start
            self.peak[name] = max(self.peak[name], self.rss_mib())

    def wrap(self, name: str, stage: str) -> None:
        original = getattr(pipeline, name)

        def timed(*args, **kwargs):
            within = [s for s in self.running if s.startswith(("partition", "confidence"))]
            label = stage if not within or stage == "confidence" else f"{stage} ({within[0].split()[0]})"
            with self.stage(label):
                return original(*args, **kwargs)

        setattr(pipeline, name, timed)

    def wrap_partition(self) -> None:
        original = pipeline._partition

        def timed(*args, **kwargs):
            self.partitions += 1
            with self.stage(f"partition {self.partitions} (all of it)"):
                return original(*args, **kwargs)

        pipeline._partition = timed


def load(kind: str, case: str, folder: Path):
    """(crop, env, cameras, masks, scale, truth) of ``kind``."""
    if kind == "paper":
        from counting_speed import HEIGHT, WIDTH, synthesise

        from cropnerf_ns.data.scene import read_instance_mask

        crop, env, cameras, paths, truth = synthesise(folder, 150, 2_000_000, 300_000)
        masks = [lambda p=p: read_instance_mask(p, (WIDTH, HEIGHT)) for p in paths]
        return crop, env, cameras, masks, 1.0, truth
    from counting_accuracy import load_blender

    loaded = load_blender(case)
    masks = next(iter(loaded.masks.values()))  # the case's own preset (its name's suffix)
    return loaded.crop, loaded.env, loaded.cameras, masks, loaded.scale, loaded.truth


def run_single(kind: str, case: str) -> dict:
    """Profile one count of ``kind`` in this process."""
    profile = Profile()
    profile.start()
    with tempfile.TemporaryDirectory() as tmp:
        begin = time.perf_counter()
        with profile.stage("load"):
            crop, env, cameras, masks, scale, truth = load(kind, case, Path(tmp))
        loaded = time.perf_counter()
        for name, stage in STAGES.items():
            profile.wrap(name, stage)
        profile.wrap_partition()
        start = time.perf_counter()
        with profile.stage("count (all of it)"):
            result = pipeline.count_instances(crop, env, cameras, masks, CountingConfig(), scale)
        counted = time.perf_counter()
        with profile.stage("outputs"):
            (Path(tmp) / "count").mkdir()
            write_count_files(Path(tmp) / "count", crop, result, {})
        end = time.perf_counter()
    profile.stop()
    return dict(
        input=kind if kind == "paper" else f"blender {case}", views=len(cameras), env_points=len(env),
        crop_points=len(crop), count=result.count, truth=truth, passes=[round(d, 4) for d in result.diameter_passes],
        load_s=loaded - begin, count_s=counted - start, outputs_s=end - counted,
        seconds=dict(profile.seconds), peak_mib=dict(profile.peak),
    )


def table(r: dict) -> str:
    """A markdown table of one profile, stages in the pipeline's order."""
    order = ["load", "superclusters", "spacings and blocks", "rasters and size samples", "size estimate"]
    partitions = sorted((s for s in r["seconds"] if s.startswith("partition")), key=lambda s: int(s.split()[1]))
    inner = ["subclusters", "evidence", "merge", "fragment joins", "shape cuts", "ownership"]
    order += partitions + [f"{s} (partition)" for s in inner] + ["size check", "confidence"]
    order += [f"{s} (confidence)" for s in inner] + ["count (all of it)", "outputs"]
    total = r["seconds"]["count (all of it)"]
    lines = [f"{r['input']}: {r['views']} views, {r['env_points']:,} environment and {r['crop_points']:,} crop points;"
             f" count {r['count']} of {r['truth']}; sizes partitioned {r['passes']}", "",
             "| stage | wall s | share of the count | peak RSS MiB |", "|---|---:|---:|---:|"]
    for stage in order:
        if stage not in r["seconds"]:
            continue
        seconds = r["seconds"][stage]
        share = "" if stage in ("load", "outputs") else f"{100 * seconds / total:.0f} %"
        shown = f"- {stage.replace(' (partition)', ' (all partitions)')}" if "(" in stage and "all of it" not in stage \
            else stage
        lines.append(f"| {shown} | {seconds:.2f} | {share} | {r['peak_mib'].get(stage, 0):.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--inputs", nargs="+", default=["paper", "blender"], choices=("paper", "blender"))
    parser.add_argument("--blender-case", default="apple_71_clean", help="a blender-dev points-mode case")
    parser.add_argument("--single", nargs=2, metavar=("KIND", "CASE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.single:
        print(json.dumps(run_single(*args.single)))
        return
    for kind in args.inputs:
        done = subprocess.run([sys.executable, __file__, "--single", kind, args.blender_case],
                              capture_output=True, text=True)
        if done.returncode:
            sys.exit(f"error: the {kind} profile failed:\n{done.stderr[-2000:]}")
        print(table(json.loads(done.stdout.strip().splitlines()[-1])), "\n", flush=True)


if __name__ == "__main__":
    main()
