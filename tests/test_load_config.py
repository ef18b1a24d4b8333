"""``ns-cropcount --load-config``: a trained cotton model counted from another folder, and its refusals.

Uses the session's one training run (``trained_cotton`` in conftest.py); one
``ns-cropcount`` subprocess (module fixture, a minute or two on 2 CPU cores)
serves the checks of the count and of the files. The refusals run in-process
and stop before any model is loaded.
"""

from __future__ import annotations

import copy
import inspect
import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from PIL import Image
from scipy.spatial import cKDTree

from conftest import BIN, ENV, TrainedRun
from cropnerf_ns.cli.cropcount import CropCountArgs, main
from cropnerf_ns.export.loading import inspect_run, load_trained
from cropnerf_ns.export.scoring import centroid_scores

MIN_F1 = 0.8
"""Centroid F1 (Hungarian matching within one radius of a true centre): the issue's bar."""


ONE_COUNT = pytest.mark.xdist_group("tests/test_load_config.py::counted")
"""The tests that read the module's one count (``counted``) run in one process, so it is made once."""


def _cropcount(*args: str, cwd: Path, timeout: float = 1200) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "ns-cropcount"), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=ENV)


@pytest.fixture(scope="module")
def counted(trained_cotton: TrainedRun, tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess, Path]:
    """``ns-cropcount --load-config`` on the trained run, from a folder that is not the training folder."""
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    done = _cropcount("--load-config", str(trained_cotton.workdir / trained_cotton.config), "--output-dir", "count",
                      cwd=elsewhere)
    return done, elsewhere / "count"


@ONE_COUNT
def test_the_trained_model_counts_the_true_crops_in_the_transforms_json_frame(counted, trained_cotton) -> None:
    done, out = counted
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    lines = done.stdout.strip().splitlines()
    result = json.loads((out / "count.json").read_text())
    assert lines[-1] == f"Count: {result['count']}"
    assert any(line.startswith(f"Scene: {trained_cotton.scene}") and "training folder" in line for line in lines)
    assert (f"To see the instances over the scene: cd {trained_cotton.workdir} && ns-viewer --load-config"
            f" {trained_cotton.config} (then enter {out} as its Count folder)") in lines
    truth = json.loads((trained_cotton.scene / "ground_truth.json").read_text())
    centres = np.array([inst["center"] for inst in truth["instances"]])
    radii = np.array([inst["diameter"] / 2 for inst in truth["instances"]])
    predicted = np.array([inst["centroid"] for inst in result["instances"]]).reshape(-1, 3)
    precision, recall, f1 = centroid_scores(predicted, centres, radii)
    print(f"count {result['count']} (true {truth['count']}), centroid P {precision:.2f} R {recall:.2f} F1 {f1:.2f}")
    assert abs(result["count"] - truth["count"]) <= 1
    assert f1 >= MIN_F1


@ONE_COUNT
def test_the_clouds_are_on_the_plant_with_colour_and_crop_probability(counted, trained_cotton) -> None:
    done, out = counted
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    names = {p.name for p in out.iterdir()}
    assert names == {"count.json", "instances.ply", "instances.csv", "env.ply", "crop.ply", "instances.png", "report.html"}
    env = o3d.t.io.read_point_cloud(str(out / "env.ply"))
    crop = o3d.t.io.read_point_cloud(str(out / "crop.ply"))
    for cloud in (env, crop):
        assert {"positions", "colors", "crop_probability"} <= set(cloud.point)
    env_points = env.point.positions.numpy().astype(np.float64)
    crop_prob = crop.point.crop_probability.numpy().ravel()
    assert len(env_points) > 20000 and crop.point.positions.shape[0] > 2000
    assert crop_prob.min() > 0.5
    surface = np.asarray(o3d.io.read_point_cloud(str(trained_cotton.scene / "ground_truth" / "scene_points.ply")).points)
    distance, _ = cKDTree(surface).query(env_points)
    print(f"env: {len(env_points)} points, median {np.median(distance) * 1000:.1f} mm from the true surface,"
          f" {np.mean(env_points[:, 2] > 0.02):.0%} above the ground")
    assert np.median(distance) < 0.015  # on surfaces, in the transforms.json frame (9.8 mm measured on the demo scene)
    assert np.mean(env_points[:, 2] > 0.02) > 0.8  # aimed at the plant, not the ground
    picture = Image.open(out / "instances.png")
    assert picture.format == "PNG" and picture.size[0] > 600


