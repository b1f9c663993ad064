"""Push selection: by mutual information (Sec. III-E) or at random."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.segmentation.gibbs import Posterior
from core.segmentation.interaction_log import UNSEEN, InteractionLog
from core.segmentation.mutual_information import mutual_information


@dataclass(frozen=True)
class RankedPush:
    part: int
    gain: float  # expected information gain, nats (NaN for the random policy)


def rank_pushes(
    posterior: Posterior,
    log: InteractionLog,
    candidates: np.ndarray | list[int],
    rng: np.random.Generator,
    *,
    n_obs: int = 100,
    n_seg: int = 100,
) -> list[RankedPush]:
    """The one ranking of pushes (the dashboard, `nudge segment` and every benchmark): the
    candidates sorted by the mutual information between their push's outcome and the
    segmentation (Sec. III-E, Eq. 3), best first; ties go to the lower part id. The outcome
    counts only the parts the next observation is expected to see (`expected_observable`
    of `log`, the log `posterior` was sampled from). A NaN gain is ranked last, as no gain."""
    cand = np.asarray(candidates, dtype=np.int64)
    if len(cand) == 0:
        return []
    gains = np.asarray(mutual_information(posterior, cand, rng, n_obs=n_obs, n_seg=n_seg,
                                          observable=expected_observable(log)), float)
    key = np.where(np.isfinite(gains), gains, -np.inf)
    order = np.lexsort((cand, -key))
    return [RankedPush(int(cand[i]), float(gains[i]) if np.isfinite(gains[i]) else 0.0)
            for i in order]


def expected_observable(log: InteractionLog) -> np.ndarray:
    """(N,) bool: the parts the next observation is expected to see: those seen at the last
    step, and those born since it. A part the tracker lost (after an operator move, say)
    is not counted on to report a push's outcome."""
    born = log.born_by(log.n_steps)
    if log.n_steps == 0:
        return born
    return born & ((log.observed[-1] != UNSEEN) | (log.born >= log.n_steps))


def random_push(candidates: np.ndarray | list[int], rng: np.random.Generator) -> int:
    """A part chosen uniformly among the candidates."""
    cand = np.asarray(candidates, dtype=np.int64)
    if len(cand) == 0:
        raise ValueError("no part can be pushed")
    return int(rng.choice(cand))
