"""Shared fixtures: small generated scenes (session-scoped, a few seconds each) and one trained cotton model."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import pytest

from cropnerf_ns.synthetic import SceneConfig, generate_scene

SMALL_SCENE = SceneConfig(num_views=30, width=320, height=240, seed=0)
"""The default cotton plant (about 20 bolls) seen by 30 cameras along the real capture path."""

TRAINING_SCENE = SceneConfig()
"""``cropnerf-synth``'s default scene, the demo's: a cotton plant (20 bolls, about 1.8% of a view) seen by 60
cameras at 320x240, as issue 8's bar scene; nerfstudio's split holds out 6. (With 40 of these cameras the
trained model counted 17 of 20, centroid F1 0.92: see issue 8.)"""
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


def train(scene: Path, workdir: Path, iterations: int) -> Path:
    """Train the CPU preset on ``scene`` from ``workdir``; the run's config.yml relative to ``workdir``.

    A scene inside ``workdir`` is named by its relative path, so config.yml stores it relative, as it does
    for a user who trains from the folder above the scene.
    """
    data = scene.relative_to(workdir) if scene.is_relative_to(workdir) else scene
    ns(
        "ns-train", "cropnerf-cpu", "--data", str(data), "--vis", "tensorboard", "--output-dir", "outputs",
        "--timestamp", "run", "--max-num-iterations", str(iterations), "--machine.seed", "0",
        cwd=workdir, timeout=1200,
    )  # fmt: skip
    config = Path("outputs") / scene.name / "cropnerf-cpu" / "run" / "config.yml"
    assert (workdir / config).is_file()
    return config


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
    """``cropnerf-cpu`` trained once per session on :data:`TRAINING_SCENE` (exact masks, ground truth in the scene).

    Treat it as read-only: every test that needs a trained cotton model shares it.
    """
    workdir = tmp_path_factory.mktemp("trained_cotton")
    scene = workdir / "cotton"
    generate_scene(scene, TRAINING_SCENE)
    return TrainedRun(workdir=workdir, config=train(scene, workdir, TRAINING_ITERATIONS), scene=scene)
