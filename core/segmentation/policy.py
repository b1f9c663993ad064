"""Push selection: by mutual information (Sec. III-E) or at random."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.segmentation.gibbs import Posterior
from core.segmentation.mutual_information import mutual_information


@dataclass(frozen=True)
class RankedPush:
    part: int
    gain: float  # expected information gain, nats (NaN for the random policy)


def rank_pushes(
    posterior: Posterior,
    candidates: np.ndarray | list[int],
    rng: np.random.Generator,
    *,
    n_obs: int = 100,
    n_seg: int = 100,
) -> list[RankedPush]:
    """Candidates sorted by expected information gain, best first (ties: lower part id)."""
    cand = np.asarray(candidates, dtype=np.int64)
    gains = mutual_information(posterior, cand, rng, n_obs=n_obs, n_seg=n_seg)
    order = np.lexsort((cand, -gains))
    return [RankedPush(int(cand[i]), float(gains[i])) for i in order]


def random_push(candidates: np.ndarray | list[int], rng: np.random.Generator) -> int:
    """A part chosen uniformly among the candidates."""
    cand = np.asarray(candidates, dtype=np.int64)
    if len(cand) == 0:
        raise ValueError("no part can be pushed")
    return int(rng.choice(cand))
