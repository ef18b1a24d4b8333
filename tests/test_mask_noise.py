"""The mask-noise model: each preset does what it says, measurably, and severity grows monotonically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cropnerf_ns.data import load_scene, read_instance_mask
from cropnerf_ns.synthetic import MASK_NOISE_PRESETS, MaskNoiseConfig, apply_mask_noise
from cropnerf_ns.synthetic.noise import pairwise_gaps

ORDER = ("clean", "mild", "moderate", "severe")
MIN_PIXELS = 20
"""Instances smaller than this in a view (slivers behind leaves) are left out of the miss rate."""


def measure(exact_masks: list[np.ndarray], config: MaskNoiseConfig, seed: int = 0) -> dict[str, float]:
    """Miss rate, merge rate of touching pairs and mean IoU of the instances kept alone, over all masks.

    An exact instance of at least ``MIN_PIXELS`` is *missed* if most of its pixels
    are background in the noisy mask; an instance is *matched* to the noisy label
    covering most of its pixels.
    A touching pair (gap <= 1 px) is *merged* if both match the same label.
    Boundary IoU is taken over instances whose label matches no other instance.
    """
    missed = instances = merged = pairs = 0
    ious = []
    for index, exact in enumerate(exact_masks):
        noisy = apply_mask_noise(exact, config, np.random.default_rng([seed, index]))
        match = {}
        for label in np.unique(exact[exact > 0]):
            region = exact == label
            values, counts = np.unique(noisy[region], return_counts=True)
            best = values[np.argmax(counts)]
            if best != 0:
                match[label] = best
            if region.sum() >= MIN_PIXELS:
                instances += 1
                missed += best == 0
        for a, b in pairwise_gaps(exact, 1.0):
            if a in match and b in match:
                pairs += 1
                merged += match[a] == match[b]
        owners = list(match.values())
        for label, best in match.items():
            if owners.count(best) == 1:
                a, b = exact == label, noisy == best
                ious.append((a & b).sum() / (a | b).sum())
    return {"miss": missed / instances, "merge": merged / max(pairs, 1), "iou": float(np.mean(ious)), "pairs": pairs}


@pytest.fixture(scope="module")
def exact_masks(small_scene: Path) -> list[np.ndarray]:
    scene = load_scene(small_scene)
    size = (scene.views[0].camera.width, scene.views[0].camera.height)
    return [read_instance_mask(small_scene / "ground_truth" / "instances" / f"{v.name}.png", size) for v in scene.views]


@pytest.fixture(scope="module")
def measured(exact_masks: list[np.ndarray]) -> dict[str, dict[str, float]]:
    return {name: measure(exact_masks, MASK_NOISE_PRESETS[name]) for name in ORDER}


def test_presets_are_named_clean_to_severe() -> None:
    assert tuple(MASK_NOISE_PRESETS) == ORDER


def test_clean_returns_the_exact_mask(exact_masks: list[np.ndarray]) -> None:
    for mask in exact_masks:
        clean = apply_mask_noise(mask, MASK_NOISE_PRESETS["clean"], np.random.default_rng(0))
        np.testing.assert_array_equal(clean, mask)


def test_scene_masks_have_touching_pairs(measured: dict[str, dict[str, float]]) -> None:
    assert measured["clean"]["pairs"] >= 30


@pytest.mark.parametrize(
    "name, miss, merge, iou",
    [
        ("mild", (0.01, 0.08), (0.04, 0.3), (0.82, 0.95)),
        ("moderate", (0.07, 0.22), (0.3, 0.6), (0.68, 0.82)),
        ("severe", (0.2, 0.4), (0.65, 0.95), (0.55, 0.72)),
    ],
)
def test_each_preset_does_what_it_says(measured, name: str, miss, merge, iou) -> None:
    got = measured[name]
    assert miss[0] <= got["miss"] <= miss[1], got
    assert merge[0] <= got["merge"] <= merge[1], got
    assert iou[0] <= got["iou"] <= iou[1], got


def test_severity_grows_monotonically(measured: dict[str, dict[str, float]]) -> None:
    assert measured["clean"] == {"miss": 0.0, "merge": 0.0, "iou": 1.0, "pairs": measured["clean"]["pairs"]}
    for weaker, stronger in zip(ORDER, ORDER[1:]):
        assert measured[weaker]["miss"] < measured[stronger]["miss"]
        assert measured[weaker]["merge"] < measured[stronger]["merge"]
        assert measured[weaker]["iou"] > measured[stronger]["iou"]


def test_labels_are_permuted_per_view(exact_masks: list[np.ndarray]) -> None:
    config = MaskNoiseConfig(permute_labels=True)
    same = 0
    for index, mask in enumerate(exact_masks):
        noisy = apply_mask_noise(mask, config, np.random.default_rng(index))
        labels = np.unique(mask[mask > 0])
        assert np.array_equal(np.unique(noisy[noisy > 0]), np.arange(1, labels.size + 1))
        mapping = {int(a): int(np.unique(noisy[mask == a])[0]) for a in labels}
        assert len(set(mapping.values())) == labels.size  # a bijection: regions unchanged
        same += all(a == b for a, b in mapping.items())
    assert same == 0


def test_seeded_and_input_untouched(exact_masks: list[np.ndarray]) -> None:
    mask = exact_masks[0]
    before = mask.copy()
    config = MASK_NOISE_PRESETS["severe"]
    a = apply_mask_noise(mask, config, np.random.default_rng(1))
    b = apply_mask_noise(mask, config, np.random.default_rng(1))
    c = apply_mask_noise(mask, config, np.random.default_rng(2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(mask, before)
    assert a.dtype == np.int32 and a.shape == mask.shape


def _two_squares(gap: int) -> np.ndarray:
    mask = np.zeros((40, 60), np.int32)
    mask[10:30, 5:25] = 4
    mask[10:30, 25 + gap : 45 + gap] = 9
    return mask


def test_merge_fills_the_gap_and_spares_distant_instances() -> None:
    config = MaskNoiseConfig(merge_rate=1.0, merge_distance=3.0)
    merged = apply_mask_noise(_two_squares(2), config, np.random.default_rng(0))
    assert set(np.unique(merged)) == {0, 4}
    assert np.all(merged[12:28, 5:47] == 4), "the 2-pixel gap between merged instances is filled"
    apart = apply_mask_noise(_two_squares(8), config, np.random.default_rng(0))
    np.testing.assert_array_equal(apart, _two_squares(8))


def test_nearer_pairs_merge_more_often() -> None:
    config = MaskNoiseConfig(merge_rate=0.8, merge_distance=4.0)
    rate = {
        gap: np.mean([len(np.unique(apply_mask_noise(_two_squares(gap), config, np.random.default_rng(s)))) == 2
                      for s in range(200)])
        for gap in (0, 2, 4)
    }
    assert rate[0] > rate[2] > rate[4] > 0.0
    assert rate[0] == pytest.approx(0.8, abs=0.08)


def test_small_instances_are_missed_more_often() -> None:
    mask = np.zeros((80, 80), np.int32)
    mask[5:45, 5:45] = 1  # 1600 px
    mask[60:64, 60:64] = 2  # 16 px
    mask[50:70, 5:25] = 3  # 400 px (the median)
    config = MaskNoiseConfig(miss_rate=0.2)
    kept = np.array([[label in apply_mask_noise(mask, config, np.random.default_rng(s)) for label in (1, 2, 3)]
                     for s in range(300)])
    miss = 1.0 - kept.mean(axis=0)
    assert miss[1] > miss[2] > miss[0]
    assert miss[2] == pytest.approx(0.2, abs=0.07)
    floor = apply_mask_noise(mask, MaskNoiseConfig(min_area=20), np.random.default_rng(0))
    assert set(np.unique(floor)) == {0, 1, 3}


def test_fragmented_instances_are_missed_more_often() -> None:
    mask = np.zeros((60, 120), np.int32)
    mask[10:30, 10:30] = 1  # one piece of 400 px
    for k in range(4):  # four pieces of 100 px: a crop seen through leaves
        mask[10 + 12 * (k // 2) : 20 + 12 * (k // 2), 60 + 12 * (k % 2) : 70 + 12 * (k % 2)] = 2
    config = MaskNoiseConfig(miss_rate=0.2)
    kept = np.array([[label in apply_mask_noise(mask, config, np.random.default_rng(s)) for label in (1, 2)]
                     for s in range(400)])
    miss = 1.0 - kept.mean(axis=0)
    assert miss[0] == pytest.approx(0.2, abs=0.06)
    assert miss[1] == pytest.approx(0.4, abs=0.08)


def test_boundary_offset_scales_with_instance_size() -> None:
    mask = np.zeros((200, 200), np.int32)
    mask[20:80, 20:80] = 1  # radius ~34 px
    mask[150:160, 150:160] = 2  # radius ~5.6 px
    config = MaskNoiseConfig(boundary=0.1, boundary_max=10.0)
    change = {1: [], 2: []}
    for s in range(100):
        noisy = apply_mask_noise(mask, config, np.random.default_rng(s))
        for label in (1, 2):
            side = np.sqrt((noisy == label).sum()) - np.sqrt((mask == label).sum())
            change[label].append(abs(side) / 2.0)
    # mean |offset| of a normal with sd 0.1 r is 0.08 r: ~2.7 px for the large square, ~0.45 px for the small one
    assert 1.8 < np.mean(change[1]) < 3.6
    assert np.mean(change[2]) < 1.0


def test_bad_masks_and_configs_are_refused() -> None:
    with pytest.raises(ValueError, match="2D array"):
        apply_mask_noise(np.zeros((2, 2, 3), np.int32), MaskNoiseConfig(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="2D array"):
        apply_mask_noise(np.zeros((4, 4)), MaskNoiseConfig(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="merge_rate"):
        MaskNoiseConfig(merge_rate=1.5)

