"""Partitions of parts into objects: canonical labels, co-assignment, consensus, enumeration."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components


def canonical(labels: np.ndarray) -> np.ndarray:
    """Relabel so that objects are numbered 0, 1, ... in order of their first part.

    Works on (N,) or row-wise on (S, N) integer arrays; relabelling-invariant.
    """
    labels = np.asarray(labels)
    if labels.ndim == 1:
        _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
        order = np.argsort(np.argsort(first))
        return order[inverse].astype(np.int64)
    return np.stack([canonical(row) for row in labels]) if len(labels) else labels.astype(np.int64)


def coassignment(labels: np.ndarray) -> np.ndarray:
    """(N, N) fraction of samples (rows of `labels`, (S, N)) that put i and j in one object."""
    labels = np.atleast_2d(np.asarray(labels))
    uniq, counts = np.unique(labels, axis=0, return_counts=True)
    n = labels.shape[1]
    out = np.zeros((n, n))
    for row, c in zip(uniq, counts, strict=True):
        out += c * (row[:, None] == row[None, :])
    return out / counts.sum()


def majority_components(pair_prob: np.ndarray) -> np.ndarray:
    """The consensus: connected components of the pairs with probability > 1/2, (N,) labels."""
    adjacency = csr_matrix(np.asarray(pair_prob) > 0.5)
    _, labels = connected_components(adjacency, directed=False)
    return canonical(labels)


def pair_uncertainty(pair_prob: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
    """(N,) per-part uncertainty in [0, 1]: mean binary entropy (bits) of its pair probabilities
    with the other active parts. 0 when every pair is certain either way."""
    p = np.clip(np.asarray(pair_prob, dtype=float), 1e-12, 1 - 1e-12)
    h = -(p * np.log2(p) + (1 - p) * np.log2(1 - p))
    n = p.shape[0]
    mask = np.ones((n, n), bool) if active is None else np.outer(active, active)
    np.fill_diagonal(mask, False)
    denom = np.maximum(mask.sum(axis=1), 1)
    out = (h * mask).sum(axis=1) / denom
    if active is not None:
        out[~np.asarray(active)] = 0.0
    return out


def enumerate_partitions(n: int) -> Iterator[np.ndarray]:
    """Every partition of n items as a canonical label vector (restricted growth string)."""
    if n == 0:
        yield np.zeros(0, np.int64)
        return
    labels = np.zeros(n, np.int64)

    def rec(i: int, k: int) -> Iterator[np.ndarray]:
        if i == n:
            yield labels.copy()
            return
        for v in range(k + 1):
            labels[i] = v
            yield from rec(i + 1, max(k, v + 1))

    labels[0] = 0
    yield from rec(1, 1)
