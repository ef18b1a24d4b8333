"""``ns-cropcount-batch`` on a Ray of this machine (2 CPUs, started once for the module): a manifest of tiny
generated plants counted in points mode as single ``ns-cropcount`` runs count them, a killed worker's plant tried
again, a failing plant reported while the others go on, a rerun that does nothing, a killed batch that loses no
finished plant, the SLURM route (shards, then ``--summarise-only``), and a bad manifest refused with every problem.
The last test trains a plant (``cropnerf-cpu``, 300 iterations) and is ``slow``."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import ray
from PIL import Image

from conftest import ENV
from cropnerf_ns.batch import ManifestError, read_manifest
from cropnerf_ns.batch.field import plot_rows
from cropnerf_ns.cli.batch import BatchArgs, main
from cropnerf_ns.cli.cropcount import CropCountArgs
from cropnerf_ns.cli.cropcount import main as cropcount_main
from cropnerf_ns.synthetic import SceneConfig, generate_scene

TINY = SceneConfig(num_views=16, width=160, height=120, num_instances=6)
"""A cotton plant with 6 bolls seen by 16 cameras at 160x120: a points-mode count in a few seconds."""
PLANTS = (("p1", "A", 0), ("p2", "A", 1), ("p3", "B", 2))
"""(plant id, plot, scene seed) of the module's manifest."""
CLOUDS = ("ground_truth/crop_points.ply", "ground_truth/scene_points.ply")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One Ray of this machine for the module (the batch joins the one its process has)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def write_manifest(folder: Path, rows: list[dict[str, str]], name: str = "field.csv") -> Path:
    """A CSV manifest in ``folder`` with the columns of ``rows``' first row."""
    path = folder / name
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def points_row(plant_id: str, plot: str, scene: str) -> dict[str, str]:
    return {"scene": scene, "plant_id": plant_id, "plot": plot, "genotype": f"G{plot}", "date": "2026-08-01",
            "crop_cloud": f"{scene}/{CLOUDS[0]}", "env_cloud": f"{scene}/{CLOUDS[1]}"}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    """A folder holding the scenes ``s0``, ``s1``, ``s2`` (seeds 0 to 2) and ``field.csv`` listing them."""
    folder = tmp_path_factory.mktemp("field")
    for _, _, seed in PLANTS:
        generate_scene(folder / f"s{seed}", replace(TINY, seed=seed))
    write_manifest(folder, [points_row(plant_id, plot, f"s{seed}") for plant_id, plot, seed in PLANTS])
    return folder


@pytest.fixture(scope="module")
def single_counts(scenes, tmp_path_factory) -> dict[str, dict]:
    """count.json of a single ``ns-cropcount`` run per plant."""
    out = tmp_path_factory.mktemp("single")
    counts = {}
    for plant_id, _, seed in PLANTS:
        scene = scenes / f"s{seed}"
        args = CropCountArgs(data=scene, crop_cloud=scene / CLOUDS[0], env_cloud=scene / CLOUDS[1],
                             output_dir=out / plant_id)
        assert cropcount_main(args) == 0
        counts[plant_id] = json.loads((out / plant_id / "count.json").read_text())
    return counts


@pytest.fixture(scope="module")
def field(scenes) -> Path:
    """The module's manifest counted into ``FIELD``."""
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=scenes / "FIELD")) == 0
    return scenes / "FIELD"


