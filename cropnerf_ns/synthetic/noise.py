"""A model of the errors real 2D instance segmenters (SAM and the like) make, applied to exact masks.

Per view, in this order:

1. instances are missed: at a base rate that grows for small ones and ones broken
   into pieces by occluding leaves, plus extra chances for footprints only a few
   pixels across, for thin slivers and for crops mostly hidden (by the visible
   fraction of their footprint, which the generator knows from its render);
2. neighbouring instances are merged (touching ones most often, the gap between them filled);
3. small fragments break off regions as regions of their own;
4. each region's boundary moves out or in: a per-view bias and a per-region offset in
   pixels, plus a part relative to the region's size, plus a smooth wiggle (growth only
   into background);
5. holes are cut inside regions (a specular highlight or a shadow the segmenter leaves out);
6. regions are over-segmented: cut in two labels along a straight line through them;
7. stray blobs (false positives) appear on the background near the crops, and thin
   strips along leaf edges (bright leaf rims) on the plant's leaves;
8. the labels are permuted.

Errors a segmenter makes in pixels (boundaries, stray blobs, the smallest footprint it
finds) are given in pixels, so the same preset does relatively more harm at lower
resolutions, as it does with real segmenters. Every random choice comes from the
generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

EIGHT = np.ones((3, 3), bool)
"""8-connectivity, for pieces of a region."""


@dataclass(frozen=True)
class MaskNoiseConfig:
    """Strength of each error; all zero / False leaves a mask unchanged. Lengths and areas are in pixels."""

    miss_rate: float = 0.0
    """Probability of missing an unbroken instance of the view's median area; scaled by
    sqrt(median area / area * fragments), at most 0.9 (fragments: pieces left by occluders)."""
    min_area: int = 0
    """Instances with fewer pixels than this are always missed."""
    small_miss: float = 0.0
    """Extra probability of missing an instance narrower than ``small_diameter``; it rises linearly from 0 at
    that equivalent diameter to ``small_miss`` at 0 px (segmenters lose objects a few pixels across)."""
    small_diameter: float = 0.0
    """Equivalent diameter (px) under which ``small_miss`` applies."""
    hidden_miss: float = 0.0
    """Extra probability of missing a thin, mostly hidden instance: it rises linearly from 0 at a thickness of
    ``hidden_thickness`` to ``hidden_miss`` at 0. Thickness is the largest inscribed radius over the equivalent
    radius (about 0.9 for a whole disk, 0.7 for half a disk, under 0.5 for a sliver beside a leaf)."""
    hidden_thickness: float = 0.6
    """Thickness under which ``hidden_miss`` applies."""
    occlusion_miss: float = 0.0
    """Extra probability of missing an instance by how much of it occluders hide: it rises linearly from 0 at a
    visible fraction of ``occlusion_visible`` to ``occlusion_miss`` at 0 (needs each instance's visible fraction,
    the share of its footprint the view shows)."""
    occlusion_visible: float = 0.5
    """Visible fraction under which ``occlusion_miss`` applies."""
    merge_rate: float = 0.0
    """Probability of merging two touching instances; falls linearly to 0 at a gap of ``merge_distance + 1`` px."""
    merge_distance: float = 0.0
    """Largest gap in pixels between two instances that can still be merged."""
    split_rate: float = 0.0
    """Fraction of regions at least ``split_min_diameter`` across cut in two labels along a straight line
    within a quarter of their equivalent radius of their centroid (over-segmentation, as SAM does on lobed crops)."""
    split_min_diameter: float = 5.0
    """Smallest equivalent diameter (px) of a region that can be split."""
    fragment_rate: float = 0.0
    """Fraction of regions of at least ``fragment_min_area`` px from which one or two pieces break off, each
    a region of its own cut off by a 1 px gap (a crop broken into pieces by highlights, lint or thin occluders)."""
    fragment_min_area: int = 30
    """Smallest region (px) that can lose fragments."""
    fragment_size: tuple[float, float] = (0.25, 0.45)
    """Range of a fragment's radius as a fraction of its region's equivalent radius."""
    boundary: float = 0.0
    """Standard deviation of the size-relative part of the boundary offset, as a fraction of the equivalent radius."""
    boundary_px: float = 0.0
    """Standard deviation in pixels of the per-region part of the boundary offset, whatever the region's size."""
    boundary_bias: float = 0.0
    """Half-range in pixels of a per-view boundary offset shared by all its regions (a segmenter's threshold
    that dilates or erodes a whole image)."""
    boundary_max: float = 0.0
    """Largest boundary offset in pixels (either way)."""
    roughness: float = 0.0
    """Amplitude in pixels of a smooth random wiggle of the boundary."""
    hole_rate: float = 0.0
    """Fraction of regions at least ``hole_min_diameter`` across that lose an elliptic hole inside (a specular
    highlight or a shadow left out of the mask); the hole keeps a 1 px rim, so the region stays one piece."""
    hole_min_diameter: float = 10.0
    """Smallest equivalent diameter (px) of a region that can get a hole."""
    hole_size: tuple[float, float] = (0.2, 0.45)
    """Range of a hole's longer radius as a fraction of its region's equivalent radius."""
    strays_per_view: float = 0.0
    """Mean number of stray false-positive blobs per view (Poisson), each a region of its own, placed on
    background at least 2 px from any region, within the crops' bounding box grown by 20 px."""
    stray_diameter: tuple[float, float] = (3.0, 10.0)
    """Range of a stray blob's length in pixels (an ellipse 0.5-1 times as wide, its edge wobbling by 10%)."""
    leaf_strays_per_view: float = 0.0
    """Mean number of thin false positives per view (Poisson) along leaf edges (a bright leaf rim taken for
    crop), each a region of its own at least 2 px from any region; needs the view's leaf pixels."""
    leaf_stray_length: tuple[float, float] = (5.0, 15.0)
    """Range of a leaf-edge false positive's length in pixels (it is 1-2 px wide)."""
    permute_labels: bool = False
    """Relabel the view's regions 1..L in random order (labels then say nothing across views)."""

    def __post_init__(self) -> None:
        for name in ("miss_rate", "small_miss", "hidden_miss", "occlusion_miss", "occlusion_visible", "merge_rate",
                     "split_rate", "fragment_rate", "hole_rate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MaskNoiseConfig: {name} must be within 0-1")
        for name in ("min_area", "small_diameter", "hidden_thickness", "merge_distance", "split_min_diameter",
                     "fragment_min_area", "boundary", "boundary_px", "boundary_bias", "boundary_max", "roughness",
                     "strays_per_view", "hole_min_diameter", "leaf_strays_per_view"):
            if getattr(self, name) < 0:
                raise ValueError(f"MaskNoiseConfig: {name} must be >= 0")
        for name in ("fragment_size", "stray_diameter", "hole_size", "leaf_stray_length"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"MaskNoiseConfig: {name} must be a range (low, high) with 0 < low <= high")

    @property
    def needs_visibility(self) -> bool:
        """Whether the noise needs each instance's visible fraction (occlusion-driven misses)."""
        return self.occlusion_miss > 0.0

    @property
    def needs_leaves(self) -> bool:
        """Whether the noise needs the view's leaf pixels (false positives on leaf edges)."""
        return self.leaf_strays_per_view > 0.0


