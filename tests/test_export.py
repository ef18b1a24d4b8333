"""Export layer without training: the frame round trip against nerfstudio's dataparser, PLY writing and checks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch

from cropnerf_ns.data.dataparser import CropDataParserConfig
from cropnerf_ns.data.scene import load_scene
from cropnerf_ns.data.frame import FrameError, fit_scene_frame
from cropnerf_ns.data.ply import ply_is_complete, ply_layout, write_points_ply
from cropnerf_ns.export.scene_check import frame_problem, frame_shares


def _parse(scene: Path):
    """nerfstudio's own dataparser outputs (normalised cameras, dataparser transform and scale) for ``scene``."""
    return CropDataParserConfig(data=scene).setup().get_dataparser_outputs(split="train")


def _frame(scene: Path, outputs):
    by_name = {v.name: v.camera.camera_to_world for v in load_scene(scene).views}
    data = np.stack([by_name[Path(p).stem] for p in outputs.image_filenames])
    return fit_scene_frame(data, outputs.cameras.camera_to_worlds.numpy())


def test_a_true_crop_centre_goes_to_nerfstudios_frame_and_back(small_scene: Path) -> None:
    outputs = _parse(small_scene)
    frame = _frame(small_scene, outputs)
    truth = json.loads((small_scene / "ground_truth.json").read_text())
    centres = np.array([inst["center"] for inst in truth["instances"]])
    transform = outputs.dataparser_transform.numpy().astype(np.float64)
    nerfstudio = float(outputs.dataparser_scale) * (centres @ transform[:, :3].T + transform[:, 3])
    np.testing.assert_allclose(frame.to_model(centres), nerfstudio, atol=1e-5)
    np.testing.assert_allclose(frame.to_data(nerfstudio), centres, atol=1e-5)
    assert frame.scale == pytest.approx(float(outputs.dataparser_scale), rel=1e-5)


def test_the_frame_is_the_transforms_json_frame_even_with_an_applied_transform(small_scene: Path, tmp_path: Path) -> None:
    """ns-process-data's ``applied_transform`` is folded into nerfstudio's dataparser_transform; undoing
    that would land in the COLMAP frame, not the transforms.json frame the masks and cameras are in."""
    scene = tmp_path / "scene"
    shutil.copytree(small_scene, scene)
    meta = json.loads((scene / "transforms.json").read_text())
    meta["applied_transform"] = [[0.0, 1.0, 0.0, 0.3], [1.0, 0.0, 0.0, -0.2], [0.0, 0.0, -1.0, 0.1]]
    (scene / "transforms.json").write_text(json.dumps(meta))
    outputs = _parse(scene)
    frame = _frame(scene, outputs)
    by_name = {v.name: v.camera.center for v in load_scene(scene).views}
    centres = np.stack([by_name[Path(p).stem] for p in outputs.image_filenames])
    model_centres = outputs.cameras.camera_to_worlds.numpy().astype(np.float64)[:, :, 3]
    np.testing.assert_allclose(frame.to_data(model_centres), centres, atol=1e-5)
    transform = outputs.dataparser_transform.numpy().astype(np.float64)
    naive = (model_centres / float(outputs.dataparser_scale) - transform[:, 3]) @ transform[:, :3]
    assert np.abs(naive - centres).max() > 0.05  # undoing dataparser_transform lands in another frame


def test_poses_that_are_not_one_similarity_apart_are_refused(small_scene: Path) -> None:
    outputs = _parse(small_scene)
    by_name = {v.name: v.camera.camera_to_world for v in load_scene(small_scene).views}
    data = np.stack([by_name[Path(p).stem] for p in outputs.image_filenames])
    moved = data.copy()
    moved[3, :3, 3] += 0.2
    with pytest.raises(FrameError, match="not one similarity"):
        fit_scene_frame(moved, outputs.cameras.camera_to_worlds.numpy())


