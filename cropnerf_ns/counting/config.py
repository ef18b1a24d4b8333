"""Parameters of the counting module: every value that can change a count, with its unit and reason.

Every length is scale-free: in nerfstudio's normalised frame (poses centred
and scaled to the unit cube, see :mod:`cropnerf_ns.data.normalisation`), in
multiples of the crop cloud's point spacing, in image pixels, or a multiple of
the instance diameter estimated from the masks; so the same values serve a
cotton plant at 1 m and an apple tree at 3 m. ``ns-cropcount`` records them
all in ``count.json``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Literal, get_args

Variant = Literal["baseline", "visibility", "consistency", "both", "full", "cropnerf+"]
"""How subclusters are merged.

- ``baseline``: affinity ``sum_j (+-1)`` over views where both have a label, merged when > 0;
- ``visibility``: affinity ``sum_j v_ij v_i'j (+-1)``, merged when > 0;
- ``consistency``: affinity ``sum_j c_ij c_i'j (+-1)``, merged when > 0;
- ``both``: affinity ``sum_j r_ij r_i'j (+-1)`` (r = v c), merged when > 0;
- ``full``: the paper: ``both`` plus signed label propagation, K subclusters per supercluster;
- ``cropnerf+``: this project's method (see :mod:`cropnerf_ns.counting.pipeline`).

The first four merge the connected components of positive edges (the paper's
"merged iff affinity > 0", applied transitively).
"""

VARIANTS: tuple[str, ...] = get_args(Variant)
CONFIDENCE_FIELDS: tuple[str, ...] = ("bootstrap_samples", "survival_jaccard", "interval_width", "interval_relative")
"""Parameters of the confidences and the interval (:mod:`cropnerf_ns.counting.confidence`): they move no count."""
PAPER_VARIANTS: tuple[str, ...] = VARIANTS[:-1]
"""The variants of the paper's ablation table; they use ``num_subclusters`` (K)."""

FRACTIONS: tuple[str, ...] = (
    "size_min_coverage", "size_max_blocked", "size_check_quantile", "size_landing", "min_support", "min_ownership",
    "min_seen_area", "min_instance_points", "elongation_quantile", "survival_jaccard",
)
"""Parameters that are shares (0 to 1); the others are counts (>= 1), tolerances (>= 0) or positive."""
_SHRINKS = ("size_probe",)
"""Factors that make a size smaller: strictly between 0 and 1."""
_NON_NEGATIVE = ("depth_tolerance", "boundary_px", "min_disagreement", "round_excess", "interval_relative")
_AT_LEAST_ONE = (
    "dbscan_min_points", "num_subclusters", "size_views", "size_min_samples", "max_raster_width", "size_passes",
    "footprint_cap", "max_footprint_cells", "bootstrap_samples",
)


