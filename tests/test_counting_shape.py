"""cropnerf+ step 6: instances shaped as two touching crops are cut, single crops of any common shape are not."""

from __future__ import annotations

import numpy as np
import pytest

from counting_scenes import ring_cameras, render_mask, sphere_points
from cropnerf_ns.counting import CountingConfig, count_instances
from cropnerf_ns.counting.partition import point_spacing, voxel_subclusters
from cropnerf_ns.counting.shape import elongation, split_elongated, waist

SPACING = 0.003
RADIUS = 0.03
D = 2 * RADIUS


def _centroids(points: np.ndarray, diameter: float = D) -> np.ndarray:
    """Subcluster centroids as the partition cuts them (side ``subcluster_size * diameter``)."""
    sub = voxel_subclusters(points, CountingConfig().subcluster_size * diameter, point_spacing(points))
    return np.array([points[sub == k].mean(axis=0) for k in np.unique(sub)])


def _sphere(center, stretch=(1.0, 1.0, 1.0), seed=0) -> np.ndarray:
    points = sphere_points((0, 0, 0), RADIUS, SPACING, np.random.default_rng(seed))
    return points * np.asarray(stretch) + np.asarray(center, float)


def _cut(groups: list[np.ndarray], assumed: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """All groups' centroids (subclusters cut at ``assumed``, as the partition cuts them) in one community, cut
    with the default config at ``assumed`` diameter."""
    cents = [_centroids(g, assumed) for g in groups]
    config = CountingConfig()
    local = split_elongated(np.zeros(sum(map(len, cents)), dtype=np.int64), np.concatenate(cents),
                            config.split_span * assumed, config)
    return local, np.split(local, np.cumsum([len(c) for c in cents])[:-1])


def test_elongation_of_a_ball_a_pair_and_a_line():
    assert elongation(_centroids(_sphere((0, 0, 0)))) < 1.2
    pair = np.concatenate([_centroids(_sphere((0, 0, 0))), _centroids(_sphere((D, 0, 0), seed=1))])
    assert elongation(pair) > 1.8
    assert elongation(np.c_[np.arange(5.0), np.zeros((5, 2))]) == np.inf


def test_two_touching_crops_are_cut_apart_at_a_size_too_large():
    # with a size 1.4 times too large the pair's span is under max_span (1.6 d) and the partition may join it
    local, per_crop = _cut([_sphere((0, 0, 0)), _sphere((D, 0, 0), seed=1)], 1.4 * D)
    assert local.max() == 1
    for part in per_crop:
        assert np.bincount(part).max() >= 0.9 * len(part)
    assert np.bincount(per_crop[0]).argmax() != np.bincount(per_crop[1]).argmax()


def test_single_crops_round_or_pear_shaped_stay_whole():
    for stretch in ((1.0, 1.0, 1.0), (1.5, 1.0, 1.0), (1.3, 0.8, 0.8)):
        local, _ = _cut([_sphere((0, 0, 0), stretch)], D)
        assert local.max() == 0, stretch
        # even when the size is half the truth, a single crop is not shaped as two
        local, _ = _cut([_sphere((0, 0, 0), stretch)], 0.5 * D)
        assert local.max() == 0, stretch


def test_a_pair_spanning_less_than_split_span_stays_whole_and_dropped_subclusters_stay_dropped():
    cents = np.concatenate([_centroids(_sphere((0, 0, 0))), _centroids(_sphere((D, 0, 0), seed=1))])
    span = np.linalg.norm(cents[:, None] - cents[None], axis=2).max()
    config = CountingConfig()
    whole = np.zeros(len(cents), dtype=np.int64)
    assert split_elongated(whole, cents, 1.01 * span, config).max() == 0
    assert split_elongated(whole, cents, 0.99 * span, config).max() == 1
    local = whole.copy()
    local[:3] = -1
    out = split_elongated(local, cents, 0.99 * span, config)
    assert (out[:3] == -1).all() and out[3:].min() >= 0


def test_waist_of_a_pair_a_single_crop_and_a_gap():
    def ratio(points: np.ndarray) -> float:
        centred = points - points.mean(axis=0)
        t = centred[:, 0]
        radius = np.linalg.norm(centred[:, 1:], axis=1)
        return waist(t, radius, t > 0, CountingConfig().waist_band)

    pair = np.concatenate([_sphere((-RADIUS, 0, 0)), _sphere((RADIUS, 0, 0), seed=1)])
    limit = CountingConfig().max_waist
    assert ratio(pair) < 0.9 * limit
    assert ratio(_sphere((0, 0, 0), (1.5, 1.0, 1.0))) > 1.1 * limit
    apart = np.concatenate([_sphere((-2 * D, 0, 0)), _sphere((2 * D, 0, 0), seed=1)])
    assert ratio(apart) == 0.0


def test_waist_band_and_the_cut_parameters_are_validated():
    with pytest.raises(ValueError, match="waist_band must be > 0"):
        CountingConfig(waist_band=0)
    with pytest.raises(ValueError, match="max_elongation must be > 0"):
        CountingConfig(max_elongation=-1)


def test_count_two_touching_crops_whose_masks_always_merge_with_a_size_too_large():
    """Every view merges the two crops into one mask region: only their shape tells them apart."""
    centers, radii = [(0, 0, 0), (D, 0, 0)], [RADIUS, RADIUS]
    rng = np.random.default_rng(0)
    crop = np.concatenate([sphere_points(c, r, SPACING, rng) for c, r in zip(centers, radii)])
    cams = ring_cameras(20, 0.6, 0.15)
    masks = [np.minimum(render_mask(c, centers, radii)[0], 1) for c in cams]
    config = CountingConfig(instance_diameter=1.4 * D, size_passes=1)
    assert count_instances(crop, crop, cams, masks, config).count == 2
    assert count_instances(crop, crop, cams, masks, CountingConfig(instance_diameter=1.4 * D, size_passes=1,
                                                                   split_span=1e9)).count == 1


def test_long_crops_are_not_cut_by_the_span_limit_and_round_ones_read_round():
    """Crops five times longer than wide (cucumbers, okra) span about 2.5 d: the span limits grow with the
    masks' elongation, and without that growth each crop comes apart."""
    aspect = 5.0
    stretch = np.array([aspect ** (2 / 3), aspect ** (-1 / 3), aspect ** (-1 / 3)])  # the volume of the ball
    centers = [(-0.15, 0.0, 0.0), (0.0, 0.02, 0.06), (0.15, -0.02, -0.04)]
    rng = np.random.default_rng(0)
    crop = np.concatenate([c + sphere_points((0, 0, 0), RADIUS, SPACING, rng) * stretch for c in centers])
    cams = ring_cameras(16, 0.7, 0.25)
    masks = [render_mask(c, centers, [RADIUS] * 3, stretches=[stretch] * 3)[0] for c in cams]
    result = count_instances(crop, crop, cams, masks)
    assert result.elongation > 1.5 and result.count == 3
    assert count_instances(crop, crop, cams, masks, CountingConfig(round_excess=1e9)).count >= 6  # each in 2+
    # connected components join touching crops and read long: semantic-only masks keep the span limits in d
    assert count_instances(crop, crop, cams, masks, semantic_only=True).elongation == 1.0
    round_crop = sphere_points((0, 0, 0), RADIUS, SPACING, rng)
    round_masks = [render_mask(c, [(0, 0, 0)], [RADIUS])[0] for c in cams]
    assert count_instances(round_crop, round_crop, cams, round_masks).elongation < 1.1
