"""Push selection: by mutual information (Sec. III-E) or at random, and when to stop."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.segmentation.gibbs import Posterior
from core.segmentation.interaction_log import UNSEEN, InteractionLog
from core.segmentation.mutual_information import Estimator, estimate_mutual_information

#: standard errors added to a gain before it is compared with a stopping threshold
STOP_Z = 2.0


@dataclass(frozen=True)
class RankedPush:
    part: int
    gain: float  # expected information gain, nats (NaN for the random policy)
    se: float = 0.0  # its Monte Carlo standard error, nats


def rank_pushes(
    posterior: Posterior,
    log: InteractionLog,
    candidates: np.ndarray | list[int],
    rng: np.random.Generator,
    *,
    n_obs: int = 100,
    n_seg: int = 100,
    estimator: Estimator = "rao-blackwell",
    found: np.ndarray | None = None,
) -> list[RankedPush]:
    """The one ranking of pushes (the dashboard, `nudge segment` and every benchmark): the
    candidates sorted by the mutual information between their push's outcome and the
    segmentation (Sec. III-E, Eq. 3), best first; ties go to the lower part id. Each entry
    carries the gain's standard error. The outcome counts only the parts the next
    observation is expected to see (`expected_observable` of `log`, the log `posterior` was
    sampled from, and `found`, the parts the latest observation found, where the caller
    knows it). A NaN gain is ranked last, as no gain."""
    cand = np.asarray(candidates, dtype=np.int64)
    if len(cand) == 0:
        return []
    est = estimate_mutual_information(posterior, cand, rng, n_obs=n_obs, n_seg=n_seg,
                                      observable=expected_observable(log, found), estimator=estimator)
    gains, ses = np.asarray(est.gain, float), np.asarray(est.se, float)
    key = np.where(np.isfinite(gains), gains, -np.inf)
    order = np.lexsort((cand, -key))
    return [RankedPush(int(cand[i]), float(gains[i]) if np.isfinite(gains[i]) else 0.0,
                       float(ses[i]) if np.isfinite(gains[i]) else 0.0)
            for i in order]


@dataclass(frozen=True)
class StopDecision:
    """Whether to stop pushing, and the evidence.

    Attributes:
        done: no push is expected to gain more than the threshold.
        part: the best-ranked push (None when there is no candidate).
        gain, se: its gain and standard error in nats (0 without a candidate).
        bound: the largest gain + z * se over the candidates, nats (what was compared).
        threshold: the threshold in nats.
    """

    done: bool
    part: int | None
    gain: float
    se: float
    bound: float
    threshold: float


def stop_decision(ranked: Sequence[RankedPush], threshold: float, *, z: float = STOP_Z
                  ) -> StopDecision:
    """Decide to stop when no push is expected to gain more than `threshold` nats.

    Each candidate's gain is compared by its upper bound gain + z * se (z = 2 by default), not
    the gain alone: with 200 samples the estimate of a small gain is noisy, and stopping on a
    low draw would end exploration that still pays; the bound stops only when every push is
    below the threshold with about 97.5% confidence each (as far as the Monte Carlo error
    goes). `ranked` is `rank_pushes`' output (best first); with no candidate there is nothing
    to push, which is "done" too. ValueError for a negative or non-finite threshold or z.
    """
    if not (np.isfinite(threshold) and threshold >= 0):
        raise ValueError("the stopping threshold must be a finite number of nats >= 0")
    if not (np.isfinite(z) and z >= 0):
        raise ValueError("z must be a finite number >= 0")
    if not ranked:
        return StopDecision(True, None, 0.0, 0.0, 0.0, float(threshold))
    bound = max(r.gain + z * r.se for r in ranked)
    best = ranked[0]
    return StopDecision(bool(bound <= threshold), best.part, best.gain, best.se, float(bound),
                        float(threshold))


def should_stop(ranked: Sequence[RankedPush], threshold: float, *, z: float = STOP_Z) -> bool:
    """True when no push in `ranked` is expected to gain more than `threshold` nats, judged by
    gain + z * se (`stop_decision`)."""
    return stop_decision(ranked, threshold, z=z).done


def expected_observable(log: InteractionLog, found: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: the parts the next observation is expected to see: those seen at the last
    step, and those born since it. A part the tracker lost is not counted on to report a
    push's outcome.

    `found` ((N,) bool, or shorter: parts past its end count as not found), when given: the
    parts the latest observation found (the episode's `PartsView.found`); a part it did not
    find is not counted either. After a push that changes nothing (the parts seen then are
    parts found); after a rescan it does: a rescan logs no row, so the log's last row is the
    push before it, and a part the rescan did not find (one whose object the operator moved
    away) would otherwise count as seen."""
    born = log.born_by(log.n_steps)
    out = born if log.n_steps == 0 else born & ((log.observed[-1] != UNSEEN)
                                                 | (log.born >= log.n_steps))
    if found is not None:
        given = np.asarray(found, bool).reshape(-1)[: log.n_parts]
        f = np.zeros(log.n_parts, bool)
        f[: len(given)] = given
        out = out & f
    return out


def random_push(candidates: np.ndarray | list[int], rng: np.random.Generator) -> int:
    """A part chosen uniformly among the candidates."""
    cand = np.asarray(candidates, dtype=np.int64)
    if len(cand) == 0:
        raise ValueError("no part can be pushed")
    return int(rng.choice(cand))
