"""The belief behind a segmentation session: posterior samples, the candidate pushes ranked by
information gain, and quality per log prefix. The dashboard (in its compute worker) and the
benchmarks that compare with it (`nudge bench pipeline --policy mi`) call these same
functions with the same seed streams, so a session and a benchmark run on the same log
rank the same pushes. Blocking; the sampler's and MI's compiled loops are `nogil`.

Randomness: one root seed per session; the stream for the posterior after t actions is
`SeedSequence(seed, spawn_key=(0, t))` and for mutual information `(1, t)`, so the posterior
of a prefix (what `/quality` reports) is the same whenever and wherever it is recomputed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from core.segmentation.gibbs import GibbsConfig, ShapePrior, VisualPrior, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.policy import rank_pushes

STREAM_POSTERIOR, STREAM_MI = 0, 1
#: samples kept for the 3-D view's cycling colouring
VIEW_SAMPLES = 24


def stream(seed: int, kind: int, t: int) -> np.random.Generator:
    """The generator of stream `kind` after t actions of a session with root seed `seed`."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(kind, t)))


@dataclass(frozen=True)
class Belief:
    """What the sampler says after `t` actions.

    coassignment (N, N) pair probabilities; consensus (N,) labels; uncertainty (N,) in [0, 1];
    samples (S', N) a few posterior samples for display; gains: (part, MI in nats) ranked best
    first over the candidate parts; seconds: wall time; gain_se: part -> the Monte Carlo
    standard error of its gain in nats (the parts of `gains`)."""

    t: int
    coassignment: np.ndarray
    consensus: np.ndarray
    uncertainty: np.ndarray
    samples: np.ndarray
    gains: list[tuple[int, float]]
    seconds: float
    gain_se: dict[int, float] = field(default_factory=dict)


def gibbs_config(samples: int) -> GibbsConfig:
    return GibbsConfig(n_samples=samples)


def belief(
    log: InteractionLog,
    seed: int,
    samples: int,
    candidates: list[int] | None,
    visual: VisualPrior | ShapePrior | None = None,
    found: np.ndarray | None = None,
) -> Belief:
    """Posterior after the whole log, and (if `candidates`) the parts ranked by
    `core.segmentation.policy.rank_pushes` (Eq. 3 with the expected-observable rule);
    `visual` multiplies in the spatial clue (Sec. III-D); `found`: the parts the latest
    observation found (`rank_pushes`)."""
    t0 = time.perf_counter()
    t = log.n_steps
    post = sample_posterior(log, gibbs_config(samples), stream(seed, STREAM_POSTERIOR, t),
                            visual=visual)
    gains: list[tuple[int, float]] = []
    gain_se: dict[int, float] = {}
    if candidates:
        ranked = rank_pushes(post, log, candidates, stream(seed, STREAM_MI, t), found=found)
        gains = [(r.part, r.gain) for r in ranked]
        gain_se = {r.part: r.se for r in ranked}
    labels = np.asarray(post.labels)
    step = max(1, len(labels) // VIEW_SAMPLES)
    return Belief(
        t=t,
        coassignment=np.asarray(post.coassignment(), float),
        consensus=np.asarray(post.consensus(), np.int64),
        uncertainty=np.asarray(post.uncertainty(), float),
        samples=labels[::step][:VIEW_SAMPLES].copy(),
        gains=gains,
        seconds=time.perf_counter() - t0,
        gain_se=gain_se,
    )


def prefix_coassignment(log: InteractionLog, seed: int, samples: int, t: int,
                        visual: VisualPrior | ShapePrior | None = None) -> tuple[np.ndarray, float]:
    """(N, N) coassignment and mean uncertainty of the posterior after the first t actions."""
    prefix = log.prefix(t)
    post = sample_posterior(prefix, gibbs_config(samples), stream(seed, STREAM_POSTERIOR, t),
                            visual=visual)
    return np.asarray(post.coassignment(), float), float(np.mean(post.uncertainty()))


def fowlkes_mallows_at(
    coassignment: np.ndarray, labels: dict[int, object], born: np.ndarray
) -> float | None:
    """Eq. 4 of the majority pairs against the labels, over labelled parts born by then.

    None when fewer than two such parts are labelled (there is no pair to judge)."""
    n = coassignment.shape[0]
    mask = np.zeros(n, bool)
    gt: list[object] = [None] * n
    for part, label in labels.items():
        if 0 <= part < n:
            gt[part] = label
            mask[part] = bool(born[part])
    if mask.sum() < 2:
        return None
    from core.segmentation.quality import fowlkes_mallows

    value = float(fowlkes_mallows(coassignment, gt, mask))
    return value if np.isfinite(value) else None
