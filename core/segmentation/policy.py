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
    candidates: np.ndarray | list[int],
    rng: np.random.Generator,
    *,
    n_obs: int = 100,
    n_seg: int = 100,
    observable: np.ndarray | None = None,
) -> list[RankedPush]:
    """Candidates sorted by expected information gain, best first (ties: lower part id).
    `observable`: the parts the next observation is expected to see (`expected_observable`)."""
    cand = np.asarray(candidates, dtype=np.int64)
    gains = mutual_information(posterior, cand, rng, n_obs=n_obs, n_seg=n_seg,
                               observable=observable)
    order = np.lexsort((cand, -gains))
    return [RankedPush(int(cand[i]), float(gains[i])) for i in order]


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
