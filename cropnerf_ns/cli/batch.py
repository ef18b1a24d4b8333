"""``ns-cropcount-batch MANIFEST --output-dir FIELD``: count every plant of a field on Ray.

Each plant of the manifest (:mod:`cropnerf_ns.batch.manifest`) is trained with a preset (``ns-train``, in a
process of its own; one GPU each where the cluster has GPUs, else one training at a time on half the CPUs) unless
its row gives a trained run or clouds, then counted (``ns-cropcount``'s count: one CPU each, and a GPU for a
trained run where the cluster has GPUs, as its model loads there), so the counts of trained plants run while
others train. Results go to ``FIELD/<plant_id>/`` (:mod:`cropnerf_ns.batch.plant`),
each piece in one step; a rerun skips the plants done with the same row and settings (``--redo`` counts them
again), a failed stage is tried again ``--retries`` times and then reported with its error line while the other
plants go on. At the end ``FIELD/plants.csv``, ``plots.csv`` and ``field.png`` are written
(:mod:`cropnerf_ns.batch.field`); ``--plants``/``--shard`` run a share of the plants (one SLURM array task each)
and leave the tables to ``--summarise-only``.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, NamedTuple, Optional

import tyro
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from cropnerf_ns.batch.field import PICTURE_FILE, PLANTS_FILE, PLOTS_FILE, write_field
from cropnerf_ns.batch.manifest import ManifestError, Plant, read_manifest, select_plants
from cropnerf_ns.batch.plant import (
    COUNT_DIR, RUN_DIR, TRAIN_LOG, TRAINING_DIR, finished, plant_folder, record_done, record_failure,
    record_training, start, trained_config,
)
from cropnerf_ns.counting import CountingConfig
from cropnerf_ns.outputs.count_folder import COUNT_FILE, interval_text

CONSOLE = Console()
GPU_PRESET = "cropnerf"
CPU_PRESET = "cropnerf-cpu"
ERROR_LINE = 300
"""Characters kept of the last line of another program's output (``ns-train``'s log, an unexpected error) for
the report and ``failed.json``; ``ns-cropcount``'s own error lines are kept whole."""


@dataclass(frozen=True)
class BatchArgs:
    """Count every plant of a field's manifest on Ray; results in FIELD/<plant_id>/, tables in FIELD."""

    manifest: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="MANIFEST")]
    """CSV or YAML, a row per plant: scene, plant_id, [plot, genotype, date], [config | crop_cloud, env_cloud]."""
    output_dir: Path
    """The field's folder: FIELD/<plant_id>/ per plant, plants.csv, plots.csv and field.png."""
    address: Optional[str] = None
    """A running Ray cluster (the address `ray start --head` prints, or auto); default: a Ray of this machine."""
    num_cpus: Optional[int] = None
    """Without --address: CPUs this machine's Ray may use (default all; on SLURM $SLURM_CPUS_PER_TASK)."""
    num_gpus: Optional[int] = None
    """Without --address: GPUs this machine's Ray may use (default all it finds)."""
    retries: int = 1
    """Tries after a stage's first failure (an error or a lost worker) before the plant is reported failed."""
    redo: bool = False
    """Train and count the plants again even where FIELD holds their results."""
    plants: tuple[str, ...] = ()
    """Only these plant ids (default all)."""
    shard: Optional[str] = None
    """K/N: only every N-th plant from the K-th (K from 0), e.g. $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT;
    with --plants, of those. The tables are left to --summarise-only."""
    summarise_only: bool = False
    """Run nothing: write plants.csv, plots.csv and field.png from what FIELD holds."""
    preset: Optional[str] = None
    """ns-train method for plants to train (default cropnerf where the cluster has a GPU, else cropnerf-cpu)."""
    max_num_iterations: Optional[int] = None
    """Training iterations (default the preset's)."""
    report: bool = True
    """Write each count's report.html (--no-report to skip; a few seconds a plant)."""
    counting: tyro.conf.OmitArgPrefixes[CountingConfig] = CountingConfig()


class Outcome(NamedTuple):
    """What a stage returns: ``error`` is empty on success; ``record`` is the plant.json of a finished count."""

    error: str = ""
    record: Optional[dict] = None


def settings_of(args: BatchArgs) -> dict:
    """The options a plant's results depend on (recorded in plant.json; changed ones count the plant again)."""
    return {"counting": args.counting.to_dict(), "preset": args.preset or "",
            "max_num_iterations": args.max_num_iterations}