def test_ply_writer_round_trip_with_properties(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    points, colours, prob = rng.normal(size=(500, 3)), rng.uniform(size=(500, 3)), rng.uniform(size=500)
    path = tmp_path / "cloud.ply"
    write_points_ply(path, points, colours, {"crop_probability": prob.astype(np.float32)})
    cloud = o3d.t.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(cloud.point.positions.numpy(), points)  # doubles: the cloud read is the cloud written
    np.testing.assert_allclose(cloud.point.crop_probability.numpy().ravel(), prob, atol=1e-6)
    layout = ply_layout(path)
    assert layout.vertices == 500 and layout.data_bytes == 500 * (24 + 3 + 4) and ply_is_complete(path, layout)
    path.write_bytes(path.read_bytes()[: layout.header_bytes + layout.data_bytes // 2])
    assert not ply_is_complete(path, ply_layout(path))


def test_a_cut_off_ascii_ply_is_incomplete(tmp_path: Path) -> None:
    path = tmp_path / "cut.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    "end_header\n0 0 0\n1 1 1\n")
    assert not ply_is_complete(path, ply_layout(path))
    path.write_text(path.read_text() + "2 2 2\n")
    assert ply_is_complete(path, ply_layout(path))


def test_true_crop_points_pass_and_normalised_ones_fail_the_frame_check(small_scene: Path) -> None:
    scene = load_scene(small_scene)
    crop = np.asarray(o3d.io.read_point_cloud(str(small_scene / "ground_truth" / "crop_points.ply")).points)
    seen, on_mask = frame_shares(scene, crop)
    assert seen > 0.95 and on_mask > 0.4
    assert frame_problem(scene, crop) is None
    frame = _frame(small_scene, _parse(small_scene))
    problem = frame_problem(scene, frame.to_model(crop))
    assert problem is not None and "outside every view" in problem and "normalised frame" in problem


def test_the_look_at_region_is_where_the_axes_meet_or_else_the_surfaces() -> None:
    from nerfstudio.cameras.cameras import Cameras

    from cropnerf_ns.data.cameras import look_at
    from cropnerf_ns.export.clouds import _look_at

    target = np.array([0.1, -0.2, 0.3])
    ring = [look_at(target + 2.0 * np.array([np.cos(a), np.sin(a), 0.5]), target) for a in np.linspace(0, 6, 8)]
    surfaces = np.array([[5.0, 5.0, 5.0], [5.0, 6.0, 5.0], [5.0, 7.0, 5.0]])

    def cameras(c2w: list) -> Cameras:
        poses = torch.tensor(np.stack([m[:3] for m in c2w]), dtype=torch.float32)
        return Cameras(camera_to_worlds=poses, fx=100.0, fy=100.0, cx=50.0, cy=50.0)

    centre, radius = _look_at(cameras(ring), surfaces)
    assert np.allclose(centre, target, atol=1e-4) and radius == pytest.approx(0.5 * 2.0 * np.sqrt(1.25), rel=1e-4)
    forward = [np.concatenate([np.eye(4)[:3, :3], [[x], [0.0], [0.0]]], axis=1) for x in (0.0, 1.0, 2.0)]
    centre, _ = _look_at(cameras(forward), surfaces)  # parallel axes meet nowhere
    assert np.allclose(centre, [5.0, 6.0, 5.0])


def test_where_the_crop_field_marks_too_few_points_the_masks_place_the_plant_box() -> None:
    from cropnerf_ns.export.clouds import plant_box
    from cropnerf_ns.export.config import ExportConfig

    # survey surfaces: a ground plane over the whole look-at region and a plant of crops at (0.3, 0, 0.2)
    rng = np.random.default_rng(0)
    ground = np.c_[rng.uniform(-0.9, 0.9, (400, 2)), np.zeros(400)]
    crops = np.array([0.3, 0.0, 0.2]) + rng.normal(0.0, 0.02, (60, 3))
    points = np.concatenate([ground, crops])
    hit = np.ones(len(points), dtype=bool)
    on_crop = np.r_[np.zeros(len(ground), dtype=bool), np.ones(len(crops), dtype=bool)]
    few = on_crop & (np.arange(len(points)) < len(ground) + 5)  # the field, learnt from a few views: 5 points
    cfg = ExportConfig()
    lo, hi, source = plant_box(points, hit, few, on_crop, np.zeros(3), 1.0, cfg)
    assert source == "crop masks"
    assert np.all(lo <= crops.min(axis=0)) and np.all(hi >= crops.max(axis=0))
    assert np.all(hi - lo < 0.5), "the box holds the plant, not the ground around it"
    lo, hi, source = plant_box(points, hit, few, few, np.zeros(3), 1.0, cfg)
    assert source == "camera look-at" and np.all((hi - lo)[:2] > 1.5), "neither marks enough: the surfaces' extent"
    assert plant_box(points, hit, on_crop, few, np.zeros(3), 1.0, cfg)[2] == "crop field"
