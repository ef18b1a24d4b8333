"""A model of the errors real 2D instance segmenters (SAM and the like) make, applied to exact masks.

Per view, in this order: instances are missed (small ones, and ones broken
into pieces by occluding leaves, more often), neighbouring instances are
merged (touching ones most often, the gap between them filled), each remaining
region's boundary is moved out or in by a few pixels (relative to its size,
with a smooth wiggle; growth only into background), and the labels are permuted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class MaskNoiseConfig:
    """Strength of each error; all zero / False leaves a mask unchanged."""

    miss_rate: float = 0.0
    """Probability of missing an unbroken instance of the view's median area; scaled by
    sqrt(median area / area * fragments), at most 0.9 (fragments: pieces left by occluders)."""
    min_area: int = 0
    """Instances with fewer pixels than this are always missed."""
    merge_rate: float = 0.0
    """Probability of merging two touching instances; falls linearly to 0 at a gap of ``merge_distance + 1`` px."""
    merge_distance: float = 0.0
    """Largest gap in pixels between two instances that can still be merged."""
    boundary: float = 0.0
    """Standard deviation of the boundary offset, as a fraction of the instance's equivalent radius."""
    boundary_max: float = 0.0
    """Largest boundary offset in pixels (either way)."""
    roughness: float = 0.0
    """Amplitude in pixels of a smooth random wiggle of the boundary."""
    permute_labels: bool = False
    """Relabel the view's instances 1..L in random order (labels then say nothing across views)."""

    def __post_init__(self) -> None:
        for name in ("miss_rate", "merge_rate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MaskNoiseConfig: {name} must be within 0-1")
        for name in ("min_area", "merge_distance", "boundary", "boundary_max", "roughness"):
            if getattr(self, name) < 0:
                raise ValueError(f"MaskNoiseConfig: {name} must be >= 0")


MASK_NOISE_PRESETS: dict[str, MaskNoiseConfig] = {
    "clean": MaskNoiseConfig(),
    "mild": MaskNoiseConfig(
        miss_rate=0.02, min_area=6, merge_rate=0.15, merge_distance=1.0,
        boundary=0.08, boundary_max=1.0, roughness=0.3, permute_labels=True,
    ),
    "moderate": MaskNoiseConfig(
        miss_rate=0.08, min_area=12, merge_rate=0.4, merge_distance=3.0,
        boundary=0.15, boundary_max=2.0, roughness=0.6, permute_labels=True,
    ),
    "severe": MaskNoiseConfig(
        miss_rate=0.12, min_area=20, merge_rate=0.75, merge_distance=5.0,
        boundary=0.25, boundary_max=3.0, roughness=0.8, permute_labels=True,
    ),
}
"""Named noise levels from exact masks to a poor segmenter; severity grows in this order."""


