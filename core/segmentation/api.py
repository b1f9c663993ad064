"""One call from an interaction log to a segmentation: what `nudge segment`, the benchmarks and
the server share."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.segmentation import baselines
from core.segmentation.gibbs import GibbsConfig, Posterior, VisualPrior, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.partitions import majority_components
from core.segmentation.policy import rank_pushes
from core.segmentation.quality import fowlkes_mallows

Method = Literal["gibbs", "pairwise", "rigid"]
METHODS: tuple[str, ...] = ("gibbs", "pairwise", "rigid")


@dataclass(frozen=True, eq=False)
class Segmentation:
    """The result of segmenting a log.

    Attributes:
        coassignment: (N, N) probability that parts i and j are one object (0/1 for baselines).
        consensus: (N,) labels, the connected components of the majority pairs.
        mutual_information: (N,) expected information gain of pushing each part, nats (NaN for
            parts not born yet); None for the baselines or when not asked for.
        fowlkes_mallows: Eq. (4) against the log's ground truth over labelled, born parts;
            None without ground truth.
        posterior: the samples (gibbs only).
    """

    coassignment: np.ndarray
    consensus: np.ndarray
    mutual_information: np.ndarray | None
    fowlkes_mallows: float | None
    posterior: Posterior | None = None


def quality(log: InteractionLog, pair_prob: np.ndarray) -> float | None:
    """Fowlkes-Mallows of `pair_prob` against the log's labels, over the parts born by its end."""
    if log.ground_truth is None:
        return None
    return fowlkes_mallows(pair_prob, log.ground_truth, mask=log.born_by(log.n_steps))


def segment(
    log: InteractionLog,
    method: str = "gibbs",
    *,
    rng: np.random.Generator,
    config: GibbsConfig | None = None,
    visual: VisualPrior | None = None,
    with_mutual_information: bool = True,
    n_obs: int = 100,
    n_seg: int = 100,
) -> Segmentation:
    """Segment `log` with `method`; gibbs also ranks every born part by mutual information."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: use one of {', '.join(METHODS)}")
    if method != "gibbs":
        if visual is not None:
            raise ValueError(f"the visual likelihood needs the gibbs method, not {method}")
        co = baselines.pairwise(log) if method == "pairwise" else baselines.rigid(log)
        return Segmentation(co, majority_components(co), None, quality(log, co))
    post = sample_posterior(log, config or GibbsConfig(), rng, visual=visual)
    co = post.coassignment()
    mi = None
    if with_mutual_information:
        mi = np.full(log.n_parts, np.nan)
        born = np.flatnonzero(post.active)
        # the dashboard's ranking (expected-observable rule included), scattered per part
        for r in rank_pushes(post, log, born, rng, n_obs=n_obs, n_seg=n_seg):
            mi[r.part] = r.gain
    return Segmentation(co, post.consensus(), mi, quality(log, co), post)