def table(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def same_count(folder: Path, single: dict) -> bool:
    """True if the count folder's count.json has the single run's count, interval and instance centroids."""
    batch = json.loads((folder / "count.json").read_text())
    return (batch["count"], batch["count_interval"], [i["centroid"] for i in batch["instances"]]) == (
        single["count"], single["count_interval"], [i["centroid"] for i in single["instances"]])


def test_the_field_is_counted_as_single_runs_count_each_plant(field, single_counts) -> None:
    rows = table(field / "plants.csv")
    assert [row["plant"] for row in rows] == [plant_id for plant_id, _, _ in PLANTS]
    for row in rows:
        single = single_counts[row["plant"]]
        assert row["status"] == "done" and row["error"] == ""
        assert int(row["count"]) == single["count"]
        assert [int(row["count_lo"]), int(row["count_hi"])] == single["count_interval"]
        assert row["count_folder"] == f"{row['plant']}/count" and row["run_folder"] == ""
        assert (row["genotype"], row["date"]) == (f"G{row['plot']}", "2026-08-01")
        assert same_count(field / row["count_folder"], single)
    plots = {row["plot"]: row for row in table(field / "plots.csv")}
    a = [single_counts["p1"]["count"], single_counts["p2"]["count"]]
    assert plots["A"]["plants"] == "2" and int(plots["A"]["total"]) == sum(a)
    assert float(plots["A"]["mean"]) == pytest.approx(sum(a) / 2, abs=0.005)
    assert plots["B"]["total"] == str(single_counts["p3"]["count"]) and plots["B"]["sd"] == ""
    assert Image.open(field / "field.png").format == "PNG"
    assert not [p for p in field.rglob(".*partial-*")]


def test_a_rerun_does_nothing_and_writes_the_same_tables(field, scenes, capsys) -> None:
    capsys.readouterr()
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in field.rglob("*") if p.is_file()}
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=field)) == 0
    assert "3 plants: 3 done already, 0 to count" in capsys.readouterr().out
    assert sorted(p for p in field.rglob("*") if p.is_file()) == sorted(before)
    for path, (mtime, data) in before.items():
        assert path.read_bytes() == data
        if path.parent != field:  # the plants' results are untouched; the tables are written again, the same
            assert path.stat().st_mtime_ns == mtime


def _pid_of(title: str, deadline: float) -> int:
    """The pid of the process whose command line (Ray's task title, ``ray::<task name>``) is ``title``."""
    while time.monotonic() < deadline:
        for proc in Path("/proc").iterdir():
            try:
                if proc.name.isdigit() and (proc / "cmdline").read_bytes().replace(b"\0", b" ").strip() == title.encode():
                    return int(proc.name)
            except OSError:
                continue
        time.sleep(0.05)
    raise AssertionError(f"no process {title!r} started")