@ONE_COUNT
def test_points_mode_on_the_written_clouds_gives_the_same_count(counted, trained_cotton, tmp_path) -> None:
    """A user who counts the written env.ply and crop.ply again gets the count --load-config printed: positions are
    written at full precision (float32 files had moved the size estimate by 0.1 % and a count of the independent
    cotton render from 19 to 20)."""
    done, out = counted
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    args = CropCountArgs(data=trained_cotton.scene, crop_cloud=out / "crop.ply", env_cloud=out / "env.ply",
                         output_dir=tmp_path / "again")
    assert main(args) == 0
    first = json.loads((out / "count.json").read_text())
    again = json.loads((tmp_path / "again" / "count.json").read_text())
    assert again["count"] == first["count"]
    assert again["parameters"]["instance_diameter_passes"] == first["parameters"]["instance_diameter_passes"]
    assert [i["centroid"] for i in again["instances"]] == [i["centroid"] for i in first["instances"]]


@ONE_COUNT
def test_the_viewer_draws_the_count_on_the_plant(counted, trained_cotton, tmp_path, monkeypatch) -> None:
    """nerfstudio's viewer, built on the trained pipeline, draws the count of ``<run folder>/cropcount`` (or of the
    panel's folder) for each browser that connects and on each edit of the model's controls: the instances' points
    and one label per instance, placed where the export's own fit of the model's cameras maps the transforms.json
    frame (an independent route to the frame)."""
    from nerfstudio.configs.base_config import ViewerConfig
    from nerfstudio.viewer.viewer import Viewer

    done, out = counted
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    trained = load_trained(inspect_run(trained_cotton.workdir / trained_cotton.config))
    model, run = trained.pipeline.model, tmp_path / "run"
    viewer = Viewer(ViewerConfig(websocket_host="127.0.0.1"), log_filename=run / "viewer_log_filename.txt",
                    datapath=trained_cotton.scene, pipeline=trained.pipeline)
    try:
        assert model.count_status.value == ""  # nothing is drawn before a browser connects
        connect = [cb for cb in viewer.viser_server._client_connect_cb if getattr(cb, "__self__", None) is
                   model.count_status]
        assert len(connect) == 1
        connect[0](None)  # what viser runs once a browser has connected (its first camera message)
        deadline = time.monotonic() + 30
        while not model.count_status.value and time.monotonic() < deadline:
            time.sleep(0.1)
        assert model.count_status.value.startswith(f"error: {run / 'cropcount' / 'count.json'}: no count there; run")
        drawn: dict[str, list] = {"clouds": [], "labels": []}
        scene = viewer.viser_server.scene
        for kind, method in (("clouds", "add_point_cloud"), ("labels", "add_label")):
            original = getattr(scene, method)
            record = lambda *a, _o=original, _k=kind, **kw: drawn[_k].append(  # noqa: E731
                inspect.signature(_o).bind(*a, **kw).arguments) or _o(*a, **kw)
            monkeypatch.setattr(scene, method, record)

        def status_becomes(text: str) -> str:
            deadline = time.monotonic() + 30  # the viewer runs each control's callback in a thread
            while not model.count_status.value.startswith(text) and time.monotonic() < deadline:
                time.sleep(0.1)
            return model.count_status.value

        result = json.loads((out / "count.json").read_text())
        shutil.copytree(out, run / "cropcount")
        model.count_folder.value = ""  # an edit of the panel's folder draws again; empty is the run's count
        lo, hi = result["count_interval"]
        status = status_becomes("Count:")
        assert status.startswith(f"Count: {result['count']}, 90 % interval {lo}-{hi}; ")
        assert status.endswith(f"ids marked ? ({run / 'cropcount'})")
        cloud = o3d.t.io.read_point_cloud(str(out / "instances.ply"))
        ids = cloud.point.instance.numpy().reshape(-1)
        points = trained.frame.to_data(drawn["clouds"][-1]["points"].astype(np.float64) / 10)
        np.testing.assert_allclose(points, cloud.point.positions.numpy()[ids >= 0], atol=1e-4)
        labels = drawn["labels"][-result["count"]:]
        assert [label_kw["text"] for label_kw in labels] == [
            f"{i['id']}{'?' if i['confidence'] < 0.8 else ''}" for i in result["instances"]
        ]
        centroids = trained.frame.to_data(np.array([label_kw["position"] for label_kw in labels]) / 10)
        np.testing.assert_allclose(centroids, [i["centroid"] for i in result["instances"]], atol=1e-4)

        model.count_shown.value = False
        assert status_becomes("hidden") == "hidden" and model.count_overlay.shown is None
        model.count_folder.value = str(tmp_path / "nowhere")
        model.count_shown.value = True
        assert status_becomes("error:").startswith(f"error: {tmp_path / 'nowhere' / 'count.json'}: no count there")
        assert model.count_overlay.shown is None
    finally:
        viewer.viser_server.stop()