@dataclass(frozen=True)
class CountingConfig:
    """Counting parameters (scale-free: normalised units, point spacings, pixels or instance diameters)."""

    variant: Variant = "cropnerf+"
    """Merge method; ``full`` is the paper as published, ``cropnerf+`` the default."""
    seed: int = 0
    """Seed of k-means, of the label-propagation order and of the view resamples of the confidences."""

    # Partition (all variants).
    dbscan_eps: float = 0.02
    """DBSCAN neighbourhood radius for superclusters, normalised units (paper: 0.02)."""
    dbscan_min_points: int = 30
    """DBSCAN core-point threshold (paper: 30); points of no cluster are outliers."""
    num_subclusters: int = 10
    """K: k-means subclusters per supercluster for the paper variants (paper: 10)."""

    # Rasters (all variants).
    raster_cell: float = 1.5
    """Raster cell side in crop point spacings at the view's median crop depth (at least 1 pixel): a cell then
    holds about two points, so a sampled surface covers the raster without holes."""
    max_raster_width: int = 640
    """Most raster cells across an image: finer only costs time (a crop is still 15 to 30 cells across)."""
    footprint: float = 1.25
    """Radius of each point's disk in the z-buffers, in point spacings (fills the holes between points)."""
    footprint_cap: float = 8.0
    """Largest spacing of a point, in typical point spacings of its cloud: each point's spacing is measured from
    the points around it (:func:`cropnerf_ns.counting.partition.local_spacing`), so a sparse part of a cloud (a
    thin leaf, a rarely seen wall) still hides what lies behind it; the cap keeps an isolated floater from
    covering a crop."""
    max_footprint_cells: int = 12
    """Largest footprint radius in raster cells (a point near the camera is clipped to it): at the median crop
    depth a point's footprint has a radius of about one cell (``footprint / raster_cell``), a point of the
    sparsest kind (``footprint_cap``) about seven."""
    depth_tolerance: float = 2.0
    """A crop point is visible when no environment surface is nearer by more than this many spacings (the
    jitter of a surface sampled twice, once in each cloud)."""

    # cropnerf+: instance size.
    instance_diameter: float | None = None
    """A known crop diameter in the clouds' units (e.g. metres) instead of the estimate from the masks; None
    (the default) estimates it, so no crop needs it. Either is checked against the partition it cuts
    (``size_tolerance``, ``size_pieces``, ``size_pieces_weighted``); the masks measure the crop's elongation
    either way (``round_excess``)."""
    size_views: int = 64
    """Masked views (evenly spread) whose mask regions are measured for the instance diameter: 64 views give
    hundreds of regions, enough for a steady median even when most are occluded or merged."""
    boundary_px: float = 3.0
    """Mask boundary error tolerated when sizing mask regions, in pixels: visible crop within this distance of a
    region counts to it (real segmenters erode or dilate boundaries by 1 to 3 pixels at any footprint)."""
    size_min_coverage: float = 0.3
    """A region sizes an instance only if at least this share of its mask lies on visible crop (the cloud
    explains it; stray blobs on leaves do not)."""
    size_max_blocked: float = 0.35
    """... and at most this share of its rim may hide more of it (a leaf or a nearer crop in front)."""
    size_min_samples: int = 10
    """Fewest such regions for a size estimate; with fewer (sparse masks), ``size_max_blocked`` is relaxed."""
    size_blocked_step: float = 0.15
    """... by this share of the rim per step (0.35, 0.5, 0.65, ... 1), so the least hidden regions still size
    the crop: every hidden region reads small."""
    size_tolerance: float = 0.2
    """After each partition its instances are measured (extents, :func:`cropnerf_ns.counting.size.
    instance_extents`). When their ``size_check_quantile`` is smaller than the diameter assumed by more than a
    factor ``1 + size_tolerance``, the size was too large (isolated crops whole, touching ones merged): it
    re-runs with a smaller size. The same tolerance bounds that smaller size from below: at least the masks'
    estimate over ``1 + size_tolerance`` (:func:`cropnerf_ns.counting.size.bounded_landing`). The extents read at
    right and too large sizes: ``benchmarks/results/counting_parameters.md``."""
    size_check_quantile: float = 0.25
    """... the quantile of the instances' extents compared: the smaller instances are the single crops (the
    median cannot see a size too large under severe masks, where merged masks inflate the larger extents as
    much as the excess size does)."""
    size_landing: float = 0.1
    """... the quantile of the instances' extents taken then: the smallest instances are the isolated crops.
    The same quantile weighted by the instances' points must be below the bar too: fragments and partly
    reconstructed crops hold few points (``benchmarks/results/counting_parameters.md``)."""
    size_pieces: float = 0.35
    """Instances larger than the assumed diameter by more than a factor ``1 + size_pieces`` (their median) are
    pieces of crops held apart by ``max_span``: it re-runs with their median as the size, a lower bound of the
    crop's, so the correction never overshoots and a second one finishes it
    (:func:`cropnerf_ns.counting.size.corrected_size`). The bar lies between what pieces read and what right sizes
    read (lobed and elongated crops extend beyond their mask-equivalent diameter, merged masks join pairs;
    ``benchmarks/results/counting_parameters.md``)."""
    size_pieces_weighted: float = 0.08
    """... and when that median is under the bar but the ``size_landing`` quantile weighted by the instances'
    points is larger than the assumed diameter by more than a factor ``1 + size_pieces_weighted``, even the
    instances that hold the smallest share of the crop points are larger than the size (the median of a
    partition whose crops are partly cut reads like merged pairs'): it re-runs with that quantile, a gentle step
    (``benchmarks/results/counting_parameters.md``)."""
    size_probe: float = 0.5
    """The size the partitions settle on is tried again at this fraction of it, unless a size that small was
    tried or it would be below the masks' estimate over ``1 + size_tolerance`` (a crop cloud in shreds agrees
    with any small size; :func:`cropnerf_ns.counting.size.next_partition`): cut with half the true size, crops
    come apart in pieces that read larger than the size (long crops in halves that read smaller), so the size
    stands; cut with half of twice the true size, crops are whole and it is taken (on a dense tree a size too
    large leaves no crop isolated, and its extents agree with it). Half, not 0.7: below a right size two guards
    then refuse the probe, the pieces' extent and the count, which grows about as the square of the shrink
    (``benchmarks/results/counting_size_curve.md``). It costs one more partition's merge per count; the views
    are rasterised once (``benchmarks/results/counting_parameters.md``)."""
    size_passes: int = 4
    """Most partitions per count: from half the true size the pieces' median takes two re-runs and the weighted
    check one more; from twice it one landing settles it; the last partition is kept if none agrees (the one
    before a refused landing, :func:`cropnerf_ns.counting.size.next_size`)."""

    # cropnerf+: partition and merge, in instance diameters d.
    min_points_fraction: float = 0.25
    """DBSCAN's min_points is at most this share of the points a surface puts within eps (sparse clouds)."""
    regroup: float = 0.3
    """Superclusters closer than this many d share one (a holed cloud must not split an instance across
    superclusters, which are never merged)."""
    subcluster_size: float = 0.5
    """Subcluster side in d (replaces K: a side of s diameters cuts a crop's surface into about pi / s^2
    subclusters, so 0.5 is about 13 per instance)."""
    trusted_region: float = 1.1
    """A mask region up to this many d across is trusted to hold one instance (a region of two merged crops
    is about 1.4 d)."""
    agreement_power: float = 4.0
    """A larger region's same-label vote is scaled by ``(trusted_region d / D)^agreement_power`` (two merged
    crops then vote a third)."""
    max_span: float = 1.6
    """The subcluster centroids of one instance lie within this many crop lengths (d for round crops, more for
    elongated ones: :func:`cropnerf_ns.counting.size.length_factor`; two touching round crops span about 2 d)."""
    elongation_quantile: float = 0.25
    """The crop's elongation is this quantile of the sizing mask regions' elongations (major-axis length over
    equivalent diameter, :func:`cropnerf_ns.counting.evidence.region_elongation`): a low one, since merged
    neighbours read long (two touching discs 1.5) and foreshortened long crops read short; most regions of a
    cloud are single crops. Noisier masks read lower: their dilated and eroded boundaries and halves round a
    long silhouette (``benchmarks/results/counting_parameters.md``)."""
    round_excess: float = 0.15
    """A crop whose elongation exceeds a disc's (1) by at most this share is round: every span limit is then in
    d, as measured on round, lobed and pear-shaped crops; beyond it the limits grow with the crop's length
    (``elongation_power``). Stated as the excess over a disc, the one shape whose elongation is known (a share
    of the elongation itself puts the limit below what round crops read, and they are cut;
    ``benchmarks/results/counting_parameters.md``)."""
    elongation_power: float = 1.667
    """Crop length = d times ``(elongation / (1 + round_excess))^elongation_power`` (at least d), the unit of the
    span limits. A crop ``a`` times longer than wide is ``a^(2/3)`` diameters long; seen at an angle t to its
    axis its silhouette is ``sqrt(a^2 sin^2 t + cos^2 t)`` times longer than wide and reads the square root of
    that as its elongation ``e``. Randomly oriented, the lower quartile of ``e`` is seen at ``cos t = 0.75``, so
    ``e^4 = 0.44 a^2 + 0.56``, and the length grows as ``e`` to the power 1.56 to 1.73 for crops 2 to 3.5 times
    longer than wide (``e`` 1.25 to 1.4): 5/3. Long crops come apart without the length, and with the side-on
    relation (4/3) under masks that round their silhouettes (``benchmarks/results/counting_parameters.md``)."""
    split_span: float = 1.0
    """An instance whose subcluster centroids span more than this many crop lengths may be two crops (touching
    pairs span more than single crops, and a size too large still leaves a pair under ``max_span``): it is cut
    when it is also elongated (``max_elongation``). At ``max_span`` or above no instance is long enough: the
    cuts are off. The spans measured: ``benchmarks/results/counting_parameters.md``."""
    max_elongation: float = 1.7
    """... beyond this ratio of its centroids' two largest principal extents (sqrt of the variances): between
    what single crops (round or pear-shaped) and touching pairs read. Shape, unlike ``max_span``, does not move
    with a wrong size (:mod:`cropnerf_ns.counting.shape`; ``benchmarks/results/counting_parameters.md``)."""
    max_waist: float = 1.0
    """... and narrower at the cut than at the middle of its two halves by this ratio (mean distance of the
    centroids from the long axis, within ``waist_band``): two touching crops meet at a point, one crop is
    widest in its middle (``benchmarks/results/counting_parameters.md``)."""
    waist_band: float = 0.2
    """Half-width of the slices compared by ``max_waist``, as a share of the instance's length (> 0): wide enough
    to hold a few of its 10 to 30 centroids."""
    adjacency: float = 1.5
    """Communities are adjacent when subcluster centroids of both lie within this many subcluster sides."""
    min_disagreement: float = 0.005
    """Evidence against joining two adjacent communities, in full votes per pair of their subclusters (one view
    where both of a pair are wholly visible under different labels votes -1): below it the masks are taken to say
    nothing. With few masked views a crop's halves are rarely seen together and keep only the votes of the rim
    cells a neighbour's mask covers, far weaker than those between distinct neighbours
    (``benchmarks/results/counting_parameters.md``)."""
    min_support: float = 0.25
    """A community whose visible area lies on crop masks less than this share is not a crop (floaters, leaks)."""
    min_ownership: float = 0.5
    """An instance covers, in some view, at least this share of the crop seen under its mask region."""
    min_seen_area: float = 0.2
    """... and shows there at least this share of the area of an instance of diameter d."""
    min_instance_points: float = 0.1
    """An instance holding fewer points than this share of the median instance's is a floater or a shred, not
    a crop: it is dropped, before the size check reads the partition, whose lower extent quantiles it would pull
    down (a landing that then cuts crops). NeRF clouds hold such instances beside their crops (isolated points
    splat large footprints, so the masks alone keep them). A crop a third of the others' diameter (a tenth of
    their surface points) is not counted either (``benchmarks/results/counting_parameters.md``)."""

    # How sure the count is (cropnerf_ns.counting.confidence); none of these changes the count.
    bootstrap_samples: int = 20
    """Resamples of the masked views (with replacement) whose votes and merge steps are redone on the kept
    partition's evidence: an instance's confidence is the share of them it survives (steps of 1/20), the
    resampled counts' spread widens the interval. Each costs one partition's merge steps, no raster."""
    survival_jaccard: float = 0.67
    """An instance survives a resample when an instance of the resample holds at least this share of the union of
    their points (Jaccard index): an instance cut in halves (0.5), or joined to a neighbour half its size (0.67),
    does not; one of its 10 to 15 subclusters moving to a neighbour (0.9) does. At 0.5 an instance split in
    halves in one view of two, on two touching spheres, kept a confidence of 1 (tests/test_confidence.py)."""
    interval_width: float = 0.451
    """Half-width of the 90 % interval on the count, in its error scale
    (:func:`cropnerf_ns.counting.confidence.interval_scale`): the conformal quantile, rounded up, of
    ``|truth - count| / scale`` over the points-mode counts of our generator's dev split (``benchmarks/calibration.py``;
    ``benchmarks/results/calibration.md``)."""
    interval_relative: float = 0.08
    """The share of the count added to the error scale for the errors every resample shares (a size read too
    large or small, masks merged in every view), which the resamples cannot see: the share that gave the
    narrowest mean interval on that dev split (``benchmarks/results/calibration.md``)."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; use one of {', '.join(VARIANTS)}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("variant", "seed") or value is None:
                continue
            if not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value}")
            if f.name in _AT_LEAST_ONE:
                ok, rule = value >= 1, ">= 1"
            elif f.name in _NON_NEGATIVE:
                ok, rule = value >= 0, ">= 0"
            elif f.name in FRACTIONS:
                ok, rule = 0 <= value <= 1, "within 0-1"
            elif f.name in _SHRINKS:
                ok, rule = 0 < value < 1, "between 0 and 1 (exclusive)"
            else:
                ok, rule = value > 0, "> 0"
            if not ok:
                raise ValueError(f"{f.name} must be {rule}, got {value}")

    def to_dict(self) -> dict:
        """The parameters as a JSON-ready dict."""
        return asdict(self)


TUNABLE: tuple[str, ...] = tuple(
    f.name for f in fields(CountingConfig)
    if f.name not in ("variant", "seed", "num_subclusters", "instance_diameter", *CONFIDENCE_FIELDS)
)
"""The numeric parameters of ``cropnerf+`` that can move a count (the sensitivity sweep moves each of them)."""