def test_a_killed_worker_is_retried_and_a_failing_plant_reported(scenes, single_counts, tmp_path, capsys) -> None:
    """The worker counting p1 is killed mid-count: p1 is counted on its second try, as a single run counts it;
    p9's crop cloud is cut off: it fails twice (--retries 1) and is reported with its error line."""
    cut = tmp_path / "cut.ply"
    whole = (scenes / "s0" / CLOUDS[0]).read_bytes()
    cut.write_bytes(whole[: len(whole) // 2])
    rows = [points_row("p1", "A", str(scenes / "s0")), {**points_row("p9", "B", str(scenes / "s1")),
                                                        "crop_cloud": str(cut)}]
    manifest = write_manifest(tmp_path, rows)
    codes = []
    batch = threading.Thread(target=lambda: codes.append(main(BatchArgs(manifest=manifest, output_dir=tmp_path / "F"))))
    batch.start()
    try:
        os.kill(_pid_of("ray::count p1", time.monotonic() + 120), signal.SIGKILL)
    finally:
        batch.join(timeout=300)
    assert codes == [1]
    out = capsys.readouterr().out
    assert "p1: count failed, trying again (2 of 2): the Ray worker was lost" in out
    assert "p9: count failed, trying again (2 of 2)" in out
    assert same_count(tmp_path / "F" / "p1" / "count", single_counts["p1"])
    p9 = {row["plant"]: row for row in table(tmp_path / "F" / "plants.csv")}["p9"]
    assert p9["status"] == "failed" and "cut off" in p9["error"] and str(cut) in p9["error"]
    assert f"failed: p9: count: {cut}" in out.replace("\n", " ")
    assert json.loads((tmp_path / "F" / "p9" / "failed.json").read_text())["stage"] == "count"
    assert not (tmp_path / "F" / "p9" / "count").exists()
    assert not [p for p in (tmp_path / "F").rglob(".*partial-*")]


def test_a_killed_batch_loses_no_finished_plant(scenes, single_counts, tmp_path, capsys) -> None:
    """A batch (its own process, on the module's Ray through --address) killed once a plant is done; the same
    command again keeps that plant and counts the rest."""
    field = tmp_path / "F"
    command = [sys.executable, "-m", "cropnerf_ns.cli.batch", str(scenes / "field.csv"), "--output-dir", str(field),
               "--address", ray.get_runtime_context().gcs_address]
    driver = subprocess.Popen(command, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while not list(field.glob("*/plant.json")) and time.monotonic() < deadline and driver.poll() is None:
            time.sleep(0.05)
        os.killpg(driver.pid, signal.SIGKILL)
    finally:
        driver.wait(timeout=60)
    kept = {p.parent.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in field.glob("*/plant.json")}
    assert 1 <= len(kept) < len(PLANTS), "the batch was not killed mid-field"
    capsys.readouterr()
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=field)) == 0
    assert f"3 plants: {len(kept)} done already, {3 - len(kept)} to count" in capsys.readouterr().out
    for plant_id, (mtime, data) in kept.items():
        record = field / plant_id / "plant.json"
        assert (record.stat().st_mtime_ns, record.read_bytes()) == (mtime, data)
    for plant_id, single in single_counts.items():
        assert same_count(field / plant_id / "count", single)


def test_slurm_shards_then_summarise_only_write_the_full_runs_tables(scenes, field, tmp_path, capsys) -> None:
    """Two shards (as two SLURM array tasks run them) into one folder, then --summarise-only: the tables of the
    whole run, byte for byte; a shard alone writes no table, and a summary before the last shard lists it pending."""
    shards = tmp_path / "F"
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=shards, shard="0/2")) == 0
    assert sorted(p.name for p in shards.iterdir()) == ["p1", "p3"]
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=shards, summarise_only=True)) == 1
    assert [row["status"] for row in table(shards / "plants.csv")] == ["done", "pending", "done"]
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=shards, shard="1/2")) == 0
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=shards, summarise_only=True)) == 0
    for name in ("plants.csv", "plots.csv"):
        assert (shards / name).read_text() == (field / name).read_text()
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=tmp_path / "G", plants=("p2",))) == 0
    assert sorted(p.name for p in (tmp_path / "G").iterdir()) == ["p2"]


def test_a_bad_manifest_is_refused_with_every_problem_before_anything_starts(scenes, tmp_path, capsys) -> None:
    rows = [
        {**points_row("p1", "A", str(scenes / "s0")), "colour": "red"},
        {**points_row("p2", "A", str(scenes / "s0")), "scene": str(tmp_path / "nowhere"), "colour": ""},
        {**points_row("p1", "B", str(scenes / "s1")), "colour": ""},
        {**points_row("p4", "B", str(scenes / "s2")), "env_cloud": "", "colour": ""},
        {**points_row("p5", "B", str(scenes / "s2")), "crop_cloud": "missing.ply", "colour": ""},
        {**points_row("p 6", "B", str(scenes / "s2")), "colour": ""},
    ]
    manifest = write_manifest(tmp_path, rows)
    capsys.readouterr()
    assert main(BatchArgs(manifest=manifest, output_dir=tmp_path / "F")) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert all(line.startswith(f"error: {manifest}") for line in lines), lines
    expected = ["unknown column 'colour'", "line 3: scene folder", "line 4: plant id 'p1' is also on line 2",
                "line 5: crop_cloud without env_cloud", "line 6: crop_cloud missing.ply not found",
                "line 7: plant id 'p 6' cannot name a folder"]
    assert len(lines) == len(expected)
    for words in expected:
        assert any(words in line for line in lines), (words, lines)
    assert not (tmp_path / "F").exists()
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=tmp_path / "F", plants=("p7",), shard="2/2")) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("error: --plants: p7 not in the manifest") and lines[1].startswith("error: --shard 2/2")
    assert not (tmp_path / "F").exists()


