"""Counting crop instances in point clouds with multi-view 2D instance masks (no nerfstudio, no torch).

Entry point: :func:`count_instances`; ``ns-cropcount`` (:mod:`cropnerf_ns.cli.cropcount`) runs it on a scene folder.
"""

from cropnerf_ns.counting.config import PAPER_VARIANTS, TUNABLE, VARIANTS, CountingConfig, Variant
from cropnerf_ns.counting.pipeline import (
    CountingError,
    CountingResult,
    InstanceStats,
    MaskSource,
    check_points,
    count_instances,
)

__all__ = [
    "PAPER_VARIANTS",
    "TUNABLE",
    "VARIANTS",
    "CountingConfig",
    "CountingError",
    "CountingResult",
    "InstanceStats",
    "MaskSource",
    "Variant",
    "check_points",
    "count_instances",
]
