"""Collapsed Gibbs sampler over segmentations s and object movements m (van Hoof et al. 2014,
Sec. III-C), with the optional spatial likelihood of Sec. III-D.

The four rates are marginalised in closed form (Beta(1, 1) priors) unless fixed. s is updated
part by part with Neal's (2000) algorithm 8: a new object gets an auxiliary movement row drawn
from the predictive of a new object's row; when a part was alone, its own row is the first
auxiliary row. Every movement bit m[k, t] is then updated given the rest. The compiled loops
are in `_kernels.py`; they release the GIL.

Parts that are not yet born at the end of the log are left out of the sampler (they did not
exist yet) and reported as singletons.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from core.segmentation import _kernels
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.movement import (
    Rates,
    canonical_rates,
    posterior_mean_rates,
)
from core.segmentation.partitions import (
    canonical,
    coassignment,
    majority_components,
    pair_uncertainty,
)


@dataclass(frozen=True)
class VisualPrior:
    """Spatial compactness (Sec. III-D): part positions of object k are N(phi_k, sigma I) with
    phi_k ~ N(0, v I) on the table plane. `sigma` and `v` are variances in square metres.
    `weight` multiplies the clue's log-likelihood (1: as the paper; not in the paper, see
    `core.segmentation.visual.calibrate_weight`)."""

    sigma: float
    v: float
    weight: float = 1.0

    def __post_init__(self) -> None:
        if not (self.sigma > 0 and self.v > 0 and np.isfinite(self.sigma) and np.isfinite(self.v)):
            raise ValueError("visual prior sigma and v must be positive, finite variances")
        check_weight(self.weight)


def check_weight(w: float) -> float:
    """`w` if it is a valid weight of a spatial clue's log-likelihood, a number in (0, 10];
    else ValueError."""
    if not (isinstance(w, (int, float)) and np.isfinite(w) and 0 < w <= 10):
        raise ValueError("the clue's weight must be a number in (0, 10]")
    return float(w)


@dataclass(frozen=True)
class ShapePrior:
    """Spatial compactness with each object's own spread and shape (not in the paper): part
    positions of object k are N(phi_k, Sigma_k), phi_k | Sigma_k ~ N(0, Sigma_k / k0),
    Sigma_k ~ inverse-Wishart(psi I, nu0), both integrated out (normal-inverse-Wishart).
    One sigma for every object (`VisualPrior`) fits a tin and a long box alike badly and
    pays for splitting the long one; here a long object's parts may lie along a line.
    `psi` in square metres; nu0 > 1."""

    k0: float
    nu0: float
    psi: float
    weight: float = 1.0

    def __post_init__(self) -> None:
        if not (self.k0 > 0 and self.nu0 > 1 and self.psi > 0
                and all(np.isfinite([self.k0, self.nu0, self.psi]))):
            raise ValueError("shape prior needs k0 > 0, nu0 > 1 and psi > 0, all finite")
        check_weight(self.weight)


@dataclass(frozen=True)
class GibbsConfig:
    """Settings of the sampler.

    Attributes:
        alpha: CRP concentration (the paper: 1).
        n_samples: samples kept, over all chains.
        n_chains: independent chains, each started from all-singletons.
        burn_in: sweeps discarded at the start of each chain.
        thin: sweeps between kept samples; None chooses it from the integrated
            autocorrelation time of the log joint, measured on a pilot run of the first chain.
        n_aux: auxiliary rows for a new object (Neal's algorithm 8, m).
        fixed_rates: fix (theta_p, theta_np, theta_m, theta_nm) instead of marginalising.
    """

    alpha: float = 1.0
    n_samples: int = 400
    n_chains: int = 4
    burn_in: int = 200
    thin: int | None = None
    n_aux: int = 2
    fixed_rates: Rates | None = None
    pilot: int = 300

    def __post_init__(self) -> None:
        if not self.alpha > 0:
            raise ValueError("alpha must be positive")
        if self.n_samples < 1 or self.n_chains < 1 or self.burn_in < 0 or self.n_aux < 1:
            raise ValueError("n_samples, n_chains, n_aux must be >= 1 and burn_in >= 0")
        if self.thin is not None and self.thin < 1:
            raise ValueError("thin must be >= 1")


@dataclass(frozen=True)
class PackedLog:
    """The bit-packed form of a log's active parts, as the kernels take it."""

    index: np.ndarray  # (Na,) part ids of the active parts
    O1: np.ndarray  # (Na, W) uint64: steps seen moving
    O0: np.ndarray  # (Na, W) uint64: steps seen still
    A: np.ndarray  # (Na, W) uint64: steps pushed
    obs: np.ndarray  # (Na, T) int8
    valid: np.ndarray  # (W,) uint64: the first T bits


def pack(log: InteractionLog) -> PackedLog:
    """Bit-pack the observations and pushes of the parts born by the end of the log."""
    t_steps = log.n_steps
    index = np.flatnonzero(log.born_by(t_steps))
    w_words = max(1, -(-t_steps // 64))
    obs = np.ascontiguousarray(log.observed[:, index].T.astype(np.int8))

    def bits(mask: np.ndarray) -> np.ndarray:
        out = np.zeros((mask.shape[0], w_words), np.uint64)
        for t in range(t_steps):
            out[mask[:, t], t // 64] |= np.uint64(1) << np.uint64(t % 64)
        return out

    pushed = log.actions[None, :] == index[:, None] if t_steps else np.zeros((len(index), 0), bool)
    valid = np.zeros(w_words, np.uint64)
    for t in range(t_steps):
        valid[t // 64] |= np.uint64(1) << np.uint64(t % 64)
    return PackedLog(index, bits(obs == 1), bits(obs == 0), bits(pushed), obs, valid)


def spatial_features(log: InteractionLog, index: np.ndarray) -> np.ndarray:
    """(Na, 3): table-plane (x, y) of the given parts where first seen, centred on the scene,
    and 1 for the parts in the visual term, 0 (at x = y = 0) for those left out of it.

    The clue is the arrangement at the start (Sec. IV-D: "the spatial arrangements of objects
    in the beginning"): only parts that existed before the first push take part. A part first
    seen after pushes was seen where its object had been pushed to, so its position would
    mislead."""
    if log.positions is None:
        raise ValueError("the visual likelihood needs part positions in the log")
    out = np.zeros((len(index), 3))
    initial = log.born[index] == 0
    if initial.any():
        xy = log.positions[index[initial], :2]
        out[initial, :2] = xy - xy.mean(axis=0)
        out[initial, 2] = 1.0
    return out


def integrated_autocorrelation_time(x: np.ndarray) -> float:
    """Sokal's windowed estimate of the integrated autocorrelation time of a 1-D trace."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 4 or np.ptp(x) == 0:
        return 1.0
    x = x - x.mean()
    f = np.fft.rfft(x, n=2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n]
    acf /= acf[0]
    tau = 1.0
    for m in range(1, n):
        tau = 1.0 + 2.0 * acf[1 : m + 1].sum()
        if m >= 5.0 * tau:
            break
    return max(1.0, float(tau))


@dataclass(frozen=True, eq=False)
class Posterior:
    """Samples of p(s | D_T) (and the rate counts of each sample).

    Attributes:
        labels: (S, N) canonical labels over all N parts; parts not yet born are singletons.
        counts: (S, 8) the movement/observation counts of each sample (movement.py's order).
        active: (N,) bool, parts born by the end of the log (those the sampler saw).
        trace: (C, sweeps) log joint after every sweep of every chain (burn-in included).
        thin: sweeps between kept samples; seconds: wall time of sampling.
    """

    labels: np.ndarray
    counts: np.ndarray
    active: np.ndarray
    trace: np.ndarray
    thin: int
    seconds: float
    fixed_rates: Rates | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_parts(self) -> int:
        return int(self.labels.shape[1])

    def coassignment(self) -> np.ndarray:
        """(N, N) posterior probability that parts i and j are in one object."""
        if "co" not in self._cache:
            self._cache["co"] = coassignment(self.labels)
        return self._cache["co"]

    def consensus(self) -> np.ndarray:
        """(N,) labels: connected components of the pairs together in a majority of samples."""
        return majority_components(self.coassignment())

    def uncertainty(self) -> np.ndarray:
        """(N,) per-part uncertainty in [0, 1] (mean binary entropy of its pair probabilities)."""
        return pair_uncertainty(self.coassignment(), self.active)

    def map_rates(self) -> Rates:
        """Posterior-mean rates, each sample canonicalised (m <-> 1 - m symmetry) first."""
        if self.fixed_rates is not None:
            return self.fixed_rates
        r = canonical_rates(posterior_mean_rates(self.counts)).mean(axis=0)
        return Rates(*map(float, r))


def sample_posterior(
    log: InteractionLog,
    config: GibbsConfig,
    rng: np.random.Generator,
    visual: VisualPrior | ShapePrior | None = None,
) -> Posterior:
    """Draw `config.n_samples` samples of the segmentation posterior given the log (with the
    spatial clue `visual`: the paper's `VisualPrior` or the per-object `ShapePrior`)."""
    t0 = time.perf_counter()
    packed = pack(log)
    n_act = len(packed.index)
    n = log.n_parts
    active = np.zeros(n, bool)
    active[packed.index] = True
    if visual is not None:
        xy = np.ascontiguousarray(spatial_features(log, packed.index), dtype=np.float64)
        if isinstance(visual, ShapePrior):
            vis_mode, vp = 2, np.array([visual.k0, visual.nu0, visual.psi, visual.weight], float)
        else:
            vis_mode, vp = 1, np.array([visual.sigma, visual.v, 0.0, visual.weight], float)
    else:
        xy = np.zeros((n_act, 3))
        vis_mode, vp = 0, np.ones(4)
    fixed = config.fixed_rates is not None
    rates = config.fixed_rates.as_array() if fixed else np.full(4, 0.5)
    per_chain = -(-config.n_samples // config.n_chains)
    w_words = packed.O1.shape[1]
    all_labels, all_counts, traces = [], [], []
    thin = config.thin
    for chain in range(config.n_chains):
        state = rng.integers(1, 2**63 - 1, size=4, dtype=np.int64).astype(np.uint64)
        labels = np.arange(n_act, dtype=np.int64)  # all singletons: burns in fast at large N
        M = np.zeros((max(n_act, 1), w_words), np.uint64)
        chain_trace = []

        def run(n_sweeps: int, every: int, n_keep: int, labels=labels, M=M, state=state,
                chain_trace=chain_trace):
            out_l = np.zeros((n_keep, n_act), np.int64)
            out_c = np.zeros((n_keep, 8), np.int64)
            trace = np.zeros(n_sweeps)
            if n_act and n_sweeps:
                got = _kernels.run_chain(
                    labels, packed.O1, packed.O0, packed.A, packed.obs, packed.valid, xy, M,
                    float(config.alpha), int(config.n_aux), fixed, rates, vis_mode,
                    vp, state, n_sweeps, 0, every, out_l, out_c, trace,
                )
                out_l, out_c = out_l[:got], out_c[:got]
            chain_trace.append(trace)
            return out_l, out_c

        run(config.burn_in, 1, 0)
        if thin is None:
            run(config.pilot, 1, 0)
            thin = int(np.ceil(integrated_autocorrelation_time(chain_trace[-1])))
        keep = min(per_chain, config.n_samples - chain * per_chain)
        if keep <= 0:
            break
        out_l, out_c = run(keep * thin, thin, keep)
        if n_act == 0:
            out_l = np.zeros((keep, 0), np.int64)
            out_c = np.zeros((keep, 8), np.int64)
        all_labels.append(out_l)
        all_counts.append(out_c)
        traces.append(np.concatenate(chain_trace))
    sub = np.concatenate(all_labels)
    full = np.tile(np.arange(n, dtype=np.int64) + n, (len(sub), 1))
    full[:, packed.index] = sub
    width = max(len(t) for t in traces)
    trace = np.full((len(traces), width), np.nan)
    for c, t in enumerate(traces):
        trace[c, : len(t)] = t
    return Posterior(
        labels=canonical(full),
        counts=np.concatenate(all_counts),
        active=active,
        trace=trace,
        thin=int(thin or 1),
        seconds=time.perf_counter() - t0,
        fixed_rates=config.fixed_rates,
    )
