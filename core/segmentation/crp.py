"""Chinese restaurant process prior over partitions (van Hoof et al. 2014, Sec. III-C)."""

from __future__ import annotations

import numpy as np
from scipy.special import gammaln


def log_prior(labels: np.ndarray, alpha: float = 1.0) -> float:
    """log p(s | alpha) of a partition given as (N,) labels.

    p(s) = alpha^K Gamma(alpha) / Gamma(alpha + N) * prod_k Gamma(n_k).
    """
    if alpha <= 0:
        raise ValueError("alpha must be positive")
    _, sizes = np.unique(np.asarray(labels), return_counts=True)
    n = int(sizes.sum())
    return float(
        len(sizes) * np.log(alpha) + gammaln(sizes).sum() + gammaln(alpha) - gammaln(alpha + n)
    )


def sample_prior(n: int, alpha: float, rng: np.random.Generator) -> np.ndarray:
    """Draw (N,) canonical labels from the CRP by sequential seating."""
    labels = np.zeros(n, np.int64)
    sizes: list[int] = []
    for i in range(n):
        w = np.array(sizes + [alpha], dtype=float)
        k = int(rng.choice(len(w), p=w / w.sum()))
        if k == len(sizes):
            sizes.append(1)
        else:
            sizes[k] += 1
        labels[i] = k
    return labels
