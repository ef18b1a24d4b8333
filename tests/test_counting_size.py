"""cropnerf+'s instance size: the statistic, the boundary tolerance, the known-diameter override and the check of a
size against the partition it cuts."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from counting_scenes import render_mask, ring_cameras, sphere_points
from cropnerf_ns.counting import TUNABLE, CountingConfig, count_instances
from cropnerf_ns.counting.size import (
    bounded_landing,
    cap_diameter,
    corrected_size,
    extent_diameter,
    instance_extents,
    next_partition,
    next_size,
    robust_diameter,
)

RNG_SEED = 3


def _sizes(clean: int, fragments: int = 0, merged: int = 0) -> np.ndarray:
    """Region diameters of a crop of diameter 1: ``clean`` regions near 1, fragments near 0.4, merged pairs near 1.45."""
    rng = np.random.default_rng(RNG_SEED)
    parts = [rng.normal(1.0, 0.06, clean), rng.normal(0.4, 0.08, fragments), rng.normal(1.45, 0.08, merged)]
    return np.abs(np.concatenate(parts))


@pytest.mark.parametrize(
    "fragments, merged", [(0, 0), (40, 0), (80, 0), (0, 30), (60, 30), (100, 30)],
    ids=["clean", "some fragments", "many fragments", "merged", "both", "a fragment per crop, merged"],
)
def test_robust_diameter_stays_near_the_instance_size_under_fragments_and_merges(fragments, merged):
    sizes = _sizes(100, fragments, merged)
    assert robust_diameter(sizes) == pytest.approx(1.0, rel=0.15)


def test_robust_diameter_degrades_gently_where_the_percentile_it_replaced_collapsed():
    many_fragments = _sizes(100, fragments=100, merged=30)
    assert np.percentile(many_fragments, 40) < 0.6  # the old statistic: about half the size
    assert robust_diameter(many_fragments) > 0.95
    assert robust_diameter(_sizes(100, fragments=100)) > 0.8  # as many fragments as whole crops, no merge
    for fragments, merged in ((200, 0), (0, 200), (200, 200)):  # more errors than clean regions
        assert 0.6 < robust_diameter(_sizes(100, fragments, merged)) < 1.45


def test_semantic_only_masks_take_the_median_as_clumps_never_split():
    sizes = _sizes(100, fragments=0, merged=80)
    assert robust_diameter(sizes, semantic_only=True) == pytest.approx(np.median(sizes))
    assert robust_diameter(sizes, semantic_only=True) < robust_diameter(sizes)


def _sphere_scene(n_views: int = 12):
    """One sphere of radius 3 cm (about 22 px across) seen by a ring of cameras; exact masks."""
    center, radius = np.zeros(3), 0.03
    rng = np.random.default_rng(RNG_SEED)
    crop = sphere_points(center, radius, 0.003, rng)
    cameras = ring_cameras(n_views, 0.6, 0.15)
    masks = [render_mask(c, [center], [radius])[0] for c in cameras]
    return crop, cameras, masks, 2 * radius


@pytest.mark.parametrize("pixels", [-2, -1, 1, 2, 3], ids=lambda p: f"{'dilated' if p > 0 else 'eroded'}{abs(p)}px")
def test_a_dilated_or_eroded_mask_boundary_does_not_change_the_size(pixels):
    crop, cameras, masks, true_diameter = _sphere_scene()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(pixels) + 1, 2 * abs(pixels) + 1))
    op = cv2.dilate if pixels > 0 else cv2.erode
    moved = [op(m.astype(np.uint8), kernel).astype(np.int32) for m in masks]
    exact = count_instances(crop, crop, cameras, masks).instance_diameter
    noisy = count_instances(crop, crop, cameras, moved)
    assert exact == pytest.approx(true_diameter, rel=0.1)
    assert noisy.count == 1
    # sized by the mask's own area, the diameter would move by about pixels / 11 (a 22 px disk)
    mask_error = abs(np.sqrt(np.mean([(m > 0).sum() / (e > 0).sum() for m, e in zip(moved, masks)])) - 1)
    error = abs(noisy.instance_diameter / exact - 1)
    assert error < 0.1 and error < 0.5 * mask_error, (error, mask_error)


def test_the_size_does_not_grow_with_the_spacing_of_the_crop_cloud():
    """Cells grow with the point spacing and the silhouette's rim cells are only partly crop: counted whole they
    read a sparse cloud (a NeRF export) 7 to 12 % large, a dense one less, where half of each is counted."""
    center, radius = np.zeros(3), 0.03
    cameras = ring_cameras(12, 0.6, 0.15)
    masks = [render_mask(c, [center], [radius])[0] for c in cameras]
    sizes = []
    for spacing in (0.002, 0.003, 0.004):  # 2800 to 700 points on the sphere
        crop = sphere_points(center, radius, spacing, np.random.default_rng(RNG_SEED))
        sizes.append(count_instances(crop, crop, cameras, masks).diameter_passes[0] / (2 * radius))
    assert max(sizes) < 1.05 and min(sizes) > 0.95, sizes
    assert max(sizes) - min(sizes) < 0.03, sizes


def test_a_known_instance_diameter_replaces_the_estimate_and_is_checked_like_it():
    crop, cameras, masks, true_diameter = _sphere_scene()
    near = count_instances(crop, crop, cameras, masks, CountingConfig(instance_diameter=0.95 * true_diameter))
    # it agrees with its one instance; half of it would be below the masks' estimate, so no probe is made
    assert near.diameter_passes == (0.95 * true_diameter,)
    assert near.instance_diameter == 0.95 * true_diameter
    assert near.count == 1
    # 0.05 for a 6 cm sphere: its one instance reads 1.2 times the size, so the check takes the sphere's own
    low = count_instances(crop, crop, cameras, masks, CountingConfig(instance_diameter=0.05))
    assert low.diameter_passes[0] == 0.05
    assert low.instance_diameter == pytest.approx(true_diameter, rel=0.05)
    assert low.count == 1


def test_every_tunable_parameter_is_validated_and_recorded():
    config = CountingConfig()
    recorded = config.to_dict()
    for name in TUNABLE:
        assert name in recorded
        with pytest.raises(ValueError, match=name):
            CountingConfig(**{name: -1})
    with pytest.raises(ValueError, match="instance_diameter"):
        CountingConfig(instance_diameter=0.0)
    for shrink in (0.0, 1.0):
        with pytest.raises(ValueError, match="size_probe must be between 0 and 1"):
            CountingConfig(size_probe=shrink)


def test_twice_the_size_of_touching_crops_whose_masks_merge_is_found_by_the_probe():
    """Six touching crops (a 2 x 3 block), their masks merged in pairs in two views of three: cut with twice
    their size the instances are the pairs; the probe at half of it finds the crops whole."""
    radius = 0.03
    centers = np.array([(x, y, 0.0) for x in (-radius, radius) for y in (-2 * radius, 0.0, 2 * radius)])
    rng = np.random.default_rng(RNG_SEED)
    crop = np.concatenate([sphere_points(c, radius, 0.003, rng) for c in centers])
    cameras = ring_cameras(16, 0.7, 0.35)
    masks = [render_mask(c, centers, [radius] * 6)[0] for c in cameras]
    masks = [np.where(m > 0, (m - 1) // 2 + 1, 0) if k % 3 else m for k, m in enumerate(masks)]
    twice = count_instances(crop, crop, cameras, masks, CountingConfig(instance_diameter=4 * radius))
    assert twice.count == 6
    assert twice.instance_diameter == pytest.approx(2 * radius) == twice.diameter_passes[-1]
    # without the probe (at 0.99 of 2 d: 1.49 d was tried, so none is made) the pairs stay
    unprobed = CountingConfig(instance_diameter=4 * radius, size_probe=0.99)
    assert count_instances(crop, crop, cameras, masks, unprobed).count == 3


def test_crops_held_in_part_read_small_but_the_masks_hold_the_landing():
    """Twenty separate crops, ten of them held only in part (a shallow cap, a quarter of the radius deep, as a
    NeRF cloud holds a crop it saw badly) with radial noise a fifth of that depth, under exact masks: even read
    as caps of a sphere (:func:`cap_diameter`) the noisy caps read small and call for a landing, which the
    masks' size holds at the estimate over ``1 + size_tolerance`` (without that bound it landed at 0.58 of the
    true size)."""
    radius = 0.02
    centers = [((i % 5 - 2) * 3.2 * radius, (i // 5 - 1.5) * 3.2 * radius, 0.0) for i in range(20)]
    rng = np.random.default_rng(0)
    parts = []
    for k, center in enumerate(centers):
        shell = sphere_points((0, 0, 0), radius, 0.0015, rng)
        if k < 10:
            towards = rng.normal(size=3)
            shell = shell[shell @ (towards / np.linalg.norm(towards)) > 0.75 * radius]
        parts.append(np.asarray(center) + shell * (1 + 0.05 * rng.normal(size=(len(shell), 1))))
    crop = np.concatenate(parts)
    cameras = ring_cameras(16, 0.5, 0.3) + ring_cameras(8, 0.4, 0.4)
    masks = [render_mask(c, centers, [radius] * 20)[0] for c in cameras]
    result = count_instances(crop, crop, cameras, masks)
    estimate, landing = result.diameter_passes[:2]
    assert result.count == 20
    assert landing == pytest.approx(estimate / (1 + CountingConfig().size_tolerance))
    assert result.instance_diameter > 0.85 * 2 * radius


def test_a_cap_reads_the_diameter_of_its_sphere_and_a_flat_patch_no_more_than_the_size():
    rng = np.random.default_rng(RNG_SEED)
    shell = sphere_points((0, 0, 0), 0.5, 0.01, rng)
    assert cap_diameter(shell, 0.3) == pytest.approx(extent_diameter(shell), rel=1e-6)  # whole: as before
    for height in (0.2, 0.35, 0.45):  # caps from less than a hemisphere down to a shallow one
        cap = shell[shell[:, 2] > height]
        assert extent_diameter(cap) < 0.9
        assert cap_diameter(cap, 2.0) == pytest.approx(1.0, rel=0.02)
        assert cap_diameter(cap, 0.8) == pytest.approx(max(extent_diameter(cap), 0.8))  # not above the size assumed
    patch = np.c_[rng.uniform(-0.1, 0.1, (500, 2)), 1e-4 * rng.normal(size=500)]  # a flat leaf's fringe
    assert extent_diameter(patch) <= cap_diameter(patch, 0.8) <= 0.8
    assert cap_diameter(patch, 0.1) == pytest.approx(extent_diameter(patch))


def test_a_landing_stops_at_the_masks_size_and_one_they_agree_with_is_not_bounded():
    floor = 1.0 / 1.2  # the masks' estimate 1, size_tolerance 0.2
    # cotton-30-small's NeRF cloud: whole bolls held in part read small at the estimate; the masks hold the landing
    assert bounded_landing(1.0, 0.73, floor) == pytest.approx(floor)
    # a size set too large (twice the estimate): a landing down to the masks' size is theirs too
    assert bounded_landing(2.0, 1.1, floor) == 1.1
    assert bounded_landing(2.0, 0.6, floor) == pytest.approx(floor)
    # at or below the masks' size already: no landing
    assert bounded_landing(0.8, 0.6, floor) is None
    # corrections up, agreement, and no estimate pass through
    assert bounded_landing(1.0, 1.4, floor) == 1.4
    assert bounded_landing(1.0, None, floor) is None
    assert bounded_landing(1.0, 0.73, None) == 0.73


def test_extent_diameter_of_a_sampled_sphere_is_its_diameter_and_instances_are_measured_apart():
    rng = np.random.default_rng(RNG_SEED)
    small, large = sphere_points((0, 0, 0), 0.5, 0.02, rng), sphere_points((3, 0, 0), 1.0, 0.04, rng)
    assert extent_diameter(large) == pytest.approx(2.0, rel=0.03)
    points = np.concatenate([small, large, [[9.0, 9.0, 9.0]]])
    labels = np.r_[np.full(len(small), 4), np.full(len(large), 1), -1]
    extents, counts = instance_extents(points, labels)
    assert extents[np.argsort(extents)] == pytest.approx([1.0, 2.0], rel=0.03)
    assert sorted(counts) == sorted([len(small), len(large)])


def test_a_partition_inconsistent_with_its_size_asks_for_another():
    config = CountingConfig()
    rng = np.random.default_rng(RNG_SEED)
    # consistent: right sizes read 0.9 to 1.05 (their medians up to 1.3 under severe masks come from merged
    # pairs, see the next test)
    for ratio in (0.9, 1.0, 1.05):
        assert corrected_size(1.0, rng.normal(ratio, 0.05, 50), config) is None
    # pieces of crops read about 1.45 the size assumed, at half the size and at 0.7 times alike: the crop is at
    # least as large as its pieces, so their size is taken, never more (from 0.7 a second step would overshoot)
    assert corrected_size(0.5, rng.normal(0.73, 0.05, 200), config) == pytest.approx(0.73, rel=0.05)
    assert corrected_size(0.7, rng.normal(1.0, 0.05, 200), config) == pytest.approx(1.0, rel=0.05)
    # with twice the size, single crops (1) and merged pairs (2): the smaller instances give the size
    extents = np.r_[rng.normal(1.0, 0.05, 60), rng.normal(2.0, 0.1, 40)]
    assert corrected_size(2.0, extents, config) == pytest.approx(1.0, rel=0.1)
    # severe masks: most instances are merged groups as large as the size assumed (the median reads 1.1 of it,
    # as apple_71_severe's did), but the isolated crops still read half of it
    extents = np.r_[rng.normal(1.0, 0.05, 30), rng.normal(2.2, 0.2, 70)]
    assert np.median(extents) / 2.0 > 1.0
    assert corrected_size(2.0, extents, config) == pytest.approx(1.0, rel=0.1)
    assert corrected_size(1.0, np.zeros(0), config) is None


def test_crops_partly_cut_in_pieces_raise_the_size_by_the_instances_that_hold_the_fewest_points():
    config = CountingConfig()
    rng = np.random.default_rng(RNG_SEED)
    # dev-pear-11 (severe masks) at 0.74 times the size: most pears whole (1.3 of it), four cut off in small
    # pieces; the median reads like merged pairs at the right size (1.30 on apple_71_severe), the instances
    # holding the fewest points do not: even they are larger than the size
    extents = np.r_[rng.normal(1.3, 0.05, 16), rng.normal(0.8, 0.05, 4)]
    counts = np.r_[np.full(16, 600), np.full(4, 150)]
    assert np.median(extents) < 1.0 + config.size_pieces
    corrected = corrected_size(1.0, extents, config, counts)
    assert 1.0 + config.size_pieces_weighted < corrected <= np.median(extents)
    # the right size under severe masks: as many merged pairs (1.6), so the median reads as high, but the
    # singles hold a fair share of the points and keep the size
    extents = np.r_[rng.normal(1.0, 0.05, 10), rng.normal(1.6, 0.05, 10)]
    counts = np.r_[np.full(10, 600), np.full(10, 1200)]
    assert np.median(extents) > 1.25
    assert corrected_size(1.0, extents, config, counts) is None


def test_small_instances_that_hold_few_points_do_not_make_the_size_too_large():
    config = CountingConfig()
    rng = np.random.default_rng(RNG_SEED)
    # a NeRF cloud at the right size: whole crops (1.0, 300 points) and a third of fragments and partly
    # reconstructed crops that read small but hold a few dozen points (cotton-20-severe's lower quartile: 0.83)
    extents = np.r_[rng.normal(1.0, 0.05, 20), rng.normal(0.5, 0.1, 10)]
    counts = np.r_[np.full(20, 300), np.full(10, 30)]
    assert np.quantile(extents, config.size_check_quantile) < 1.0 / (1.0 + config.size_tolerance)
    assert corrected_size(1.0, extents, config, counts) is None
    # without the points, the same extents land on the fragments
    assert corrected_size(1.0, extents, config) == pytest.approx(0.5, abs=0.1)
    # twice the size: the isolated crops hold a third of the points of a merged pair, and still land
    extents = np.r_[rng.normal(1.0, 0.05, 30), rng.normal(2.2, 0.2, 70)]
    counts = np.r_[np.full(30, 300), np.full(70, 900)]
    assert corrected_size(2.0, extents, config, counts) == pytest.approx(1.0, rel=0.1)


def test_a_correction_that_turns_back_is_halved_and_none_multiplies_the_count():
    # cotton_61_severe at half the estimate: pieces lift the size to 1.125 of it (overshoot), whose smallest
    # instances then read 0.715; the size lies between the two, so the step back is halved (in log-size)
    assert next_size([0.5, 1.125], [106, 16], 0.715) == (pytest.approx(np.sqrt(0.715 * 1.125)), 1)
    assert next_size([2.0, 1.0], [10, 21], 1.5) == (pytest.approx(np.sqrt(1.5)), 1)
    # same direction upwards, the first pass: as proposed; no correction: keep the last partition (as when the
    # passes run out)
    assert next_size([0.5, 1.125], [106, 16], 1.4) == (1.4, 1)
    assert next_size([1.0], [20], 0.5) == (0.5, 0)
    assert next_size([0.5, 1.125], [106, 16], None) == (None, 1)
    # twice the size landed on the isolated crops: the count may grow up to the square of the shrink
    assert next_size([2.0, 1.0], [10, 23], None) == (None, 1)
    # pear_81_moderate with max_span x0.7: the landing on 0.47 of the size took 146 instances to 967, more
    # than (1 / 0.47)^2 = 4.4 times: pieces, so the size before is kept
    assert next_size([1.0, 0.47], [146, 967], None) == (None, 0)
    assert next_size([1.0, 0.47], [146, 967], 0.3) == (None, 0)
    # landing twice in a row: keep the size before the first
    assert next_size([1.0, 0.6], [20, 30], 0.4) == (None, 0)
    assert next_size([2.0, 1.0, 0.7], [10, 20, 25], 0.5) == (None, 1)
    # but a landing after a halved step back is no cascade
    assert next_size([0.5, 1.125, 0.9], [106, 16, 20], 0.8) == (0.8, 2)


def test_the_size_settled_on_is_probed_at_half_and_kept_unless_the_probe_finds_whole_crops():
    # the estimate agrees: probe at half of it (the partition to keep meanwhile is the estimate's)
    assert next_partition([1.0], [20], None, None, 0.5) == (0.5, 0, 0)
    # the probe comes apart in pieces (they read larger than it): the estimate stands
    assert next_partition([1.0, 0.5], [20, 70], 0.73, 0, 0.5) == (None, 0, 0)
    # apple_71_severe at twice the estimate: the probe at the estimate agrees, 43 -> 140 instances (within 4x)
    assert next_partition([2.0, 1.0], [43, 140], None, 0, 0.5) == (None, 1, 0)
    # whole crops but more than the square of the shrink more instances: pieces all the same
    assert next_partition([2.0, 1.0], [43, 180], None, 0, 0.5) == (None, 0, 0)
    # the probe's smallest instances read smaller than it: crops cut in two (long crops probed at half their
    # size come out in halves), and the size probed stands
    assert next_partition([2.0, 1.0], [20, 60], 0.8, 0, 0.5) == (None, 0, 0)
    # a size reached from below (pieces corrected up) is not probed: half of it was tried already
    assert next_partition([0.5, 0.74, 1.0], [106, 30, 20], None, None, 0.5) == (None, 2, None)
    # a second landing in a row stops on the size before the first, which is probed unless a size as small was
    # tried (two touching crops' masks merged, twice their size: 2.0 -> 1.49 -> 1.07 stops on 2.0)
    assert next_partition([2.0, 1.49], [3, 4], 1.07, None, 0.5) == (1.0, 0, 0)
    assert next_partition([2.0, 1.49, 1.0], [3, 4, 6], None, 0, 0.5) == (None, 2, 0)
    assert next_partition([1.0, 0.47], [146, 967], None, None, 0.5) == (None, 0, None)
    # corrections before the probe follow next_size
    assert next_partition([1.0], [20], 1.4, None, 0.5) == next_size([1.0], [20], 1.4) + (None,)
    # a landing before the probe is held at the floor; the probe's own check is read unbounded
    assert next_partition([1.0], [20], 0.73, None, 0.5, 1 / 1.2) == (pytest.approx(1 / 1.2), 0, None)
    assert next_partition([2.0, 1.0], [20, 60], 0.8, 0, 0.5, 1.5) == (None, 0, 0)


def test_no_probe_is_made_below_the_masks_estimate():
    # a crop cloud in shreds (a trained model with few masked views) agrees with half the masks' size as well as
    # with the size itself: from the masks' estimate (floor 1 / 1.2) half of it is not tried
    assert next_partition([1.0], [35], None, None, 0.5, 1 / 1.2) == (None, 0, None)
    # a size given twice too large, or corrected up to it, is probed at half of it, above the floor
    assert next_partition([2.0], [43], None, None, 0.5, 1 / 1.2) == (1.0, 0, 0)
