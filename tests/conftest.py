"""Shared fixtures: small generated scenes (session-scoped, a few seconds each) and one trained cotton model.

The trained model is the suite's longest stretch, so it trains in the background from the session's first
test on, while the other tests run, and the tests that need it run last (:func:`pytest_collection_modifyitems`).
``.ci/run`` runs the tests in two processes (pytest-xdist, ``--dist loadgroup``); the first to start trains,
into a folder both share, and both wait for it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import pytest

from cropnerf_ns.outputs.atomic import write_text_atomic
from cropnerf_ns.synthetic import SceneConfig, generate_scene

SMALL_SCENE = SceneConfig(num_views=30, width=320, height=240, seed=0)
"""The default cotton plant (about 20 bolls) seen by 30 cameras along the real capture path."""

TRAINING_SCENE = SceneConfig()
"""``cropnerf-synth``'s default scene, the demo's: a cotton plant (20 bolls, about 1.8% of a view) seen by 60
cameras at 320x240, the scene of the crop IoU bar; nerfstudio's split holds out 6. (With 40 of these cameras
the trained model counted 17 of 20, centroid F1 0.92.)"""
TRAINING_ITERATIONS = 1000
"""The CPU preset's whole schedule (``CPU_ITERATIONS`` in method_configs/cropnerf.py; a few minutes on 2 cores)."""
BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
"""One thread per process: the trainer and nerfstudio's data process then share 2 cores without thrashing."""


class TrainedRun(NamedTuple):
    """A finished ``ns-train cropnerf-cpu`` run."""

    workdir: Path
    """Folder training ran in (config.yml's paths are relative to it)."""
    config: Path
    """The run's config.yml, relative to ``workdir``."""
    scene: Path
    """The scene folder it was trained on (absolute)."""


