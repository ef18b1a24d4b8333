"""ns-cropcount (points mode): outputs, atomic writes and one clear error per bad input."""

from __future__ import annotations

import csv
from dataclasses import replace
import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from PIL import Image
from scipy import ndimage

from counting_scenes import sphere_scene, write_ply
from cropnerf_ns.outputs.atomic import atomic_path
from cropnerf_ns.outputs.count_folder import CountError, read_count
from cropnerf_ns.cli.cropcount import CropCountArgs, few_masks_warning, landing_warning, main, masks_wanted
from cropnerf_ns.counting import CountingConfig, CountingResult
from cropnerf_ns.data import load_scene

CENTERS = [(0.0, 0.0, 0.0), (0.06, 0.0, 0.0), (0.0, 0.2, 0.05)]
RADII = [0.03, 0.03, 0.03]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return sphere_scene(tmp_path_factory.mktemp("scene"), CENTERS, RADII, 160, 120, np.random.default_rng(0))


def _args(scene: Path, out: Path, crop: str = "crop.ply", env: str = "env.ply", data: Path | None = None):
    return CropCountArgs(data=data or scene, crop_cloud=scene / crop if isinstance(crop, str) else crop,
                         env_cloud=scene / env, output_dir=out, counting=CountingConfig())


def test_outputs(scene, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(_args(scene, out)) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == "Count: 3"
    result = json.loads((out / "count.json").read_text())
    lo, hi = result["count_interval"]
    assert lines[-2].startswith(f"90 % interval {lo}-{hi}; 0 of 3 instances doubtful")
    assert lo <= 3 <= hi and result["interval_level"] == 0.9
    assert result["count"] == 3 and len(result["instances"]) == 3
    inst = result["instances"][0]
    assert set(inst) >= {"id", "centroid", "num_points", "bbox_min", "bbox_max", "diameter", "confidence",
                         "views_seen", "mean_reliability"}
    assert all(i["confidence"] == 1.0 and i["views_seen"] >= 10 and 0 < i["mean_reliability"] <= 1
               for i in result["instances"])
    centroids = np.array([i["centroid"] for i in result["instances"]])
    nearest = np.linalg.norm(centroids[:, None] - np.array(CENTERS)[None], axis=2)
    assert sorted(nearest.argmin(axis=1).tolist()) == [0, 1, 2] and nearest.min(axis=1).max() < 0.006
    for i in result["instances"]:
        assert i["diameter"] == pytest.approx(0.06, rel=0.15)
        assert np.all(np.array(i["bbox_min"]) <= i["centroid"]) and np.all(np.array(i["bbox_max"]) >= i["centroid"])
    assert result["parameters"]["variant"] == "cropnerf+" and result["parameters"]["normalisation_scale"] > 0
    cloud = o3d.t.io.read_point_cloud(str(out / "instances.ply"))
    ids = cloud.point.instance.numpy().reshape(-1)
    assert len(ids) == sum(i["num_points"] for i in result["instances"]) + np.count_nonzero(ids == -1)
    assert sorted(np.unique(ids[ids >= 0]).tolist()) == [0, 1, 2]
    colours = cloud.point.colors.numpy()
    assert len(np.unique(colours[ids >= 0].round(3), axis=0)) == 3
    rows = list(csv.DictReader((out / "instances.csv").open()))
    assert [int(r["id"]) for r in rows] == [0, 1, 2]
    assert float(rows[0]["diameter"]) == pytest.approx(result["instances"][0]["diameter"], rel=1e-4)
    assert int(rows[0]["views_seen"]) == result["instances"][0]["views_seen"]
    assert float(rows[0]["confidence"]) == result["instances"][0]["confidence"]
    assert sorted(p.name for p in out.iterdir()) == ["count.json", "instances.csv", "instances.ply", "report.html"]


def test_variant_and_seed_options(scene, tmp_path):
    args = CropCountArgs(data=scene, crop_cloud=scene / "crop.ply", env_cloud=scene / "env.ply",
                         output_dir=tmp_path, counting=CountingConfig(variant="full", num_subclusters=6, seed=3))
    assert main(args) == 0
    params = json.loads((tmp_path / "count.json").read_text())["parameters"]
    assert (params["variant"], params["num_subclusters"], params["seed"]) == ("full", 6, 3)


def test_atomic_path_keeps_the_old_file_on_failure(tmp_path):
    target = tmp_path / "count.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash while writing")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["count.json"]


