"""Parameters of the counting module, in scale-free units.

Every length is either in nerfstudio's normalised frame (poses centred and
scaled to the unit cube, see :mod:`cropnerf_ns.data.normalisation`), in
multiples of the crop cloud's point spacing, or a fraction of the instance
diameter estimated from the masks; so the same values serve a cotton plant
at 1 m and an apple tree at 3 m.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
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
PAPER_VARIANTS: tuple[str, ...] = VARIANTS[:-1]
"""The variants of the paper's ablation table; they use ``num_subclusters`` (K)."""


@dataclass(frozen=True)
class CountingConfig:
    """Counting parameters (lengths scale-free: normalised units, point spacings or instance diameters)."""

    variant: Variant = "cropnerf+"
    """Merge method; ``full`` is the paper as published, ``cropnerf+`` the default."""
    dbscan_eps: float = 0.02
    """DBSCAN neighbourhood radius for superclusters, normalised units (paper: 0.02)."""
    dbscan_min_points: int = 30
    """DBSCAN core-point threshold (paper: 30); points of no cluster are outliers."""
    num_subclusters: int = 10
    """K: k-means subclusters per supercluster for the paper variants (paper: 10)."""
    subcluster_size: float = 0.5
    """cropnerf+: subcluster side as a fraction of the estimated instance diameter (replaces K: a side of s
    diameters cuts a crop's surface into about pi / s^2 subclusters, so 0.5 is about 13 per instance)."""
    raster_cell: float = 1.5
    """Raster cell side in crop point spacings at the view's median crop depth (at least 1 pixel and 1/640 of
    the image width)."""
    footprint: float = 1.25
    """Radius of each point's disk in the raster, in point spacings (fills the holes between points)."""
    depth_tolerance: float = 2.0
    """A crop point is visible when no environment surface is nearer by more than this many spacings."""
    boundary_px: float = 3.0
    """Mask boundary error tolerated when sizing mask regions, in pixels: visible crop within this distance of a
    region counts to it (real segmenters erode or dilate boundaries by 1 to 3 pixels at any footprint)."""
    seed: int = 0
    """Seed of k-means and of the label-propagation order."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; use one of {', '.join(VARIANTS)}")
        positive = {
            "dbscan_eps": self.dbscan_eps,
            "subcluster_size": self.subcluster_size,
            "raster_cell": self.raster_cell,
            "footprint": self.footprint,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        for name in ("depth_tolerance", "boundary_px"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.dbscan_min_points < 1 or self.num_subclusters < 1:
            raise ValueError("dbscan_min_points and num_subclusters must be >= 1")

    def to_dict(self) -> dict:
        """The parameters as a JSON-ready dict."""
        return asdict(self)
