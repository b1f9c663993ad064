"""Segmentation quality: the Fowlkes-Mallows correspondence of van Hoof et al. (2014) Eq. (4)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def fowlkes_mallows(
    pair_prob: np.ndarray,
    ground_truth: Sequence[object | None],
    mask: np.ndarray | None = None,
) -> float:
    """B = |P & Q| / sqrt(|P| |Q|) over the parts that are labelled (and in `mask`).

    P: pairs the model puts together (pair probability > 1/2: the paper's majority rule);
    Q: pairs with one ground-truth label. 0 when either side has no pair (as scikit-learn).
    """
    pair_prob = np.asarray(pair_prob)
    n = pair_prob.shape[0]
    if len(ground_truth) != n:
        raise ValueError(f"ground truth has {len(ground_truth)} labels for {n} parts")
    keep = np.array([g is not None for g in ground_truth])
    if mask is not None:
        keep &= np.asarray(mask, bool)
    idx = np.flatnonzero(keep)
    gt = [ground_truth[i] for i in idx]
    q = np.array([[a == b for b in gt] for a in gt], dtype=bool).reshape(len(idx), len(idx))
    p = pair_prob[np.ix_(idx, idx)] > 0.5
    upper = np.triu(np.ones_like(q), k=1)
    q, p = q & upper, p & upper
    n_p, n_q = int(p.sum()), int(q.sum())
    if n_p == 0 or n_q == 0:
        return 0.0
    return float((p & q).sum() / np.sqrt(n_p * n_q))
