"""The count folder is written as a whole: checked before any work, replaced in one step, locked, never mixed."""

from __future__ import annotations

import errno
import os
import shutil
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest

import cropnerf_ns.cli.cropcount as cropcount
from counting_scenes import sphere_scene
from cropnerf_ns.cli.cropcount import CropCountArgs, main
from cropnerf_ns.counting import CountingConfig
from cropnerf_ns.outputs.atomic import FolderReplacement, OutputError
from cropnerf_ns.outputs.count_folder import COUNT_FILES, read_count


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    centres = [(0.0, 0.0, 0.0), (0.07, 0.0, 0.0)]
    return sphere_scene(tmp_path_factory.mktemp("scene"), centres, [0.03, 0.03], 120, 90, np.random.default_rng(1))


def _args(scene: Path, out: Path, **kwargs) -> CropCountArgs:
    return CropCountArgs(data=scene, crop_cloud=scene / "crop.ply", env_cloud=scene / "env.ply", output_dir=out,
                         counting=CountingConfig(), report=False, **kwargs)


def _one_error(capsys) -> str:
    text = (capsys.readouterr().out).strip()
    assert "Traceback" not in text and len(text.splitlines()) == 1, text
    assert text.startswith("error: ")
    return text


@pytest.fixture
def no_counting(monkeypatch):
    """Fails the test if a count starts: the checks must come before any work."""
    def refuse(*args, **kwargs):
        raise AssertionError("the count ran before the output folder was checked")

    monkeypatch.setattr(cropcount, "count_instances", refuse)


def _listing(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_a_previous_count_is_replaced_not_merged(scene, tmp_path):
    out = tmp_path / "out"
    assert main(_args(scene, out, picture=True)) == 0
    assert (out / "instances.png").is_file()
    assert main(_args(scene, out)) == 0
    assert sorted(p.name for p in out.iterdir()) == ["count.json", "instances.csv", "instances.ply"]
    assert read_count(out).count == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder, no lock left beside it


def test_an_unwritable_output_folder_is_refused_before_any_work(scene, tmp_path, capsys, no_counting):
    if os.geteuid() == 0:  # root writes any mode bits: take a folder no one can create files in
        parent = Path("/proc/cropnerf-unwritable")
    else:
        parent = tmp_path / "read-only"
        parent.mkdir()
        parent.chmod(0o500)
    assert main(_args(scene, parent / "out")) == 1
    line = _one_error(capsys)
    assert str(parent) in line and "--output-dir" in line


def test_too_little_free_space_is_refused_before_any_work(scene, tmp_path, capsys, no_counting, monkeypatch):
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 10**6, 10**6))
    assert main(_args(scene, tmp_path / "out")) == 1
    line = _one_error(capsys)
    assert "1 MB free" in line and "free some space" in line
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_while_writing_leaves_the_previous_count_whole(scene, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    assert main(_args(scene, out)) == 0
    before = _listing(out)
    capsys.readouterr()

    def half_then_full(folder: Path, *args) -> None:
        (folder / "instances.ply").write_bytes(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(cropcount, "write_count_files", half_then_full)
    assert main(_args(scene, out)) == 1
    assert "No space left on device" in _one_error(capsys)
    assert _listing(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_second_writer_of_the_same_folder_is_refused(scene, tmp_path, capsys, no_counting):
    out = tmp_path / "out"
    with FolderReplacement(out, COUNT_FILES, "give another folder"):
        assert main(_args(scene, out)) == 1
        line = _one_error(capsys)
        assert "another ns-cropcount is writing this folder" in line and str(out) in line
    assert not out.exists()


def test_a_killed_runs_staging_folder_is_removed_and_reported(scene, tmp_path, capsys):
    out = tmp_path / "out"
    stale = tmp_path / ".out.partial-killed"
    stale.mkdir()
    (stale / "instances.ply").write_bytes(b"half")
    assert main(_args(scene, out)) == 0
    assert not stale.exists()
    assert f"warning: removed {stale}, left by a count that was stopped" in capsys.readouterr().out


def test_a_folder_of_other_files_is_never_replaced(scene, tmp_path, capsys, no_counting):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "IMG_0001.jpg").write_bytes(b"a photo")
    assert main(_args(scene, out)) == 1
    line = _one_error(capsys)
    assert "IMG_0001.jpg" in line and "not a count's" in line
    assert _listing(out) == {"IMG_0001.jpg": b"a photo"}


def test_the_replacement_swaps_whole_folders(tmp_path):
    target = tmp_path / "count"
    target.mkdir()
    (target / "count.json").write_text("old")
    (target / "instances.png").write_text("old picture")
    with FolderReplacement(target, COUNT_FILES, "fix") as out:
        out.commit(lambda folder: (folder / "count.json").write_text("new"))
    assert _listing(target) == {"count.json": b"new"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["count"]
    with pytest.raises(OutputError, match="is a file, not a folder"):
        FolderReplacement(target / "count.json", COUNT_FILES, "fix")