def ns(*args: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """Run a nerfstudio command of this environment in ``cwd``; fail with its output if it fails."""
    result = subprocess.run(
        [str(BIN / args[0]), *args[1:]], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=ENV
    )
    assert result.returncode == 0, f"{' '.join(args)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


TRAINING_TIMEOUT = 1500.0
"""Seconds a CPU training may take (1000 iterations took 4 to 11 minutes on 2 shared cores)."""


def train_command(scene: Path, workdir: Path, iterations: int) -> tuple[list[str], Path]:
    """``ns-train cropnerf-cpu`` on ``scene`` run from ``workdir`` (for :func:`ns`), and the run's config.yml
    relative to ``workdir``.

    A scene inside ``workdir`` is named by its relative path, so config.yml stores it relative, as it does
    for a user who trains from the folder above the scene.
    """
    data = scene.relative_to(workdir) if scene.is_relative_to(workdir) else scene
    command = [
        "ns-train", "cropnerf-cpu", "--data", str(data), "--vis", "tensorboard", "--output-dir", "outputs",
        "--timestamp", "run", "--max-num-iterations", str(iterations), "--machine.seed", "0",
    ]  # fmt: skip
    return command, Path("outputs") / scene.name / "cropnerf-cpu" / "run" / "config.yml"


def train(scene: Path, workdir: Path, iterations: int) -> Path:
    """Train the CPU preset on ``scene`` from ``workdir`` (in the foreground); config.yml relative to ``workdir``."""
    command, config = train_command(scene, workdir, iterations)
    ns(*command, cwd=workdir, timeout=TRAINING_TIMEOUT)
    assert (workdir / config).is_file()
    return config


TRAINED = "trained_cotton"
"""Name of the fixture of the trained model (and of its folder under the session's shared temporary folder)."""


def _needs_model(item: pytest.Item) -> bool:
    return TRAINED in getattr(item, "fixturenames", ())


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: trains a model or needs the suite's trained one; -m 'not slow' skips them")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The tests that need the trained model last (order otherwise kept) and marked ``slow``, and their xdist
    groups: a test's own ``xdist_group`` mark (tests that share a module fixture), else each test that needs the
    model alone (they spread over the processes once it is trained), else one group per module (its module
    fixtures built once)."""
    for item in items:
        if _needs_model(item):
            item.add_marker(pytest.mark.slow)
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid if _needs_model(item) else item.nodeid.split("::")[0]))
    items.sort(key=_needs_model)


def _shared_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """This session's temporary folder common to all xdist processes (each process has its own below it)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session", autouse=True)
def _background_training(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> None:
    """Start training :data:`TRAINING_SCENE` in the background at a process's first test, if a selected test needs
    it; the first process to create the shared folder does it, the others find it there.

    The run (under ``timeout``, so it cannot outlive :data:`TRAINING_TIMEOUT`) writes its exit status to
    ``status`` when it ends; its process group goes to ``pgid``. :func:`pytest_sessionfinish` stops it if the
    session ends first (an interrupt); a failure to start it is written to ``status`` too.
    """
    if not any(map(_needs_model, request.session.items)):
        return
    workdir = _shared_folder(tmp_path_factory) / TRAINED
    try:
        workdir.mkdir()
    except FileExistsError:
        return
    try:
        generate_scene(workdir / "cotton", TRAINING_SCENE)
        command, _ = train_command(workdir / "cotton", workdir, TRAINING_ITERATIONS)
        limit = ["timeout", "--foreground", "-k", "30", str(int(TRAINING_TIMEOUT))]
        run = subprocess.list2cmdline([*limit, str(BIN / command[0]), *command[1:]])
        script = f"{run} > train.log 2>&1; echo $? > status.tmp && mv status.tmp status"
        process = subprocess.Popen(["bash", "-c", script], cwd=workdir, env=ENV, start_new_session=True)
        write_text_atomic(workdir / "pgid", str(process.pid))
    except BaseException as error:
        write_text_atomic(workdir / "status", f"could not start the training: {error!r}")
        raise


def pytest_sessionfinish(session: pytest.Session) -> None:
    """In the process that ends the session (xdist's controller, after its workers, or the only process): stop a
    training still running, so that nothing outlives the suite."""
    factory = getattr(session.config, "_tmp_path_factory", None)
    if hasattr(session.config, "workerinput") or factory is None:
        return
    workdir = _shared_folder(factory) / TRAINED
    pgid, status = workdir / "pgid", workdir / "status"
    if pgid.is_file() and not status.is_file():
        try:
            os.killpg(int(pgid.read_text()), signal.SIGKILL)
        except ProcessLookupError:
            pass
        write_text_atomic(status, "stopped at the end of the session")


@pytest.fixture(scope="session")
def small_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder of :data:`SMALL_SCENE` with exact masks in instances/ (global instance ids)."""
    folder = tmp_path_factory.mktemp("synthetic") / "small"
    generate_scene(folder, SMALL_SCENE)
    return folder


@pytest.fixture(scope="session")
def noisy_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same plant and views as ``small_scene`` with ``moderate`` mask noise in instances/."""
    folder = tmp_path_factory.mktemp("synthetic") / "noisy"
    generate_scene(folder, replace(SMALL_SCENE, mask_noise="moderate"))
    return folder


@pytest.fixture(scope="session")
def trained_cotton(tmp_path_factory: pytest.TempPathFactory) -> TrainedRun:
    """``cropnerf-cpu`` trained once per session on :data:`TRAINING_SCENE` (exact masks, ground truth in the scene),
    by :func:`_background_training`; waits for it.

    Treat it as read-only: every test that needs a trained cotton model shares it.
    """
    workdir = _shared_folder(tmp_path_factory) / TRAINED
    status, pgid = workdir / "status", workdir / "pgid"
    waiting_since = time.time()
    while not status.is_file():
        # the run has TRAINING_TIMEOUT (then ``timeout`` writes its status); starting it takes seconds
        started = pgid.stat().st_mtime if pgid.is_file() else None
        limit = started + TRAINING_TIMEOUT + 60 if started is not None else waiting_since + 300
        assert time.time() < limit, f"the background training left no exit status in {workdir}"
        time.sleep(2)
    log = workdir / "train.log"
    tail = log.read_text(errors="replace")[-3000:] if log.is_file() else ""
    assert status.read_text().strip() == "0", f"ns-train cropnerf-cpu: {status.read_text().strip()}\n{tail}"
    _, config = train_command(workdir / "cotton", workdir, TRAINING_ITERATIONS)
    assert (workdir / config).is_file(), f"no {config} after training:\n{tail}"
    return TrainedRun(workdir=workdir, config=config, scene=workdir / "cotton")