_MODERATE = MaskNoiseConfig(
    miss_rate=0.06, min_area=12, small_miss=0.3, small_diameter=6.0, hidden_miss=0.3, merge_rate=0.4,
    merge_distance=3.0, fragment_rate=0.05, boundary=0.1, boundary_px=0.5, boundary_bias=0.5, boundary_max=2.0,
    roughness=0.6, strays_per_view=0.3, permute_labels=True,
)
MASK_NOISE_PRESETS: dict[str, MaskNoiseConfig] = {
    "clean": MaskNoiseConfig(),
    "mild": MaskNoiseConfig(
        miss_rate=0.02, min_area=6, small_miss=0.1, small_diameter=5.0, merge_rate=0.15, merge_distance=1.0,
        boundary=0.06, boundary_px=0.3, boundary_bias=0.3, boundary_max=1.0, roughness=0.3, strays_per_view=0.1,
        permute_labels=True,
    ),
    "moderate": _MODERATE,
    "severe": MaskNoiseConfig(
        miss_rate=0.1, min_area=20, small_miss=0.4, small_diameter=8.0, hidden_miss=0.5, merge_rate=0.75,
        merge_distance=5.0, fragment_rate=0.1, boundary=0.1, boundary_px=1.0, boundary_bias=1.0, boundary_max=3.0,
        roughness=0.8, strays_per_view=1.2, permute_labels=True,
    ),
    "oversplit": replace(_MODERATE, split_rate=0.25),
    "realistic": MaskNoiseConfig(
        miss_rate=0.05, min_area=12, small_miss=0.3, small_diameter=6.0, occlusion_miss=0.35, occlusion_visible=0.6,
        merge_rate=0.5, merge_distance=6.0, split_rate=0.1, split_min_diameter=20.0, fragment_rate=0.05,
        boundary=0.08, boundary_px=0.7, boundary_bias=1.0, boundary_max=3.0, roughness=0.8, hole_rate=0.15,
        strays_per_view=0.3, leaf_strays_per_view=1.0, permute_labels=True,
    ),
    "realistic-severe": MaskNoiseConfig(
        miss_rate=0.08, min_area=20, small_miss=0.4, small_diameter=8.0, occlusion_miss=0.5, occlusion_visible=0.7,
        merge_rate=0.7, merge_distance=8.0, split_rate=0.2, split_min_diameter=16.0, fragment_rate=0.1,
        boundary=0.1, boundary_px=1.0, boundary_bias=1.8, boundary_max=4.0, roughness=1.0, hole_rate=0.3,
        strays_per_view=0.8, leaf_strays_per_view=2.5, permute_labels=True,
    ),
}
"""Named noise levels from exact masks to a poor segmenter (clean, mild, moderate, severe: severity grows in
this order), and ``oversplit``: moderate with a quarter of the regions cut in two labels. The base miss rates
and boundary parts set the missed, merged and boundary-IoU figures of the four graded presets, which fragments,
strays and pixel offsets leave as they are on the default scene; ``python -m cropnerf_ns.synthetic.noise_stats
SCENE`` prints them.

``realistic`` and ``realistic-severe`` model the errors published segmenters make on fruit: a fine-tuned
YOLO-seg or Mask R-CNN (``realistic``), and a zero-shot or poorly matched one (``realistic-severe``). They
need the generator's visible fraction of each instance and each view's leaf pixels. Their parameters were set
so that the statistics below (measured by ``noise_stats`` on a default cotton scene, seed 11, every second
view) match what these sources report, never by counting with them:

- whole and hidden crops missed: Mask R-CNN finds Fuji apples with F1 0.816 in single images (Gene-Mola et
  al. 2020, Computers and Electronics in Agriculture 169, Fuji-SfM: 11 trees, 1455 apples); YOLO11 / YOLOv8
  segmentation of immature apples has mask recall 0.858 on non-occluded and 0.800 on occluded fruit (Sapkota
  and Karkee 2024, arXiv:2410.19869); on MinneApple's dense trees fine-tuned YOLO11 reaches F1 0.69-0.72 and
  zero-shot SAM3 0.60 (Sapkota et al. 2025, arXiv:2512.11884). ``realistic`` misses 0.22 of all instances,
  0.14 of those at least 90 % visible and 0.40 of those under half visible; ``realistic-severe`` 0.34, 0.21
  and 0.61;
- boundaries and per-view bias: YOLO11's F1 on MinneApple falls 48-50 points from a match IoU of 0.15 to 0.95
  while SAM3's falls 4 (Sapkota et al. 2025), so a trained segmenter's boundaries are off by a good part of a
  small fruit's radius; MinneApple's semantic mIoU is 0.65-0.70 for UNet-ResNet models (Multi-Stage Residual
  Refinement for Apple Segmentation on MinneApple, InterAI 2026) and 0.55 for a Mask R-CNN (Apple Detection
  and Segmentation Using Mask R-CNN, indico.global event 10039). Matched instances have IoU 0.68 (0.57), a
  mean radius change of 0.9 (1.3) px and a per-view shared part of 0.6 (0.9) px on crops of median 56 px;
- false positives: mask precision 0.831 for YOLO11n-seg (Sapkota and Karkee 2024) and 0.854 for a YOLOv8-seg
  on seed cotton (Jiang et al. 2024, Agriculture 14, 1499) mean 1.5-3 false regions per view with 10-20 crops
  in a view: ``realistic`` makes 1.5 per view, 1.3 of them on leaf edges (``realistic-severe`` 3.4, 2.7);
- merges of neighbours up to 6 (8) px apart (0.58 (0.76) of touching pairs merged, against 0.48 for
  ``moderate``), splits of regions over 20 (16) px across (few regions are that large at 320x240: 0.004
  (0.04) of matched instances split there; more at higher resolutions) and holes (a highlight or a shadow
  left out) in 13 (20) % of matched regions: the sources name clustered fruit and uneven light as causes of
  merged, split and broken masks but give no rate; these rates are our judgement.
"""