def test_views_without_masks_are_left_out_and_the_count_holds(trained_cotton, tmp_path) -> None:
    sparse = shutil.copytree(trained_cotton.scene, tmp_path / "sparse")
    for mask in sorted((sparse / "instances").glob("*.png"))[::3]:
        mask.unlink()  # 40 of the 60 views keep their masks
    done = _cropcount("--load-config", str(trained_cotton.workdir / trained_cotton.config), "--data", str(sparse),
                      "--output-dir", "count", cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads((tmp_path / "count" / "count.json").read_text())
    truth = json.loads((sparse / "ground_truth.json").read_text())
    print(f"count {result['count']} of {truth['count']} with {result['parameters']['num_masked_views']} masked views")
    assert result["parameters"]["num_masked_views"] == 40
    assert not any("views have masks" in warning for warning in result["warnings"])  # 40 of 60 is enough
    assert abs(result["count"] - truth["count"]) <= 1


def test_a_changed_scene_and_a_file_as_output_dir_are_refused(trained_cotton, tmp_path, capsys) -> None:
    config = trained_cotton.workdir / trained_cotton.config
    scene = tmp_path / "moved"
    shutil.copytree(trained_cotton.scene, scene)
    meta = json.loads((scene / "transforms.json").read_text())
    meta["frames"][0]["transform_matrix"][2][3] += 0.3
    (scene / "transforms.json").write_text(json.dumps(meta))
    assert main(CropCountArgs(load_config=config, data=scene, output_dir=tmp_path / "out")) == 1
    line = _error_line(capsys)
    assert "moved" in line and "not those the model was trained on" in line
    taken = tmp_path / "taken"
    taken.write_text("")
    assert main(CropCountArgs(load_config=config, output_dir=taken)) == 1
    assert "is a file" in _error_line(capsys)
    assert not (tmp_path / "out").exists()


def test_a_run_whose_scene_moved_asks_for_data(trained_cotton, tmp_path, capsys) -> None:
    run = tmp_path / "copied_run"
    shutil.copytree((trained_cotton.workdir / trained_cotton.config).parent, run)
    assert main(CropCountArgs(load_config=run / "config.yml")) == 1
    line = _error_line(capsys)
    assert "config.yml" in line and "--data" in line


def test_a_checkpoint_of_another_model_version_is_refused(trained_cotton, tmp_path, capsys) -> None:
    import torch

    run = tmp_path / "old_run"
    shutil.copytree((trained_cotton.workdir / trained_cotton.config).parent, run)
    checkpoint = next((run / "nerfstudio_models").glob("step-*.ckpt"))
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    key = next(k for k in state["pipeline"] if k.endswith("mlp_crop.layers.0.weight"))
    state["pipeline"][key] = torch.zeros(64, 3)
    torch.save(state, checkpoint)
    assert main(CropCountArgs(load_config=run / "config.yml", data=trained_cotton.scene, output_dir=tmp_path / "out")) == 1
    line = _error_line(capsys)
    assert "another version of cropnerf_ns" in line and "mlp_crop" in line
    assert not (tmp_path / "out").exists()


def test_a_method_without_a_crop_field_is_refused(small_scene, tmp_path, capsys) -> None:
    from nerfstudio.configs.method_configs import method_configs

    config = copy.deepcopy(method_configs["nerfacto"])
    config.output_dir, config.timestamp = tmp_path / "outputs", "run"
    config.pipeline.datamanager.data = small_scene
    config.save_config()
    path = config.get_base_dir() / "config.yml"
    assert main(CropCountArgs(load_config=path)) == 1
    line = _error_line(capsys)
    assert "'nerfacto' has no crop field" in line and "ns-train cropnerf" in line


def test_a_run_without_checkpoint_is_refused(small_scene, tmp_path, capsys) -> None:
    from cropnerf_ns.plugin import cropnerf_cpu

    config = copy.deepcopy(cropnerf_cpu.config)
    config.output_dir, config.timestamp = tmp_path / "outputs", "run"
    config.pipeline.datamanager.data = small_scene
    config.save_config()
    assert main(CropCountArgs(load_config=config.get_base_dir() / "config.yml")) == 1
    line = _error_line(capsys)
    assert "nerfstudio_models" in line and "no checkpoint" in line
    assert main(CropCountArgs(load_config=tmp_path / "nothing.yml")) == 1
    assert "nothing.yml" in _error_line(capsys)


def _error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = [line for line in (captured.out + captured.err).strip().splitlines() if line.strip()]
    assert "Traceback" not in "\n".join(lines)
    errors = [line for line in lines if line.startswith("error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], "\n".join(lines)
    return errors[0]