def test_an_address_where_no_ray_answers_is_refused_in_one_line(scenes, tmp_path, capsys) -> None:
    with socket.socket() as closed:
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]
    capsys.readouterr()
    assert main(BatchArgs(manifest=scenes / "field.csv", output_dir=tmp_path / "F", address=f"127.0.0.1:{port}")) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith(f"error: --address 127.0.0.1:{port}: no Ray cluster answers there")
    assert not list((tmp_path / "F").iterdir())


def test_a_yaml_manifest_reads_as_its_csv(scenes, tmp_path) -> None:
    entries = "".join(
        f"- {{scene: s{seed}, plant_id: {plant_id}, plot: {plot}, genotype: G{plot}, date: 2026-08-01,"
        f" crop_cloud: s{seed}/{CLOUDS[0]}, env_cloud: s{seed}/{CLOUDS[1]}}}\n" for plant_id, plot, seed in PLANTS
    )  # the unquoted date reads as a date, which the manifest keeps as its ISO text
    path = scenes / "field.yaml"
    path.write_text("plants:\n" + entries)
    assert read_manifest(path) == read_manifest(scenes / "field.csv")
    bad = tmp_path / "bad.yml"
    bad.write_text("- {scene: s0, plant_id: [1, 2]}\n- {plot: A}\n")
    with pytest.raises(ManifestError) as err:
        read_manifest(bad)
    assert [problem.split(": ")[0:2] for problem in err.value.problems] == [
        [f"{bad} entry 1", "not a mapping of column names to single values; write scene"],
        [f"{bad} entry 2", "no scene; give every plant a scene"],
        [f"{bad} entry 2", "no plant_id; give every plant a plant_id"],
    ]


def test_plot_rows() -> None:
    def row(plot: str, status: str, count: str = "") -> dict[str, str]:
        return {"plot": plot, "status": status, "count": count}

    rows = [row("A", "done", "4"), row("B", "done", "3"), row("A", "done", "6"), row("A", "failed"), row("", "pending")]
    assert plot_rows(rows) == [
        {"plot": "A", "plants": "2", "total": "10", "mean": "5.00", "sd": "1.41", "not_counted": "1"},
        {"plot": "B", "plants": "1", "total": "3", "mean": "3.00", "sd": "", "not_counted": "0"},
        {"plot": "(no plot)", "plants": "0", "total": "0", "mean": "", "sd": "", "not_counted": "1"},
    ]


TRAINING_ITERATIONS = 300
"""A short run of the CPU preset: the plant's surface forms (30 iterations left none to count), not a good count."""


@pytest.mark.slow
def test_a_plant_without_clouds_is_trained_then_counted(tmp_path) -> None:
    """A row with neither config nor clouds trains ``cropnerf-cpu`` (FIELD/<id>/run), then counts it; a row with
    that run's config.yml counts it (count only) as the batch counted its own training."""
    generate_scene(tmp_path / "s", SceneConfig(num_views=40, width=160, height=120, seed=0))
    manifest = write_manifest(tmp_path, [{"scene": "s", "plant_id": "t1", "plot": "A"}])
    args = BatchArgs(manifest=manifest, output_dir=tmp_path / "F", max_num_iterations=TRAINING_ITERATIONS,
                     report=False)
    assert main(args) == 0
    run = tmp_path / "F" / "t1" / "run"
    assert (run / "config.yml").is_file() and list((run / "nerfstudio_models").glob("step-*.ckpt"))
    assert not (tmp_path / "F" / "t1" / ".training").exists()
    row = table(tmp_path / "F" / "plants.csv")[0]
    assert row["status"] == "done" and row["run_folder"] == "t1/run" and row["count_folder"] == "t1/count"
    trained = json.loads((tmp_path / "F" / "t1" / "count" / "count.json").read_text())
    assert row["count"] == str(trained["count"])
    again = write_manifest(tmp_path, [{"scene": "s", "plant_id": "c1", "config": str(run / "config.yml")}],
                           "again.csv")
    assert main(BatchArgs(manifest=again, output_dir=tmp_path / "G", report=False)) == 0
    counted = json.loads((tmp_path / "G" / "c1" / "count" / "count.json").read_text())
    assert counted["count"] == trained["count"]