def apply_mask_noise(mask: np.ndarray, config: MaskNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """A noisy copy of the instance mask ``mask`` ((H, W) ints, 0 = background) as (H, W) int32.

    The input is not changed. With ``permute_labels`` the output's labels are
    1..L in random order; otherwise the input's labels are kept (a merged region
    takes the smallest of its labels), so the ``clean`` preset returns the input.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2 or not np.issubdtype(mask.dtype, np.integer) or (mask.size and mask.min() < 0):
        raise ValueError("apply_mask_noise: mask must be a 2D array of non-negative integer labels")
    out = mask.astype(np.int32, copy=True)
    labels, areas = np.unique(out[out > 0], return_counts=True)
    if labels.size == 0:
        return out
    out = _miss(out, labels, areas, config, rng)
    out = _merge(out, config, rng)
    out = _move_boundaries(out, config, rng)
    return _relabel(out, config.permute_labels, rng)


def _miss(out: np.ndarray, labels: np.ndarray, areas: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Set missed instances to background: small ones and ones broken up by occluders more often."""
    p = np.zeros(len(labels))
    if config.miss_rate > 0.0:
        windows = _windows(out, 0)
        fragments = np.array(
            [ndimage.label(out[windows[int(label)]] == label, structure=np.ones((3, 3)))[1] for label in labels]
        )
        p = np.minimum(config.miss_rate * np.sqrt(np.median(areas) / areas * fragments), 0.9)
    missed = (rng.random(len(labels)) < p) | (areas < config.min_area)
    if np.any(missed):
        out[np.isin(out, labels[missed])] = 0
    return out


def _windows(out: np.ndarray, pad: int) -> dict[int, tuple[slice, slice]]:
    """Bounding box of each label grown by ``pad`` pixels, clipped to the image."""
    boxes = ndimage.find_objects(out)
    h, w = out.shape
    return {
        label: (
            slice(max(b[0].start - pad, 0), min(b[0].stop + pad, h)),
            slice(max(b[1].start - pad, 0), min(b[1].stop + pad, w)),
        )
        for label, b in enumerate(boxes, start=1)
        if b is not None
    }


def pairwise_gaps(mask: np.ndarray, max_gap: float) -> dict[tuple[int, int], float]:
    """Gap in pixels (0 = 4/8-adjacent) between each pair of labels at most ``max_gap`` apart."""
    pad = int(np.ceil(max_gap)) + 2
    gaps: dict[tuple[int, int], float] = {}
    for label, win in _windows(mask, pad).items():
        sub = mask[win]
        dist = ndimage.distance_transform_edt(sub != label)
        for other in np.unique(sub[(sub > label)]):
            gap = float(dist[sub == other].min()) - 1.0
            if gap <= max_gap:
                gaps[(label, int(other))] = max(gap, 0.0)
    return gaps


def _merge(out: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Merge neighbouring instances at random, nearer ones more often, and fill the gap between them."""
    if config.merge_rate <= 0.0:
        return out
    gaps = pairwise_gaps(out, config.merge_distance)
    parent: dict[int, int] = {}

    def root(x: int) -> int:
        while parent.get(x, x) != x:
            x = parent[x]
        return x

    bridges = []
    for (a, b), gap in sorted(gaps.items()):
        if rng.random() < config.merge_rate * (1.0 - gap / (config.merge_distance + 1.0)):
            ra, rb = root(a), root(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
            bridges.append((a, b, gap))
    for a, b, gap in bridges:
        target = root(a)
        pair = (out == a) | (out == b) | (out == target)
        radius = int(np.ceil(gap / 2.0)) + 1
        closed = ndimage.binary_closing(pair, structure=_disk(radius), border_value=0)
        out[closed & (out == 0)] = target
    for label in list(parent):
        out[out == label] = root(label)
    return out


def _move_boundaries(out: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Grow or shrink each region by a size-relative offset plus a smooth wiggle (growth into background only)."""
    if config.boundary <= 0.0 and config.roughness <= 0.0:
        return out
    pad = int(np.ceil(config.boundary_max + config.roughness)) + 2
    original = out.copy()
    for label, win in _windows(original, pad).items():
        sub = original[win]
        region = sub == label
        radius = np.sqrt(region.sum() / np.pi)
        offset = float(np.clip(rng.normal(0.0, config.boundary * radius), -config.boundary_max, config.boundary_max))
        wiggle = np.zeros(region.shape)
        if config.roughness > 0.0:
            field = ndimage.gaussian_filter(rng.normal(size=region.shape), sigma=2.0)
            wiggle = config.roughness * field / max(field.std(), 1e-9)
        signed = np.where(
            region,
            0.5 - ndimage.distance_transform_edt(region),
            ndimage.distance_transform_edt(~region) - 0.5,
        )
        grown = signed < offset + wiggle
        target = out[win]
        target[region & ~grown] = 0
        target[grown & ~region & (sub == 0) & (target == 0)] = label
    return out


def _relabel(out: np.ndarray, permute: bool, rng) -> np.ndarray:
    """Labels replaced by a random order of 1..L if ``permute``; otherwise kept as they are."""
    labels = np.unique(out[out > 0])
    if not permute or labels.size == 0:
        return out
    lookup = np.zeros(int(labels.max()) + 1, np.int32)
    lookup[labels] = rng.permutation(labels.size) + 1
    return lookup[out]


def _disk(radius: int) -> np.ndarray:
    y, x = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    return x * x + y * y <= radius * radius