def apply_mask_noise(
    mask: np.ndarray,
    config: MaskNoiseConfig,
    rng: np.random.Generator,
    visible: np.ndarray | None = None,
    leaves: np.ndarray | None = None,
) -> np.ndarray:
    """A noisy copy of the instance mask ``mask`` ((H, W) ints, 0 = background) as (H, W) int32.

    ``visible`` ((max label + 1,) floats, 0-1) is the share of each instance's footprint the view shows (occluders
    left out), needed when ``config.needs_visibility``; ``leaves`` ((H, W) bool) the view's leaf pixels, needed
    when ``config.needs_leaves``. The input is not changed. With ``permute_labels`` the output's labels are
    1..L in random order; otherwise the input's labels are kept (a merged region
    takes the smallest of its labels; split halves, fragments and stray blobs
    take new labels above the largest), so the ``clean`` preset returns the input.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2 or not np.issubdtype(mask.dtype, np.integer) or (mask.size and mask.min() < 0):
        raise ValueError("apply_mask_noise: mask must be a 2D array of non-negative integer labels")
    if config.needs_visibility and (visible is None or len(visible) <= int(mask.max(initial=0))):
        raise ValueError("apply_mask_noise: occlusion_miss needs the visible fraction of every label (visible)")
    if config.needs_leaves and (leaves is None or np.shape(leaves) != mask.shape):
        raise ValueError("apply_mask_noise: leaf_strays_per_view needs the view's leaf pixels (leaves, as the mask)")
    out = mask.astype(np.int32, copy=True)
    labels, areas = np.unique(out[out > 0], return_counts=True)
    if labels.size == 0:
        return out
    out = _miss(out, labels, areas, config, rng, visible)
    out = _merge(out, config, rng)
    out = _fragment(out, config, rng)
    out = _move_boundaries(out, config, rng)
    out = _holes(out, config, rng)
    out = _split(out, config, rng)
    out = _add_strays(out, mask > 0, config, rng)
    if config.needs_leaves:
        out = _leaf_strays(out, np.asarray(leaves, bool), config, rng)
    return _relabel(out, config.permute_labels, rng)


def _miss(
    out: np.ndarray, labels: np.ndarray, areas: np.ndarray, config: MaskNoiseConfig, rng, visible: np.ndarray | None
) -> np.ndarray:
    """Set missed instances to background: small, broken-up, thin and mostly hidden ones more often."""
    p = np.zeros(len(labels))
    if config.miss_rate > 0.0 or config.hidden_miss > 0.0:
        windows = _windows(out, 1)
        fragments, thickness = np.ones(len(labels)), np.ones(len(labels))
        for i, label in enumerate(labels):
            region = out[windows[int(label)]] == label
            fragments[i] = ndimage.label(region, structure=EIGHT)[1]
            thickness[i] = ndimage.distance_transform_edt(region).max() / np.sqrt(areas[i] / np.pi)
        p = np.minimum(config.miss_rate * np.sqrt(np.median(areas) / areas * fragments), 0.9)
        p = 1.0 - (1.0 - p) * (1.0 - config.hidden_miss * np.clip(1.0 - thickness / config.hidden_thickness, 0, 1))
    if config.small_miss > 0.0 and config.small_diameter > 0.0:
        diameter = np.sqrt(4.0 * areas / np.pi)
        p = 1.0 - (1.0 - p) * (1.0 - config.small_miss * np.clip(1.0 - diameter / config.small_diameter, 0, 1))
    if config.needs_visibility:
        hidden = np.clip(1.0 - np.asarray(visible, float)[labels] / max(config.occlusion_visible, 1e-9), 0, 1)
        p = 1.0 - (1.0 - p) * (1.0 - config.occlusion_miss * hidden)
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


def _picked(out: np.ndarray, rate: float, min_area: float, pad: int, rng):
    """Yield ``(label, window view, region)`` of the regions picked at ``rate`` with at least ``min_area`` px.

    One draw per region in label order; the window (grown by ``pad``) is a view, so edits land in ``out``.
    """
    for label, win in _windows(out, pad).items():
        sub = out[win]
        region = sub == label
        if rng.random() < rate and region.sum() >= min_area:
            yield label, sub, region


def _split(out: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Cut a ``split_rate`` share of the regions in two labels along a random line near their centroid."""
    if config.split_rate <= 0.0:
        return out
    next_label = int(out.max()) + 1
    for _, sub, region in _picked(out, config.split_rate, np.pi * (config.split_min_diameter / 2.0) ** 2, 0, rng):
        rows, cols = np.nonzero(region)
        angle = rng.uniform(0.0, np.pi)
        side = (rows - rows.mean()) * np.cos(angle) + (cols - cols.mean()) * np.sin(angle)
        cut = side > rng.uniform(-0.25, 0.25) * np.sqrt(rows.size / np.pi)
        if 0 < cut.sum() < rows.size:
            sub[rows[cut], cols[cut]] = next_label
            next_label += 1
    return out


