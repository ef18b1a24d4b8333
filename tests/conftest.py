"""Shared fixtures: small generated scenes (session-scoped, a few seconds each)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from cropnerf_ns.synthetic import SceneConfig, generate_scene

SMALL_SCENE = SceneConfig(num_views=30, width=320, height=240, seed=0)
"""The default cotton plant (about 20 bolls) seen by 30 cameras along the real capture path."""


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