def test_a_failed_count_leaves_previous_outputs_untouched(scene, tmp_path):
    out = tmp_path / "out"
    assert main(_args(scene, out)) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    far = write_ply(tmp_path / "far.ply", np.asarray(o3d.io.read_point_cloud(str(scene / "crop.ply")).points) + 50)
    assert main(_args(scene, out, crop=far)) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def _error_line(capsys) -> str:
    captured = capsys.readouterr()
    text = (captured.out + captured.err).strip()
    assert "Traceback" not in text
    lines = text.splitlines()
    assert len(lines) == 1, text
    assert lines[0].startswith("error: ")
    return lines[0]


def test_missing_and_unreadable_ply(scene, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(_args(scene, out, crop=tmp_path / "missing.ply")) == 1
    line = _error_line(capsys)
    assert "missing.ply" in line and "not found" in line
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"\x00\x01 not a point cloud")
    assert main(_args(scene, out, crop=junk)) == 1
    line = _error_line(capsys)
    assert "junk.ply" in line and "not a PLY" in line
    broken = tmp_path / "broken.ply"
    broken.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n2\n3\n")
    assert main(_args(scene, out, crop=broken)) == 1
    assert "broken.ply" in _error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.ply", "junk.ply"]  # nothing written, nothing left


def test_nan_points(scene, tmp_path, capsys):
    pts = np.asarray(o3d.io.read_point_cloud(str(scene / "crop.ply")).points)
    pts[3] = np.nan
    bad = write_ply(tmp_path / "nan.ply", pts)
    assert main(_args(scene, tmp_path / "out", crop=bad)) == 1
    line = _error_line(capsys)
    assert "nan.ply" in line and "NaN" in line


def test_cloud_in_no_view(scene, tmp_path, capsys):
    far = write_ply(tmp_path / "far.ply", np.asarray(o3d.io.read_point_cloud(str(scene / "crop.ply")).points) + 50)
    assert main(_args(scene, tmp_path / "out", crop=far)) == 1
    line = _error_line(capsys)
    assert "far.ply" in line and "outside every view" in line


def test_a_ply_cut_off_mid_file_is_refused(scene, tmp_path, capsys):
    from cropnerf_ns.data.ply import ply_layout, write_points_ply

    pts = np.asarray(o3d.io.read_point_cloud(str(scene / "crop.ply")).points)
    cut = tmp_path / "cut.ply"
    write_points_ply(cut, pts)
    layout = ply_layout(cut)
    cut.write_bytes(cut.read_bytes()[: layout.header_bytes + int(layout.data_bytes * 0.6)])
    out = tmp_path / "out"
    for _ in range(2):  # the same answer every time, never a count
        assert main(_args(scene, out, crop=cut)) == 1
        line = _error_line(capsys)
        assert "cut.ply" in line and "cut off" in line
    assert not out.exists()


def test_clouds_in_nerfstudios_normalised_frame_are_refused(scene, tmp_path, capsys):
    from cropnerf_ns.data.normalisation import normalisation_transform
    from cropnerf_ns.data.scene import load_scene

    poses = np.stack([v.camera.camera_to_world for v in load_scene(scene).views])
    transform, scale = normalisation_transform(poses)
    pts = np.asarray(o3d.io.read_point_cloud(str(scene / "crop.ply")).points)
    moved = scale * (pts @ transform[:, :3].T + transform[:, 3])
    crop = write_ply(tmp_path / "normalised_crop.ply", moved)
    out = tmp_path / "out"
    assert main(CropCountArgs(data=scene, crop_cloud=crop, env_cloud=write_ply(tmp_path / "normalised_env.ply", moved),
                              output_dir=out)) == 1
    line = _error_line(capsys)
    assert "normalised_crop.ply" in line and "outside every view" in line and "normalised frame" in line
    assert "transforms.json" in line and not out.exists()