def _fragment(out: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Break one or two pieces off a ``fragment_rate`` share of the regions, each cut off by a 1 px gap."""
    if config.fragment_rate <= 0.0:
        return out
    next_label = int(out.max()) + 1
    for label, sub, region in _picked(out, config.fragment_rate, config.fragment_min_area, 1, rng):
        area = int(region.sum())
        radius = np.sqrt(area / np.pi)
        rows, cols = np.nonzero(region)
        far = np.hypot(rows - rows.mean(), cols - cols.mean()) > 0.4 * radius  # pieces break off near the edge
        if not far.any():
            continue
        for _ in range(int(rng.integers(1, 3))):
            k = rng.choice(np.flatnonzero(far))
            size = max(rng.uniform(*config.fragment_size) * radius, 1.5)
            yy, xx = np.ogrid[: sub.shape[0], : sub.shape[1]]
            piece = (sub == label) & ((yy - rows[k]) ** 2 + (xx - cols[k]) ** 2 <= size * size)
            moat = ndimage.binary_dilation(piece, EIGHT) & ~piece & (sub == label)
            if piece.sum() < 2 or (sub == label).sum() - piece.sum() - moat.sum() < 0.5 * area:
                continue
            sub[moat] = 0
            sub[piece] = next_label
            next_label += 1
    return out


def _move_boundaries(out: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Grow or shrink each region by a pixel and a size-relative offset plus a smooth wiggle (growth into
    background only)."""
    if config.boundary <= 0.0 and config.boundary_px <= 0.0 and config.boundary_bias <= 0.0 and config.roughness <= 0:
        return out
    bias = rng.uniform(-config.boundary_bias, config.boundary_bias) if config.boundary_bias > 0.0 else 0.0
    pad = int(np.ceil(config.boundary_max + config.roughness)) + 2
    original = out.copy()
    for label, win in _windows(original, pad).items():
        sub = original[win]
        region = sub == label
        radius = np.sqrt(region.sum() / np.pi)
        offset = bias + rng.normal(0.0, config.boundary * radius)
        if config.boundary_px > 0.0:
            offset += rng.normal(0.0, config.boundary_px)
        offset = float(np.clip(offset, -config.boundary_max, config.boundary_max))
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


def _add_strays(out: np.ndarray, crops: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Add about ``strays_per_view`` small false-positive blobs on background near the crops."""
    if config.strays_per_view <= 0.0:
        return out
    count = int(rng.poisson(config.strays_per_view))
    rows, cols = np.nonzero(crops)
    h, w = out.shape
    top, bottom = max(rows.min() - 20, 0), min(rows.max() + 21, h)
    left, right = max(cols.min() - 20, 0), min(cols.max() + 21, w)
    blocked = ndimage.binary_dilation(out > 0, EIGHT, iterations=2)
    next_label = int(out.max()) + 1
    for _ in range(count):
        diameter = rng.uniform(*config.stray_diameter)
        half = int(np.ceil(diameter / 2.0)) + 1
        yy, xx = np.mgrid[-half : half + 1, -half : half + 1].astype(float)
        angle, squash = rng.uniform(0.0, np.pi), rng.uniform(0.5, 1.0)
        u = xx * np.cos(angle) + yy * np.sin(angle)
        v = (yy * np.cos(angle) - xx * np.sin(angle)) / squash
        wobble = ndimage.gaussian_filter(rng.normal(size=u.shape), sigma=1.0)
        blob = np.hypot(u, v) + 0.1 * diameter * wobble / max(wobble.std(), 1e-9) <= diameter / 2.0
        if not blob.any():
            continue
        for _ in range(10):  # a few tries to find free background
            y = int(rng.integers(top, max(bottom - blob.shape[0], top) + 1))
            x = int(rng.integers(left, max(right - blob.shape[1], left) + 1))
            window = (slice(y, y + blob.shape[0]), slice(x, x + blob.shape[1]))
            piece = blob[: h - y, : w - x]
            if piece.any() and not np.any(blocked[window] & piece):
                out[window][piece] = next_label
                blocked[window] |= ndimage.binary_dilation(piece, EIGHT, iterations=2)
                next_label += 1
                break
    return out


def _holes(out: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Cut an elliptic hole inside a ``hole_rate`` share of the regions, keeping a 1 px rim around it."""
    if config.hole_rate <= 0.0:
        return out
    for _, sub, region in _picked(out, config.hole_rate, np.pi * (config.hole_min_diameter / 2.0) ** 2, 0, rng):
        depth = ndimage.distance_transform_edt(region)
        radius = np.sqrt(region.sum() / np.pi)
        long = rng.uniform(*config.hole_size) * radius
        short = long * rng.uniform(0.5, 1.0)
        inside = np.argwhere(depth > short + 1.0)  # centres whose hole keeps a rim on its short axis
        if len(inside) == 0:
            continue
        cy, cx = inside[rng.integers(len(inside))]
        angle = rng.uniform(0.0, np.pi)
        yy, xx = np.mgrid[: sub.shape[0], : sub.shape[1]]
        u = (xx - cx) * np.cos(angle) + (yy - cy) * np.sin(angle)
        v = (yy - cy) * np.cos(angle) - (xx - cx) * np.sin(angle)
        hole = region & ((u / long) ** 2 + (v / short) ** 2 <= 1.0) & (depth > 1.0)
        rest = region & ~hole
        if hole.any() and ndimage.label(rest, structure=EIGHT)[1] == 1:
            sub[hole] = 0
    return out


def _leaf_strays(out: np.ndarray, leaves: np.ndarray, config: MaskNoiseConfig, rng) -> np.ndarray:
    """Add about ``leaf_strays_per_view`` thin false positives along the edges of the leaves, away from regions."""
    count = int(rng.poisson(config.leaf_strays_per_view))
    blocked = ndimage.binary_dilation(out > 0, EIGHT, iterations=2)
    edge = leaves & ~ndimage.binary_erosion(leaves, EIGHT, border_value=1)  # leaf pixels beside a non-leaf one
    candidates = np.argwhere(edge & ~blocked)
    next_label = int(out.max()) + 1
    for _ in range(count):
        if len(candidates) == 0:
            break
        y, x = candidates[rng.integers(len(candidates))]
        half = rng.uniform(*config.leaf_stray_length) / 2.0
        if blocked[y, x]:  # beside a stray placed before
            continue
        r = int(np.ceil(half)) + 1
        win = (slice(max(y - r, 0), min(y + r + 1, out.shape[0])), slice(max(x - r, 0), min(x + r + 1, out.shape[1])))
        yy, xx = np.mgrid[win[0], win[1]]
        near = (yy - y) ** 2 + (xx - x) ** 2 <= half * half
        strip = edge[win] & near & ~blocked[win]
        if rng.random() < 0.5:  # some rims are 2 px wide
            strip = ndimage.binary_dilation(strip, EIGHT) & leaves[win] & near & ~blocked[win]
        pieces, _ = ndimage.label(strip, structure=EIGHT)
        strip = pieces == pieces[y - win[0].start, x - win[1].start]  # the piece through the seed (which is in it)
        if strip.sum() >= 3:
            out[win][strip] = next_label
            next_label += 1
            blocked[win] |= ndimage.binary_dilation(strip, EIGHT, iterations=2)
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
