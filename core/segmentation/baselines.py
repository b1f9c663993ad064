"""The baselines of van Hoof et al. (2014), Sec. IV-B, as DESIGN.md defines them.

Both return an (N, N) 0/1 co-assignment matrix (1 on the diagonal). Steps where either part is
unseen (-1, or not yet born) do not count.
"""

from __future__ import annotations

import numpy as np

from core.segmentation.interaction_log import InteractionLog


def _evidence(log: InteractionLog) -> tuple[np.ndarray, np.ndarray]:
    """(N, N) counts of steps with both parts seen moving, and with one seen moving while the
    other was seen still (symmetric)."""
    moved = (log.observed == 1).astype(np.int64)
    still = (log.observed == 0).astype(np.int64)
    together = moved.T @ moved
    apart = moved.T @ still
    return together, apart + apart.T


def pairwise(log: InteractionLog) -> np.ndarray:
    """Together iff co-movement was seen more often than separate movement (no data: apart)."""
    together, apart = _evidence(log)
    out = (together > apart).astype(float)
    np.fill_diagonal(out, 1.0)
    return out


def rigid(log: InteractionLog) -> np.ndarray:
    """Apart iff at some step one was seen moving and the other still (no data: together)."""
    _, apart = _evidence(log)
    out = (apart == 0).astype(float)
    np.fill_diagonal(out, 1.0)
    return out
