"""Relabelling of label arrays (instances, communities, clusters)."""

from __future__ import annotations

import numpy as np


def relabel(labels: np.ndarray, first_seen: bool = True) -> np.ndarray:
    """Labels renumbered 0..n-1 without gaps, -1 (dropped) kept: in order of each label's first element, or
    (``first_seen=False``) in the order of the old labels."""
    labels = np.asarray(labels)
    out = np.full(len(labels), -1, dtype=np.int64)
    valid = labels >= 0
    if not valid.any():
        return out
    uniq, first, inverse = np.unique(labels[valid], return_index=True, return_inverse=True)
    if not first_seen:
        out[valid] = inverse.reshape(-1)
        return out
    rank = np.empty(len(uniq), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(uniq))
    out[valid] = rank[inverse.reshape(-1)]
    return out
