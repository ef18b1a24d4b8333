"""Scoring a count against ground truth: centroid precision, recall and F1 (numpy and scipy only).

Predicted instance centroids are matched one-to-one to true crop centres by
the Hungarian algorithm on their distances (scipy's
``linear_sum_assignment``); a pair counts as a match when the centroid lies
within one radius of its true centre.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def centroid_scores(predicted: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> tuple[float, float, float]:
    """``(precision, recall, f1)`` of ``predicted`` (N, 3) centroids against ``centres`` (M, 3) with ``radii`` (M,)."""
    predicted = np.asarray(predicted, dtype=np.float64).reshape(-1, 3)
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    if len(predicted) == 0 or len(centres) == 0:
        return 0.0, 0.0, 0.0
    dist = np.linalg.norm(predicted[:, None] - centres[None], axis=2)
    rows, cols = linear_sum_assignment(dist)
    matched = int(np.count_nonzero(dist[rows, cols] <= np.asarray(radii, dtype=np.float64)[cols]))
    if matched == 0:
        return 0.0, 0.0, 0.0
    precision, recall = matched / len(predicted), matched / len(centres)
    return precision, recall, 2 * precision * recall / (precision + recall)