def test_an_output_dir_that_is_a_file_is_refused(scene, tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("not a folder")
    assert main(_args(scene, target)) == 1
    line = _error_line(capsys)
    assert "taken" in line and "is a file" in line
    assert main(_args(scene, target / "below")) == 1
    assert "is a file" in _error_line(capsys)
    assert target.read_text() == "not a folder"


def test_points_mode_needs_both_clouds(scene, tmp_path, capsys):
    assert main(CropCountArgs(data=scene, crop_cloud=scene / "crop.ply", output_dir=tmp_path / "out")) == 1
    line = _error_line(capsys)
    assert "--env-cloud" in line and "--load-config" in line


def test_mask_of_the_wrong_size(scene, tmp_path, capsys):
    import shutil

    copy = tmp_path / "scene"
    shutil.copytree(scene, copy)
    Image.fromarray(np.zeros((60, 80), np.uint8)).save(copy / "instances" / "frame_004.png")
    assert main(_args(copy, tmp_path / "out", data=copy)) == 1
    line = _error_line(capsys)
    assert "frame_004.png" in line and "must match the image size" in line


def test_an_empty_cloud_is_refused_while_masks_show_crops_and_noise_is_refused(scene, tmp_path, capsys):
    empty = write_ply(tmp_path / "empty.ply", np.zeros((0, 3)))
    assert main(_args(scene, tmp_path / "a", crop=empty)) == 1
    line = _error_line(capsys)
    assert "empty.ply" in line and "crop cloud is empty while the masks of" in line
    assert not (tmp_path / "a").exists()
    noise = write_ply(tmp_path / "noise.ply", np.random.default_rng(0).uniform(-0.3, 0.3, (40, 3)))
    assert main(_args(scene, tmp_path / "b", crop=noise)) == 1  # seen by the views, but on no crop mask
    line = _error_line(capsys)
    assert "noise.ply" in line and "crop mask" in line
    assert not (tmp_path / "b").exists()


def test_an_environment_cloud_that_is_empty_or_does_not_hold_the_crop_is_refused(scene, tmp_path, capsys):
    env = np.asarray(o3d.io.read_point_cloud(str(scene / "env.ply")).points)
    for name, points, expected in (
        ("empty_env.ply", np.zeros((0, 3)), "environment cloud is empty"),
        ("apart_env.ply", env + [0.0, 0.0, 0.08], "lie on the environment cloud"),
        ("far_env.ply", env * 0.2 + 3.0, "lie on the environment cloud"),
    ):
        path = write_ply(tmp_path / name, points)
        args = replace(_args(scene, tmp_path / "out"), env_cloud=path)
        assert main(args) == 1
        line = _error_line(capsys)
        assert name in line and expected in line and "same reconstruction" in line
    assert not (tmp_path / "out").exists()


def test_console_script_exit_code_and_final_line(scene, tmp_path):
    cmd = [sys.executable, "-m", "cropnerf_ns.cli.cropcount", "--data", str(scene), "--crop-cloud",
           str(scene / "crop.ply"), "--env-cloud", str(scene / "env.ply"), "--output-dir", str(tmp_path),
           "--seed", "1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "Count: 3"
    assert "FutureWarning" not in done.stderr, "torch's deprecation notices on importing nerfstudio are silenced"
    bad = subprocess.run(cmd[:4] + [str(tmp_path / "none.ply")] + cmd[5:], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode != 0 and "Traceback" not in bad.stdout + bad.stderr
    assert "none.ply" in bad.stdout


def test_points_mode_loads_neither_torch_nor_nerfstudio(scene, tmp_path):
    """A count from clouds needs no model: importing torch and nerfstudio was 3.3 of the command's 6 s of start-up."""
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from cropnerf_ns.cli.cropcount import CropCountArgs, main\n"
        f"rc = main(CropCountArgs(data=Path({str(scene)!r}), crop_cloud=Path({str(scene / 'crop.ply')!r}),"
        f" env_cloud=Path({str(scene / 'env.ply')!r}), output_dir=Path({str(tmp_path)!r})))\n"
        "print(rc, sorted(m for m in ('torch', 'nerfstudio') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "0 []"
    assert (tmp_path / "count.json").is_file()


def test_semantic_only_masks_are_counted_as_such_and_recorded(scene, tmp_path):
    semantic = tmp_path / "semantic"
    shutil.copytree(scene, semantic)
    for path in sorted((semantic / "instances").glob("*.png")):
        components, _ = ndimage.label(np.asarray(Image.open(path)) > 0, structure=np.ones((3, 3)))
        Image.fromarray(components.astype(np.uint8)).save(path)
    (semantic / "instances" / "masks.json").write_text(json.dumps({"format": "fruitnerf", "semantic_only": True}))
    assert main(_args(semantic, tmp_path / "out", data=semantic)) == 0
    result = json.loads((tmp_path / "out" / "count.json").read_text())
    assert result["parameters"]["semantic_only_masks"] is True
    assert 2 <= result["count"] <= 3  # the two touching spheres share a label in every view


def test_a_fruitnerf_scene_without_instance_masks_is_told_to_import_its_semantic_masks(scene, tmp_path, capsys):
    """FruitNeRF scenes name binary masks as ``semantic_path``: they train, and counting says how to convert them."""
    fruitnerf = tmp_path / "fruitnerf"
    shutil.copytree(scene, fruitnerf)
    (fruitnerf / "instances").rename(fruitnerf / "semantics")
    meta = json.loads((fruitnerf / "transforms.json").read_text())
    for frame in meta["frames"]:
        frame["semantic_path"] = "semantics/" + Path(frame["file_path"]).name
    (fruitnerf / "transforms.json").write_text(json.dumps(meta))
    assert main(_args(fruitnerf, tmp_path / "out", data=fruitnerf)) == 1
    line = _error_line(capsys)
    assert "no view has an instance mask" in line and f"cropnerf-import-masks {fruitnerf} --from fruitnerf" in line
    assert not (tmp_path / "out").exists()


def test_few_masked_views_are_warned_of_below_a_quarter_of_the_views_or_20(scene, tmp_path):
    assert few_masks_warning(load_scene(scene)) is None  # every view (12) has a mask
    sparse = tmp_path / "sparse"
    shutil.copytree(scene, sparse)
    masks = sorted((sparse / "instances").glob("*.png"))
    for path in masks[3:]:
        path.unlink()
    assert few_masks_warning(load_scene(sparse)) is None  # 3 of 12
    masks[2].unlink()
    warning = few_masks_warning(load_scene(sparse))
    assert warning.startswith(f"{sparse}: only 2 of 12 views have masks")
    assert f"label 1 more with `cropnerf-pick-views {sparse} -n 1 --extend`" in warning
    # a quarter of the views, at most 20: 15 of 60 and 20 of 147 counted well from trained models
    assert [masks_wanted(n) for n in (12, 60, 80, 147)] == [3, 15, 20, 20]


def test_a_landing_far_below_the_estimate_is_warned_of_with_a_command_that_counts_at_the_estimate(scene, tmp_path):
    def result(*passes: float, config: CountingConfig = CountingConfig()) -> CountingResult:
        return CountingResult(count=3, labels=np.zeros(0, dtype=np.int64), instances=(), config=config,
                              instance_diameter=passes[-1], diameter_passes=passes)

    assert main(_args(scene, tmp_path / "default")) == 0
    parameters = json.loads((tmp_path / "default" / "count.json").read_text())["parameters"]
    estimate = parameters["instance_diameter_passes"][0]
    assert 1.0 <= parameters["crop_elongation"] <= 1 + CountingConfig().round_excess  # round crops: spans in d
    out = tmp_path / "cropcount"
    out.mkdir()
    for name in ("crop.ply", "env.ply"):
        shutil.copy(scene / name, out / name)
    assert landing_warning(result(estimate), out, scene) is None  # one partition
    assert landing_warning(result(estimate, 0.85 * estimate), out, scene) is None  # within 0.8 of the estimate
    assert landing_warning(result(0.5 * estimate, estimate), out, scene) is None  # a size too small corrected upward
    warning = landing_warning(result(estimate, 0.6 * estimate), out, scene)
    assert f"0.60 of the first size ({estimate:.3g})" in warning
    command = shlex.split(warning.split("compare its picture: ")[1])
    assert command[0] == "ns-cropcount"
    assert command[-7:-2] == ["--instance-diameter", repr(estimate), "--size-passes", "1", "--picture"]
    done = subprocess.run([sys.executable, "-m", "cropnerf_ns.cli.cropcount", *command[1:]], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "Count: 3"
    counted = json.loads((tmp_path / "cropcount-first-size" / "count.json").read_text())
    assert counted["parameters"]["instance_diameter_passes"] == [estimate]
    assert Image.open(tmp_path / "cropcount-first-size" / "instances.png").format == "PNG"  # to compare with
    seeded = landing_warning(result(estimate, 0.6 * estimate, config=CountingConfig(seed=3)), out, scene)
    assert "--seed 3 --instance-diameter" in seeded  # the other counting options are passed on


def test_a_count_folder_reads_back_as_written_and_a_broken_one_says_what_to_do(scene, tmp_path):
    """``read_count`` (what the viewer's overlay draws) gives back the written instances; a folder without a
    count, a count.json that is not one, a cut-off instances.ply or one of another count each raise one line."""
    out = tmp_path / "out"
    assert main(_args(scene, out)) == 0
    counted = read_count(out)
    written = json.loads((out / "count.json").read_text())
    cloud = o3d.t.io.read_point_cloud(str(out / "instances.ply"))
    ids = cloud.point.instance.numpy().reshape(-1)
    assert counted.count == 3 and counted.ids.tolist() == [i["id"] for i in written["instances"]]
    np.testing.assert_allclose(counted.centroids, [i["centroid"] for i in written["instances"]])
    np.testing.assert_allclose(counted.points, cloud.point.positions.numpy()[ids >= 0])
    assert counted.colours.dtype == np.uint8 and len(np.unique(counted.colours, axis=0)) == 3
    assert counted.diameters == pytest.approx([0.06] * 3, rel=0.15)
    assert counted.confidences.tolist() == [i["confidence"] for i in written["instances"]]
    assert list(counted.interval) == written["count_interval"]

    def refusal(folder: Path) -> str:
        with pytest.raises(CountError) as err:
            read_count(folder)
        assert "\n" not in str(err.value)
        return str(err.value)

    assert refusal(tmp_path / "none").startswith(f"{tmp_path / 'none' / 'count.json'}: no count there; run ns-cropcount")
    broken = shutil.copytree(out, tmp_path / "broken")
    (broken / "count.json").write_text("{")
    assert refusal(broken).startswith(f"{broken / 'count.json'}: not a count.json of ns-cropcount")
    shutil.copy(out / "count.json", broken / "count.json")
    data = (out / "instances.ply").read_bytes()
    (broken / "instances.ply").write_bytes(data[: len(data) - 100])
    assert refusal(broken).startswith(f"{broken / 'instances.ply'}: missing, cut off")
    shutil.copy(out / "instances.ply", broken / "instances.ply")
    (broken / "count.json").write_text(json.dumps({**written, "count": 2, "instances": written["instances"][:2]}))
    assert refusal(broken).startswith(f"{broken / 'instances.ply'}: its instances are not those of")
