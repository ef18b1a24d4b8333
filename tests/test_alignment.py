"""Clouds a few centimetres off the cameras' frame (poses and clouds from two reconstructions) never pass silently."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from counting_scenes import write_ply
from cropnerf_ns.cli.cropcount import CropCountArgs, main
from cropnerf_ns.counting import CountingConfig
from cropnerf_ns.data.scene import load_scene
from cropnerf_ns.export.scene_check import crop_alignment

DIRECTION = np.array([0.6, -0.48, 0.64])
"""A unit direction of the shift, off every axis."""


def _clouds(scene: Path) -> tuple[np.ndarray, np.ndarray]:
    read = lambda path: np.asarray(o3d.io.read_point_cloud(str(path)).points)  # noqa: E731
    return read(scene / "ground_truth" / "crop_points.ply"), read(scene / "ground_truth" / "scene_points.ply")


@pytest.mark.parametrize("shift_cm", [0, 1, 3, 5, 10])
def test_clouds_shifted_off_the_poses_are_warned_of_with_the_offset_or_refused(noisy_scene, tmp_path, capsys, shift_cm):
    crop, env = _clouds(noisy_scene)
    shift = DIRECTION * shift_cm / 100
    args = CropCountArgs(
        data=noisy_scene, crop_cloud=write_ply(tmp_path / "crop.ply", crop + shift),
        env_cloud=write_ply(tmp_path / "env.ply", env + shift), output_dir=tmp_path / "out",
        counting=CountingConfig(), report=False,
    )
    code = main(args)
    out = capsys.readouterr().out
    warned = [line for line in out.splitlines() if "lines up best with the masks when shifted by" in line]
    if shift_cm == 0:
        assert code == 0 and not warned, out
        return
    if code == 1:  # refused: the clouds do not line up at all
        assert out.startswith("error: ") and "crop.ply" in out and not (tmp_path / "out").exists()
        return
    assert code == 0 and len(warned) == 1, out
    summary = json.loads((tmp_path / "out" / "count.json").read_text())
    assert any("lines up best with the masks" in w for w in summary["warnings"])
    numbers = warned[0].split("shifted by (")[1].split(")")[0]
    offset = np.array([float(x) for x in numbers.split(",")])
    assert np.linalg.norm(offset + shift) < 0.25 * np.linalg.norm(shift)  # the shift that undoes it


def test_the_alignment_search_is_seeded_and_finds_a_shift_along_each_axis(noisy_scene):
    scene = load_scene(noisy_scene)
    crop, _ = _clouds(noisy_scene)
    for axis in np.eye(3):
        first = crop_alignment(scene, crop + 0.02 * axis, 0.04)
        again = crop_alignment(scene, crop + 0.02 * axis, 0.04)
        assert np.array_equal(first.offset, again.offset)
        assert np.linalg.norm(first.offset + 0.02 * axis) < 0.004
        assert first.best_share > first.share
