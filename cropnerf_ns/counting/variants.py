"""The counting variants as strategies: how each weighs a view's votes, how it partitions the signed graph, and
whether it reads the crop size from the data.

The paper's ablation table (``baseline`` ... ``full``) differs only in the vote weights and the partition;
``cropnerf+`` also sizes its subclusters and span limits from the masks (:mod:`cropnerf_ns.counting.size`) and
refines the partition (:mod:`cropnerf_ns.counting.refine`, :mod:`cropnerf_ns.counting.shape`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from cropnerf_ns.counting.config import CountingConfig
from cropnerf_ns.counting.evidence import Evidence
from cropnerf_ns.counting.merge import greedy_additive_contraction, positive_components, signed_label_propagation

Votes = Callable[[Evidence, np.ndarray, "float | None", CountingConfig], "tuple[np.ndarray, np.ndarray | None]"]
"""``(evidence, members, diameter, config) -> (weight, agreement)``: each view's weight on each subcluster of
``members`` (views, m), and the factor of a same-label vote (views, m; None: 1, the paper)."""
Partition = Callable[[np.ndarray, "np.ndarray | None", "float | None", CountingConfig], np.ndarray]
"""``(affinity, distances, span, config) -> community`` of one supercluster's subclusters (0..m-1); distances
between their centroids and the span limit (scene units) where the variant uses them."""


@dataclass(frozen=True)
class Strategy:
    """What one counting variant does where the variants differ."""

    votes: Votes
    """The vote weights of a view on a supercluster's subclusters."""
    partition: Partition
    """The partition of a supercluster's signed graph."""
    sized: bool
    """Whether the crop size is read from the data: subclusters, span limits and the sliver drop follow it, the
    size is checked against the instances found, and fragments, long pairs and unowned pieces are resolved."""


def _labelled(evidence: Evidence, members: np.ndarray, diameter: float | None, config: CountingConfig):
    """The paper's baseline: every labelled view votes with weight 1."""
    return (evidence.label[:, members] > 0).astype(np.float64), None


def _visibility(evidence: Evidence, members: np.ndarray, diameter: float | None, config: CountingConfig):
    """Weight ``v``: the share of a subcluster's area that is visible in the view."""
    return evidence.visibility[:, members], None


def _consistency(evidence: Evidence, members: np.ndarray, diameter: float | None, config: CountingConfig):
    """Weight ``c``: the share of a subcluster's visible area under its majority label."""
    return evidence.consistency[:, members], None


def _reliability(evidence: Evidence, members: np.ndarray, diameter: float | None, config: CountingConfig):
    """Weight ``r = v c`` (the paper's full method)."""
    return evidence.reliability[:, members], None


def _majority_reliability(evidence: Evidence, members: np.ndarray, diameter: float | None, config: CountingConfig):
    """Weight ``r`` only where the label holds a majority of the visible area; a same-label vote counts
    ``(trusted_region d / D)^agreement_power`` when the mask region (``D`` across) is larger than one crop."""
    majority = evidence.consistency[:, members] > 0.5
    weight = np.where(majority, evidence.reliability[:, members], 0.0)
    region = evidence.region_diameter[:, members].astype(np.float64)
    trusted = np.divide(config.trusted_region * diameter, region, out=np.ones_like(region), where=region > 0)
    return weight, np.minimum(trusted, 1.0) ** config.agreement_power


def _components(affinity: np.ndarray, dist: np.ndarray | None, span: float | None, config: CountingConfig):
    """Every pair of positive affinity joined, transitively."""
    return positive_components(affinity)


def _label_propagation(affinity: np.ndarray, dist: np.ndarray | None, span: float | None, config: CountingConfig):
    """The paper's signed label propagation (seeded)."""
    return signed_label_propagation(affinity, seed=config.seed)


def _contraction(affinity: np.ndarray, dist: np.ndarray | None, span: float | None, config: CountingConfig):
    """Greedy additive edge contraction, never joining subclusters more than ``span`` apart."""
    return greedy_additive_contraction(affinity, dist, span)


STRATEGIES: dict[str, Strategy] = {
    "baseline": Strategy(_labelled, _components, sized=False),
    "visibility": Strategy(_visibility, _components, sized=False),
    "consistency": Strategy(_consistency, _components, sized=False),
    "both": Strategy(_reliability, _components, sized=False),
    "full": Strategy(_reliability, _label_propagation, sized=False),
    "cropnerf+": Strategy(_majority_reliability, _contraction, sized=True),
}
"""Each variant of :data:`cropnerf_ns.counting.config.VARIANTS`."""
