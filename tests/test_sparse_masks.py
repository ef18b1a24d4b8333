"""Few masked views: a scene filmed along the real capture path, masked on the 20 views cropnerf-pick-views picks.

Measurements (5 to all masked views, several scenes, picked against even) are in benchmarks/sparse_masks.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cropnerf_ns.cli.cropcount import CropCountArgs, main
from cropnerf_ns.cli.pick_views import pick_views
from cropnerf_ns.counting import CountingConfig, count_instances
from cropnerf_ns.data import load_scene
from cropnerf_ns.data.normalisation import normalisation_scale
from cropnerf_ns.masks.coverage import SURROUND_GAP_DEG, azimuths_and_elevations, coverage, plant_frame
from cropnerf_ns.synthetic import SceneConfig, generate_scene, read_points

TRAJECTORY = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cotton-capture-trajectory.json"
"""The real capture (147 frames, poses only); the generator replays the copy it embeds."""
SCENE = SceneConfig(crop="cotton", num_views=147, width=192, height=144, mask_noise="moderate", seed=1)
"""About 20 cotton bolls seen by as many views as the real capture, small renders, SAM-like masks."""
MASKED = 20


@pytest.fixture(scope="module")
def sparse_scene(tmp_path_factory) -> tuple[Path, int, list[int]]:
    """(scene folder with masks on the 20 picked views only, true count, picked view indices)."""
    root = tmp_path_factory.mktemp("sparse") / "scene"
    truth = generate_scene(root, SCENE)
    scene = load_scene(root)
    picked = pick_views(scene, MASKED)
    for index, view in enumerate(scene.views):
        if index not in picked:
            view.mask_path.unlink()  # the user labelled the picked views only
    return root, truth.count, picked


@pytest.fixture(scope="module")
def library_count(sparse_scene) -> int:
    root, _, _ = sparse_scene
    scene = load_scene(root)
    crop, _ = read_points(root / "ground_truth" / "crop_points.ply")
    env, _ = read_points(root / "ground_truth" / "scene_points.ply")
    scale = normalisation_scale(np.stack([v.camera.camera_to_world for v in scene.views]), scene.metadata)
    views = scene.masked_views
    result = count_instances(crop, env, [v.camera for v in views], [v.load_mask for v in views], CountingConfig(),
                             scale)
    return result.count


@pytest.mark.skipif(not TRAJECTORY.is_file(), reason=f"{TRAJECTORY} not present")
def test_the_scene_is_filmed_along_the_real_capture_path(sparse_scene):
    root, _, picked = sparse_scene
    real = load_scene(TRAJECTORY, require_images=False)
    scene = load_scene(root)
    assert len(scene.views) == len(real.views) == 147
    # The same path moved into the scene frame and resampled by arc length: the same loops from low to high.
    real_elev = azimuths_and_elevations(real.cameras, plant_frame(real.cameras))[1]
    azimuth, elevation = azimuths_and_elevations(scene.cameras, plant_frame(scene.cameras))
    np.testing.assert_allclose([elevation.min(), elevation.max()], [real_elev.min(), real_elev.max()], atol=2.0)
    # The picked views surround the plant (cropnerf-check would not warn).
    assert coverage(azimuth[picked], elevation[picked]).largest_gap_deg < SURROUND_GAP_DEG


def test_masks_on_20_of_147_views_count_within_10_percent(sparse_scene, library_count):
    root, truth, picked = sparse_scene
    assert [i for i, v in enumerate(load_scene(root).views) if v.mask_path is not None] == picked
    assert truth >= 15
    assert abs(library_count - truth) <= 0.1 * truth


def test_ns_cropcount_points_mode_with_masks_on_a_subset_of_views(sparse_scene, library_count, tmp_path):
    root, _, _ = sparse_scene
    args = CropCountArgs(data=root, crop_cloud=root / "ground_truth" / "crop_points.ply",
                         env_cloud=root / "ground_truth" / "scene_points.ply", output_dir=tmp_path / "out",
                         counting=CountingConfig())
    assert main(args) == 0
    report = json.loads((tmp_path / "out" / "count.json").read_text())
    assert report["parameters"]["num_masked_views"] == MASKED
    assert report["count"] == library_count == len(report["instances"])