def _one_line(text: str) -> str:
    """The last non-empty line of ``text`` without terminal colour codes, at most :data:`ERROR_LINE` characters."""
    lines = [line.strip() for line in re.sub(r"\x1b\[[0-9;]*m", "", text).splitlines() if line.strip()]
    return (lines[-1] if lines else "no output")[:ERROR_LINE]


_PRCTL = getattr(ctypes.CDLL(None), "prctl", None)
"""Linux's prctl, looked up before any fork (the child of a threaded worker should run as little as it can)."""


def _die_with_parent() -> None:
    """In a child process (Linux): be killed when the worker that started it dies."""
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def training_of(plant: Plant, preset: str, iterations: Optional[int]) -> dict:
    """What a plant's training depends on (``training.json``)."""
    return {"scene": str(plant.scene), "preset": preset, "max_num_iterations": iterations}


def train_stage(plant: Plant, field: Path, preset: str, iterations: Optional[int], threads: int) -> Outcome:
    """``ns-train PRESET`` on the plant's scene in ``FIELD/<id>/.training``, its output in ``train.log``; the
    finished run is moved to ``FIELD/<id>/run`` in one rename, then ``training.json`` is written."""
    folder = plant_folder(field, plant)
    work = folder / TRAINING_DIR
    shutil.rmtree(work, ignore_errors=True)
    command = [
        str(Path(sys.executable).parent / "ns-train"), preset, "--data", str(plant.scene), "--output-dir", str(work),
        "--experiment-name", plant.plant_id, "--timestamp", "run", "--vis", "tensorboard", "--machine.seed", "0",
        *(["--max-num-iterations", str(iterations)] if iterations is not None else []),
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    try:
        with (folder / TRAIN_LOG).open("w", encoding="utf-8") as log:
            done = subprocess.run(command, cwd=folder, stdout=log, stderr=subprocess.STDOUT, env=env,
                                  preexec_fn=_die_with_parent)
    except OSError as err:
        return Outcome(error=f"cannot run ns-train ({err.strerror}); install cropnerf_ns on every Ray node")
    if done.returncode != 0:
        tail = (folder / TRAIN_LOG).read_text(encoding="utf-8", errors="replace")
        return Outcome(error=f"ns-train {preset} failed: {_one_line(tail)} (see {folder / TRAIN_LOG})")
    run = work / plant.plant_id / preset / "run"
    if not (run / "config.yml").is_file():
        return Outcome(error=f"ns-train {preset} left no {run / 'config.yml'} (see {folder / TRAIN_LOG})")
    shutil.rmtree(folder / RUN_DIR, ignore_errors=True)
    os.replace(run, folder / RUN_DIR)
    shutil.rmtree(work, ignore_errors=True)
    record_training(field, plant, training_of(plant, preset, iterations))
    return Outcome()


def count_stage(plant: Plant, field: Path, settings: dict, counting: CountingConfig, report: bool,
                training: dict) -> Outcome:
    """``ns-cropcount`` into ``FIELD/<id>/count`` (points mode, or the row's or the batch's trained run, made with
    ``training``), then ``plant.json``."""
    from cropnerf_ns.cli import cropcount

    folder = plant_folder(field, plant)
    config = None if plant.mode == "points" else plant.config or trained_config(field, plant, training)
    if plant.mode != "points" and config is None:
        return Outcome(error=f"no trained run in {folder / RUN_DIR}; train the plant first")
    args = cropcount.CropCountArgs(
        load_config=config, data=plant.scene, crop_cloud=plant.crop_cloud, env_cloud=plant.env_cloud,
        output_dir=folder / COUNT_DIR, report=report, counting=counting,
    )
    with cropcount.CONSOLE.capture() as captured:
        code = cropcount.main(args)
    if code != 0:
        errors = [line for line in captured.get().splitlines() if line.startswith("error:")]
        return Outcome(error=errors[0][len("error:"):].strip() if errors else _one_line(captured.get()))
    count = json.loads((folder / COUNT_DIR / COUNT_FILE).read_text(encoding="utf-8"))
    return Outcome(record=record_done(field, plant, settings, count, config))


def _guarded(stage, *args) -> Outcome:
    """Run ``stage``; an unexpected exception becomes its one-line error (no traceback reaches the user)."""
    try:
        return stage(*args)
    except Exception as err:  # noqa: BLE001 - reported as the plant's error line
        return Outcome(error=f"{err.__class__.__name__}: {_one_line(str(err)) if str(err) else 'no message'}")


class _Job(NamedTuple):
    plant: Plant
    stage: str
    """``train`` or ``count``."""
    attempt: int
    """0 for the first try."""


def _print_errors(lines: list[str]) -> int:
    for line in lines:
        CONSOLE.print(f"[bold red]error:[/] {line}", highlight=False, soft_wrap=True)
    return 1


def _check_field(field: Path) -> Optional[str]:
    for folder in (field, *field.parents):
        if folder.exists():
            if not folder.is_dir():
                return f"{folder}: is a file, not a folder; give --output-dir a folder for the field's results"
            return None
    return None


def _address_problem(address: Optional[str]) -> Optional[str]:
    """Why nothing answers at a ``HOST:PORT`` ``--address`` (Ray itself waits minutes), or None."""
    found = re.fullmatch(r"([^:/]+):(\d+)", address or "")
    if found is None:
        return None
    try:
        socket.create_connection((found.group(1), int(found.group(2))), timeout=10).close()
    except OSError as err:
        return (f"--address {address}: no Ray cluster answers there ({err.strerror or err}); start one with"
                " `ray start --head` or leave --address out to use this machine")
    return None


def _start_ray(args: BatchArgs) -> bool:
    """Connect to ``--address`` or start a Ray of this machine, unless this process has one; True if started."""
    import ray

    if ray.is_initialized():
        return False
    options = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    if args.address is None:
        options.update(num_cpus=args.num_cpus, num_gpus=args.num_gpus)
    ray.init(address=args.address, **options)
    return True


def _training_resources() -> tuple[dict, bool, int]:
    """Ray options of a training task, whether trainings run side by side (one GPU each), and its threads."""
    import ray

    if ray.cluster_resources().get("GPU", 0) >= 1:
        return {"num_gpus": 1, "num_cpus": 1}, True, 1
    total = int(ray.cluster_resources().get("CPU", 1))
    largest = max((int(node["Resources"].get("CPU", 0)) for node in ray.nodes() if node["Alive"]), default=1)
    cpus = max(1, min(largest, total // 2))
    return {"num_cpus": cpus}, False, cpus


def run_plants(args: BatchArgs, plants: list[Plant], settings: dict) -> dict[str, str]:
    """Train and count ``plants`` on Ray (started or joined here); returns plant id -> error line of the failed."""
    import ray

    started = _start_ray(args)
    try:
        train_options, parallel_training, threads = _training_resources()
        preset = args.preset or (GPU_PRESET if "num_gpus" in train_options else CPU_PRESET)
        stage = ray.remote(_guarded)
        field = args.output_dir.absolute()
        to_train: deque[_Job] = deque()
        in_flight: dict[ray.ObjectRef, _Job] = {}
        failed: dict[str, str] = {}

        def submit(job: _Job) -> None:
            if job.stage == "train":
                ref = stage.options(name=f"train {job.plant.plant_id}", max_retries=0, **train_options).remote(
                    train_stage, job.plant, field, preset, args.max_num_iterations, threads)
            else:
                # a trained run loads on the GPU where there is one (a CUDA-trained model may not load on a CPU)
                gpu = {"num_gpus": 1} if parallel_training and job.plant.mode != "points" else {}
                ref = stage.options(name=f"count {job.plant.plant_id}", max_retries=0, num_cpus=1, **gpu).remote(
                    count_stage, job.plant, field, settings, args.counting, args.report,
                    training_of(job.plant, preset, args.max_num_iterations))
            in_flight[ref] = job

        counts = []
        for plant in plants:
            start(field, plant, args.redo)
            training = training_of(plant, preset, args.max_num_iterations)
            needs_training = plant.mode == "train" and trained_config(field, plant, training) is None
            (to_train if needs_training else counts).append(_Job(plant, "train" if needs_training else "count", 0))
        if to_train:  # the longest stage first
            submit(to_train.popleft())
        for job in counts:
            submit(job)
        columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[state]}"),
                   TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
        with Progress(*columns, console=CONSOLE, transient=True) as progress:
            task = progress.add_task("plants", total=len(plants), state="")
            done = 0
            while in_flight or to_train:
                if to_train and (parallel_training or not any(j.stage == "train" for j in in_flight.values())):
                    submit(to_train.popleft())
                    continue
                ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
                for ref in ready:
                    job = in_flight.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except ray.exceptions.RayError as err:
                        outcome = Outcome(error=f"the Ray worker was lost ({err.__class__.__name__})")
                    follow = _follow_up(job, outcome, args.retries, field, failed)
                    if follow is None:
                        done += 1
                    elif follow.stage == "train":
                        to_train.appendleft(follow)
                    else:
                        submit(follow)
                running = len({job.plant.plant_id for job in in_flight.values()})
                state = f"{done - len(failed)} done, {running} running, {len(failed)} failed of {len(plants)}"
                progress.update(task, completed=done, state=state)
        return failed
    finally:
        if started:
            ray.shutdown()


def _follow_up(job: _Job, outcome: Outcome, retries: int, field: Path, failed: dict[str, str]) -> Optional[_Job]:
    """The next job of a plant whose stage ended (printing what happened), or None when the plant is finished."""
    name = job.plant.plant_id
    if not outcome.error:
        if job.stage == "train":
            CONSOLE.print(f"{name}: trained", highlight=False)
            return _Job(job.plant, "count", 0)
        record = outcome.record
        interval = record["count_interval"]
        text = interval_text(None if interval is None else tuple(interval), record["interval_level"] or 0.9)
        CONSOLE.print(f"{name}: count {record['count']} ({text})", highlight=False, soft_wrap=True)
        return None
    if job.attempt < retries:
        CONSOLE.print(f"[yellow]warning:[/] {name}: {job.stage} failed, trying again ({job.attempt + 2} of"
                      f" {retries + 1}): {outcome.error}", highlight=False, soft_wrap=True)
        return job._replace(attempt=job.attempt + 1)
    record_failure(field, job.plant, job.stage, outcome.error)
    failed[name] = f"{job.stage}: {outcome.error}"
    CONSOLE.print(f"[bold red]failed:[/] {name}: {job.stage}: {outcome.error}", highlight=False, soft_wrap=True)
    return None


def main(args: BatchArgs) -> int:
    """Run the batch; returns the exit code: 0 when every chosen plant (with --summarise-only, every plant) is
    counted."""
    problem = _check_field(args.output_dir.absolute())
    if problem:
        return _print_errors([problem])
    if args.retries < 0:
        return _print_errors([f"--retries {args.retries}: give 0 or more"])
    try:
        plants = read_manifest(args.manifest)
        chosen = select_plants(plants, args.plants, args.shard)
    except ManifestError as err:
        return _print_errors(err.problems)
    settings = settings_of(args)
    field = args.output_dir.absolute()
    try:
        field.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return _print_errors([f"{field}: cannot create it ({err.strerror}); give --output-dir a folder you can write"])
    share = bool(args.plants) or args.shard is not None
    failed: dict[str, str] = {}
    if not args.summarise_only:
        todo = [plant for plant in chosen if args.redo or finished(field, plant, settings) is None]
        CONSOLE.print(f"{len(chosen)} plants: {len(chosen) - len(todo)} done already, {len(todo)} to count",
                      highlight=False)
        if todo:
            problem = _address_problem(args.address)
            if problem:
                return _print_errors([problem])
            started = time.perf_counter()
            try:
                failed = run_plants(args, todo, settings)
            except ConnectionError as err:
                return _print_errors([f"--address {args.address}: {_one_line(str(err))}"])
            except KeyboardInterrupt:
                return _print_errors([f"stopped; the finished plants are kept in {field}: run the same command"
                                      " again to go on"])
            CONSOLE.print(f"{len(todo) - len(failed)} of {len(todo)} plants counted in"
                          f" {time.perf_counter() - started:.0f} s", highlight=False)
    for name, error in failed.items():
        CONSOLE.print(f"[bold red]failed:[/] {name}: {error}", highlight=False, soft_wrap=True)
    if share and not args.summarise_only:
        CONSOLE.print(f"Once every share has run, ns-cropcount-batch {args.manifest} --output-dir {args.output_dir}"
                      " --summarise-only (with the same counting options) writes the tables", highlight=False,
                      soft_wrap=True)
        return 1 if failed else 0
    rows = write_field(field, plants, settings)
    status = [row["status"] for row in rows]
    CONSOLE.print(f"Wrote {field / PLANTS_FILE}, {PLOTS_FILE}, {PICTURE_FILE}: {status.count('done')} plants"
                  f" counted, {status.count('failed')} failed, {status.count('pending')} pending", highlight=False,
                  soft_wrap=True)
    return 1 if failed or (args.summarise_only and status.count("done") < len(status)) else 0


def entrypoint() -> None:
    """Console script ``ns-cropcount-batch``."""
    sys.exit(main(tyro.cli(BatchArgs)))


if __name__ == "__main__":
    entrypoint()
