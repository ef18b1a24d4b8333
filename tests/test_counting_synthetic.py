"""Counting on small generated scenes with noisy masks: ablation ordering and stability in the subcluster size."""

from __future__ import annotations

import numpy as np
import pytest

from cropnerf_ns.counting import CountingConfig, count_instances
from cropnerf_ns.data import load_scene
from cropnerf_ns.data.normalisation import normalisation_scale
from cropnerf_ns.synthetic import SceneConfig, generate_scene, read_points

SCENES = {
    "cotton": SceneConfig(crop="cotton", num_instances=14, num_views=36, width=192, height=144, seed=5,
                          mask_noise="moderate"),
    "apple": SceneConfig(crop="apple", num_instances=14, num_views=36, width=192, height=144, seed=6,
                         mask_noise="moderate"),
}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    loaded = {}
    for name, config in SCENES.items():
        root = tmp_path_factory.mktemp(name)
        truth = generate_scene(root / "scene", config)
        scene = load_scene(root / "scene")
        crop, instance = read_points(root / "scene" / "ground_truth" / "crop_points.ply")
        env, _ = read_points(root / "scene" / "ground_truth" / "scene_points.ply")
        views = scene.masked_views
        scale = normalisation_scale(np.stack([v.camera.camera_to_world for v in scene.views]), scene.metadata)
        masks = [v.load_mask() for v in views]
        extent = float(np.median([_extent(crop[instance == i]) for i in np.unique(instance)]))
        loaded[name] = (truth.count, crop, env, [v.camera for v in views], masks, scale, extent)
    return loaded


def _extent(points: np.ndarray) -> float:
    """A crop's size whatever its shape: the mean of its two largest principal extents (the full diameter of a
    sphere; for a lobed boll, the span of its locks rather than its equivalent-volume diameter)."""
    centred = points - points.mean(axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    lo, hi = np.percentile(centred @ axes[:2].T, [5, 95], axis=0)
    return float(np.mean(hi - lo) / 0.9)


def _count(scene, **options) -> int:
    _, crop, env, cameras, masks, scale, _ = scene
    return count_instances(crop, env, cameras, masks, CountingConfig(**options), scale).count


def test_full_method_beats_the_baseline_and_cropnerf_plus_beats_both(scenes):
    errors = {v: 0 for v in ("baseline", "full", "cropnerf+")}
    for scene in scenes.values():
        truth = scene[0]
        for variant in errors:
            errors[variant] += abs(_count(scene, variant=variant) - truth) / truth
    assert errors["full"] < errors["baseline"]
    assert errors["cropnerf+"] <= errors["full"]
    assert errors["cropnerf+"] / len(scenes) < 0.1


@pytest.mark.parametrize("name", list(SCENES))
def test_counts_are_stable_for_k_from_6_to_15_subclusters_per_instance(scenes, name):
    # cropnerf+ sizes subclusters from the estimated instance diameter d instead of a fixed K per supercluster:
    # a subcluster side of s * d cuts a crop's surface (area ~ pi d^2) into about K = pi / s^2 pieces, so
    # K = 6..15 subclusters per instance is s = 0.72..0.46. Its count must not depend on that choice. (The
    # paper method's count drifts with its K on these small renders, e.g. cotton 14 / 15 / 14 / 17 / 20 for
    # K = 6 / 8 / 10 / 12 / 15; see benchmarks/counting_accuracy.py --sensitivity.)
    scene = scenes[name]
    counts = [_count(scene, subcluster_size=float(np.sqrt(np.pi / k))) for k in (6, 10, 15)]
    assert max(counts) - min(counts) <= 1, counts
    assert all(abs(c - scene[0]) <= 1 for c in counts), counts


@pytest.mark.parametrize("name", list(SCENES))
def test_the_size_estimate_is_near_the_true_diameter_and_a_known_one_counts_right(scenes, name):
    truth, crop, env, cameras, masks, scale, extent = scenes[name]
    estimated = count_instances(crop, env, cameras, masks, CountingConfig(), scale).instance_diameter
    assert estimated == pytest.approx(extent, rel=0.15)
    known = count_instances(crop, env, cameras, masks, CountingConfig(instance_diameter=extent), scale)
    assert abs(known.count - truth) <= 1


@pytest.mark.parametrize("name", list(SCENES))
def test_a_size_wrong_by_half_or_twice_changes_the_count_by_at_most_15_percent(scenes, name):
    # The estimate from the masks is scaled by 0.5, 0.7, 1.4 and 2 (as benchmarks/counting_accuracy.py
    # --size-scale does). The partition measures its instances, finds them inconsistent with the size it was
    # given (crops in pieces, or pairs merged) and re-runs with their size.
    _, crop, env, cameras, masks, scale, _ = scenes[name]
    base = count_instances(crop, env, cameras, masks, CountingConfig(), scale)
    estimate = base.diameter_passes[0]
    for factor in (0.5, 0.7, 1.4, 2.0):
        scaled = count_instances(crop, env, cameras, masks, CountingConfig(instance_diameter=factor * estimate), scale)
        assert scaled.diameter_passes[0] == pytest.approx(factor * estimate)
        assert abs(scaled.count - base.count) <= 0.15 * base.count, (factor, scaled.count, base.count)
    # without the check (one partition, the size taken as given) half the size cuts crops in pieces
    once = CountingConfig(instance_diameter=0.5 * estimate, size_passes=1)
    assert count_instances(crop, env, cameras, masks, once, scale).count > 1.5 * base.count
