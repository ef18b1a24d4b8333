"""Merging subclusters: signed affinity and the partitions of a signed graph.

Nodes are the subclusters of one supercluster; the affinity matrix is
symmetric with a zero diagonal. Every partition function returns community
labels ``0..m-1`` (ordered by each community's first node).
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from cropnerf_ns.counting.labels import relabel


def signed_affinity(weight: np.ndarray, label: np.ndarray, agreement: np.ndarray | None = None) -> np.ndarray:
    """``a_ii' = sum_j w_ij w_i'j (+g_ij if lambda_ij == lambda_i'j else -1)``, (n, n), zero diagonal.

    ``weight`` and ``label`` are (views, n); a view where a node has label 0
    (no mask label) or zero weight adds nothing to that node's edges.
    ``agreement`` (views, n, in [0, 1]; the paper: 1) scales a same-label vote:
    it is the trust in the mask region under ``lambda_ij`` being one instance
    (equal for both nodes, as they share the region).
    """
    weight = np.where(label > 0, weight, 0.0)
    gain = np.ones_like(weight) if agreement is None else np.asarray(agreement, dtype=np.float64)
    views, n = weight.shape
    span = int(label.max(initial=0)) + 1
    rows, cols = np.nonzero(weight.T)
    values = weight.T[rows, cols] * np.sqrt(1.0 + gain.T[rows, cols])
    onehot = sparse.csr_matrix((values, (rows, cols * span + label.T[rows, cols])), shape=(n, views * span))
    same = (onehot @ onehot.T).toarray()
    affinity = same - weight.T @ weight
    np.fill_diagonal(affinity, 0.0)
    return affinity


def positive_components(affinity: np.ndarray) -> np.ndarray:
    """Merge every pair with affinity > 0, transitively (connected components of the positive edges)."""
    _, labels = connected_components(sparse.csr_matrix(affinity > 0), directed=False)
    return relabel(labels)


def signed_label_propagation(affinity: np.ndarray, seed: int = 0, max_sweeps: int = 1000) -> np.ndarray:
    """Label propagation (Raghavan et al. 2007) on a signed graph, where a node may stay alone.

    Nodes are visited in a seeded random order each sweep. A node takes the
    label whose members' summed affinity to it is largest, or a label of its own
    when every option is <= 0, and moves only when that strictly beats its
    current label (ties keep it). Each move strictly increases the total
    within-community affinity, so the sweeps terminate; ``max_sweeps`` is a
    safeguard only.
    """
    n = len(affinity)
    labels = np.arange(n)
    rng = np.random.default_rng(seed)
    for _ in range(max_sweeps):
        changed = False
        for i in rng.permutation(n):
            scores = np.bincount(labels, weights=affinity[i], minlength=n)
            current = labels[i]
            alone = np.count_nonzero(labels == current) == 1
            current_score = 0.0 if alone else scores[current]
            scores[current] = -np.inf
            best = int(np.argmax(scores))
            if scores[best] > max(current_score, 0.0):
                labels[i] = best
                changed = True
            elif not alone and current_score < 0.0:
                used = np.zeros(n + 1, dtype=bool)
                used[labels] = True
                labels[i] = int(np.argmin(used))
                changed = True
        if not changed:
            break
    return relabel(labels)


def greedy_additive_contraction(
    affinity: np.ndarray, distances: np.ndarray | None = None, max_span: float = np.inf
) -> np.ndarray:
    """Greedy additive edge contraction (Keuper et al. 2015) for correlation clustering.

    Repeatedly contracts the edge of largest positive weight, summing the
    weights of parallel edges, until no positive edge remains. Ties go to the
    pair with the smaller node indices. With ``distances`` (n, n) between the
    nodes, a contraction that would put two nodes farther apart than ``max_span`` is refused.
    """
    n = len(affinity)
    # span[a, b]: the largest distance between a member of a and one of b (kept for the current nodes)
    span = None if distances is None else np.array(distances, dtype=np.float64)
    upper = np.triu(affinity, 1)
    weight = upper + upper.T  # each pair's weight as the upper triangle holds it
    edge = weight != 0  # pairs with an edge (a contraction keeps an edge whose weights sum to 0)
    rows, cols = np.nonzero(upper > 0)
    heap = list(zip((-upper[rows, cols]).tolist(), rows.tolist(), cols.tolist()))
    heapq.heapify(heap)
    members = [[i] for i in range(n)]
    parent = list(range(n))
    while heap:
        neg, i, j = heapq.heappop(heap)
        if not edge[i, j] or weight[i, j] != -neg:  # a contracted node keeps no edge
            continue
        if span is not None and span[i, j] > max_span:
            continue
        if edge[i].sum() < edge[j].sum():  # the node of more edges survives
            i, j = j, i
        parent[j] = i
        members[i] += members[j]
        if span is not None:
            np.maximum(span[i], span[j], out=span[i])
            span[:, i] = span[i]
        others = np.flatnonzero(edge[j])
        others = others[others != i]
        weight[i, others] += weight[j, others]
        edge[i, others] = True
        edge[i, j] = False
        weight[:, i] = weight[i]
        edge[:, i] = edge[i]
        edge[j] = edge[:, j] = False
        for k in others[weight[i, others] > 0].tolist():
            heapq.heappush(heap, (-float(weight[i, k]), min(i, k), max(i, k)))
    roots = np.empty(n, dtype=np.int64)
    for root, group in enumerate(members):
        if parent[root] == root:
            roots[group] = root
    return relabel(roots)


def partition_objective(affinity: np.ndarray, labels: np.ndarray) -> float:
    """Total affinity within communities (each pair once): what correlation clustering maximises."""
    same = labels[:, None] == labels[None, :]
    return float(np.sum(np.triu(affinity * same, 1)))
