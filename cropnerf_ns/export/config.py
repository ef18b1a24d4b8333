"""How the clouds are sampled from a trained model (:class:`ExportConfig`), apart from the exporter.

Kept free of torch and nerfstudio, like the counting module: ``ns-cropcount``
parses these options in points mode too, where no model is loaded, and
importing torch and nerfstudio there would take over half of its start-up. The
exporter, :class:`cropnerf_ns.export.clouds.CloudExporter`, is imported by
:meth:`ExportConfig.setup`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from cropnerf_ns.export.clouds import CloudExporter


@dataclass
class ExportConfig:
    """How the clouds are sampled from a trained model; counts are point budgets, the rest is scale-free."""

    num_rays: int = 100_000
    """Rays rendered into the plant box, all training views together (the environment cloud's budget)."""
    survey_rays: int = 20_000
    """Rays of the sparse survey that finds the plant."""
    crop_source: Literal["masks", "surface", "volume"] = "masks"
    """Crop cloud: surface points voted crop by the masked views that see them, crop-probability-filtered
    surface points, or density-filtered semantic sampling of the box."""
    crop_threshold: float = 0.5
    """Crop probability a point needs to belong to the crop cloud (per unit of the ray's opacity)."""
    min_opacity: float = 0.5
    """Opacity a ray (or a volume cell) needs to count as a surface."""
    box_quantile: float = 0.01
    """The plant box spans these quantiles of the survey's crop points (ignores stray crop pixels)."""
    box_margin: float = 0.25
    """The box grows by this fraction of its largest side on every side (leaves around the crops)."""
    volume_points: int = 2_000_000
    """Grid positions sampled in the crop box for ``crop_source="volume"``."""
    outlier_neighbours: int = 20
    """Neighbours of open3d's statistical outlier removal."""
    outlier_std_ratio: float = 3.0
    """Points farther than this many standard deviations of the mean neighbour distance are dropped."""
    vote_min_views: int = 2
    """``crop_source="masks"``: masked views that must see a point for their vote to replace the crop field's
    probability (one view cannot tell a crop from the leaf in front of it)."""
    vote_support: float = 2.0
    """``crop_source="masks"``: a point fewer than ``vote_min_views`` masked views see is crop by the crop field only
    within this many point spacings of a point the votes call crop (the field, learnt from the masked views,
    takes leaves for crops where none looks; votes alone leave the crops' unseen sides out;
    ``benchmarks/results/sparse_masks_export.md``)."""
    vote_footprint: float = 1.25
    """Radius of each point's disk in the vote's z-buffers, in point spacings (fills the holes between points)."""
    vote_depth_tolerance: float = 2.0
    """A point is seen when no surface is nearer by more than this many point spacings (surface thickness)."""
    vote_footprint_cap: float = 8.0
    """Largest spacing of a point, in typical spacings, measured from the points around it (a sparse leaf still
    hides what is behind it, a floater does not blot out a crop)."""
    vote_max_footprint_px: int = 12
    """Largest radius of a point's disk in the vote's z-buffers, in pixels (a point near the camera is clipped)."""
    chunk: int = 8192
    """Rays (or field positions) evaluated at once."""
    seed: int = 0
    """Seed of the ray draw and the volume jitter."""

    def __post_init__(self) -> None:
        if min(self.num_rays, self.survey_rays, self.volume_points, self.chunk, self.vote_min_views) < 1:
            raise ValueError("num_rays, survey_rays, volume_points, vote_min_views and chunk must be >= 1")
        if self.vote_footprint <= 0 or self.vote_depth_tolerance < 0 or self.vote_support < 0:
            raise ValueError("vote_footprint must be > 0, vote_depth_tolerance and vote_support >= 0")
        if not (self.vote_footprint_cap >= 1 and self.vote_max_footprint_px >= 1):  # NaN fails too
            raise ValueError("vote_footprint_cap and vote_max_footprint_px must be >= 1")
        for name in ("crop_threshold", "min_opacity"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {getattr(self, name)}")
        if not 0.0 <= self.box_quantile < 0.5 or self.box_margin < 0:
            raise ValueError("box_quantile must be in [0, 0.5) and box_margin >= 0")

    def setup(self) -> CloudExporter:
        """The exporter of this config (nerfstudio's ``InstantiateConfig.setup``; imported only here)."""
        from cropnerf_ns.export.clouds import CloudExporter

        return CloudExporter(self)

