"""Expected information gain of a push: I(s; o | a, D_T), van Hoof et al. (2014) Eq. (3).

The paper's estimator (Eq. 3) draws (s_j, o_j) ~ p(s, o | a, D) and averages

    log [ p(o_j | s_j, a, D) / (1/K sum_k p(o_j | s_k, a, D)) ].

Departures from the printed method, each because the printed one is wrong or unusable:

- The printed estimator of p(o | a, s, D) averages p(D_T | m_j); it must be p(o | m_j).
- p(D | s) estimated by drawing m from its prior varies by ~10 nats between repeats at real
  sizes, so p(o | s, a, D) is not computed as a ratio of two such estimates. Given s and the
  rates, the next observation factorises over objects:
      p(o | s, theta, a) = prod_k [ th_k prod_{i in k} Bern(o_i; theta_m)
                                    + (1 - th_k) prod_{i in k} Bern(o_i; theta_nm) ],
  th_k = theta_p if the pushed part is in k else theta_np; and the rates are drawn from their
  exact Beta conditionals given each sample's counts (a draw of theta | s, D).
- Identical segmentations are merged and their rate draws pooled: with one rate draw per sample
  the estimator sees identical segmentations as different and overestimates MI several-fold;
  a single plug-in rate underestimates it. Observations are generated from rate draws of
  their own, not the ones that score them: an observation scored by the rates that made it
  looks likelier than it is, and MI comes out too high.
- **Rao-Blackwellised over s** (the default, `estimator="rao-blackwell"`): with the K
  posterior samples merged into U segmentations of weight w_u, MI is the expected divergence
  of the posterior over them after the observation from the one before,

      I = E_o [ sum_v p(v | o) log (p(v | o) / w_v) ],  p(v | o) = w_v p(o | s_v) / p(o),

  the paper's term averaged over s given o, which every observation's scores already hold.
  Each term is >= 0 and far less spread than the paper's (which swings by more than a nat
  either way on one observation), and the segmentations that generate the observations are
  drawn by systematic sampling on the weights (stratified, not multinomial). On 16 small
  exact cases (0.01-1.4 nats) at the dashboard's settings (`nudge bench mi`) the spread
  across seeds falls from 59% of the exact value to 16%, the mean relative error from 44% to
  10% and the mean regret of the chosen push from 3.1% to 1.0%, at the same cost, against
  the paper's form as computed before (`estimator="nested"`).

The next observation counts only the parts it is expected to see (`observable`; by default
every part that exists): missing observations carry no information about s. The compiled
kernel precomputes, per merged segmentation and rate draw, each object's log-likelihood as a
function of its number of parts seen moving, so a candidate costs J * U * (atoms + draws *
objects) table look-ups. Parts that are together in every merged segmentation ("atoms") are
handled as one; candidates in one atom share one value.

Candidates share common random numbers, so the differences between candidates (what the
ranking needs) carry far less noise than the values. The standard error reported with each
value holds the Monte Carlo error of the average over the J observations and the noise of
the posterior samples themselves (delta method); on the small exact cases it matches the
spread across seeds (`nudge bench mi`, `se_over_spread`).

The estimate is MI under the empirical posterior of the merged samples, so it cannot exceed
the entropy of their weights (`MutualInformation.cap`, log K when every sample differs). On
small scenes that is far above the true MI. With ~100 parts every one of 200 samples
differs, and the estimate grows with K (a lower bound): on a synthetic 100-part log after
15 pushes the median gain is 2.5, 2.9, 3.0, 3.8, 3.9 nats at K = 25, 50, 100, 200, 400.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit
from scipy.special import betaincinv

from core.segmentation import _kernels
from core.segmentation.gibbs import Posterior

Estimator = Literal["rao-blackwell", "nested"]
ESTIMATORS: tuple[str, ...] = ("rao-blackwell", "nested")


@dataclass(frozen=True)
class MutualInformation:
    """Estimates for a set of candidate pushes.

    Attributes:
        gain: (C,) expected information gain in nats, one per candidate, in the order given.
        se: (C,) its standard error in nats: the Monte Carlo error over the J observations
            and the posterior samples' own noise (the delta method, see `_mi_kernel`).
        cap: the entropy in nats of the merged posterior samples' weights, which no estimate
            can exceed (log K when all K samples differ). A gain near it is a lower bound:
            the true MI may be larger, and grows visible with more samples.
    """

    gain: np.ndarray
    se: np.ndarray
    cap: float = 0.0


@njit(cache=True, nogil=True)
def _logaddexp(a, b):
    if a > b:
        return a + math.log1p(math.exp(b - a))
    return b + math.log1p(math.exp(a - b))


@njit(cache=True, nogil=True)
def _tables(atom_obj, n_obj, atom_size, lr, l1r, off, tab_p, tab_n):
    """tab_{p,n}[u, off[u, k] + n1, r]: log p(o_k | s_u, theta_r) of object k with n1 of its
    parts seen moving (the rest still), pushed (p) or not (n). The draws r are the last axis so
    that summing over objects runs over contiguous vectors."""
    n_u, n_r = lr.shape[0], lr.shape[1]
    n_atoms = atom_obj.shape[1]
    for u in range(n_u):
        sizes = np.zeros(n_obj[u], np.int64)
        for a in range(n_atoms):
            sizes[atom_obj[u, a]] += atom_size[a]
        pos = 0
        for k in range(n_obj[u]):
            off[u, k] = pos
            pos += sizes[k] + 1
        off[u, n_obj[u]] = pos
        for r in range(n_r):
            for k in range(n_obj[u]):
                for n1 in range(sizes[k] + 1):
                    n0 = sizes[k] - n1
                    moved = n1 * lr[u, r, 2] + n0 * l1r[u, r, 2]
                    still = n1 * lr[u, r, 3] + n0 * l1r[u, r, 3]
                    tab_p[u, off[u, k] + n1, r] = _logaddexp(lr[u, r, 0] + moved, l1r[u, r, 0] + still)
                    tab_n[u, off[u, k] + n1, r] = _logaddexp(lr[u, r, 1] + moved, l1r[u, r, 1] + still)


@njit(cache=True, nogil=True)
def _observe(u, c, g, atom_obj, n_obj, atom_size, gen_rates, moved, ones, rng):
    """Draw o ~ p(o | s_u, theta_g, a) for the push of atom c: `ones[a]` is the number of
    atom a's observable parts seen moving."""
    pushed = atom_obj[u, c]
    for k in range(n_obj[u]):
        th = gen_rates[u, g, 0] if k == pushed else gen_rates[u, g, 1]
        moved[k] = _kernels.uniform(rng) < th
    for a in range(atom_obj.shape[1]):
        th = gen_rates[u, g, 2] if moved[atom_obj[u, a]] else gen_rates[u, g, 3]
        cnt = 0
        for _ in range(atom_size[a]):
            if _kernels.uniform(rng) < th:
                cnt += 1
        ones[a] = cnt


@njit(cache=True, nogil=True)
def _score(c, atom_obj, n_obj, off, tab_p, tab_n, ones, n1, lp_r, lp_v):
    """lp_v[v] = log p(o | s_v, a, D) for every merged segmentation v: the closed form that
    factorises over objects, averaged over v's scoring rate draws."""
    n_u, n_r = tab_p.shape[0], tab_p.shape[2]
    log_r = math.log(n_r)
    for v in range(n_u):
        for k in range(n_obj[v]):
            n1[k] = 0
        for a in range(atom_obj.shape[1]):
            n1[atom_obj[v, a]] += ones[a]
        pv = atom_obj[v, c]
        for r2 in range(n_r):
            lp_r[r2] = 0.0
        for k in range(n_obj[v]):
            row = off[v, k] + n1[k]
            if k == pv:
                for r2 in range(n_r):
                    lp_r[r2] += tab_p[v, row, r2]
            else:
                for r2 in range(n_r):
                    lp_r[r2] += tab_n[v, row, r2]
        mx = -np.inf
        for r2 in range(n_r):
            if lp_r[r2] > mx:
                mx = lp_r[r2]
        acc = 0.0
        for r2 in range(n_r):
            acc += math.exp(lp_r[r2] - mx)
        lp_v[v] = mx + math.log(acc) - log_r


@njit(cache=True, nogil=True)
def _mi_kernel(atom_obj, n_obj, atom_size, logw, n_samples, gen_rates, off, tab_p, tab_n,
               cand_atoms, n_obs, rao_blackwell, rng, out, out_se):
    """out[ci], out_se[ci]: MI of pushing atom cand_atoms[ci] and its standard error.

    The SE has two parts. The Monte Carlo error of the average over the J observations. And
    the posterior samples' own: MI is sum_u w_u D_u with D_u = KL(p(o | s_u) || p(o)), whose
    influence function is D_u - I, so over n_samples independent samples its variance is
    about (sum_u w_u D_u^2 - I^2) / n_samples (the delta method). D_u is estimated from every
    observation, weighted by p(s_u | o) / w_u."""
    n_u = tab_p.shape[0]
    n_r = tab_p.shape[2]
    n_g = gen_rates.shape[1]
    n_atoms = atom_obj.shape[1]
    k_max = 1
    for u in range(n_u):
        k_max = max(k_max, n_obj[u])
    cum = np.zeros(n_u)
    acc = 0.0
    for u in range(n_u):
        acc += math.exp(logw[u])
        cum[u] = acc
    moved = np.zeros(k_max, np.bool_)
    ones = np.zeros(n_atoms, np.int64)
    n1 = np.zeros(k_max, np.int64)
    lp_v = np.zeros(n_u)
    lp_r = np.zeros(n_r)
    d_acc = np.zeros(n_u)
    start = rng.copy()
    for ci in range(cand_atoms.shape[0]):
        # common random numbers: every candidate sees the same stream, so the differences
        # between candidates (what the ranking needs) carry far less noise than the values
        rng[:] = start
        offset = _kernels.uniform(rng)
        c = cand_atoms[ci]
        total = 0.0
        total_sq = 0.0
        d_acc[:] = 0.0
        u = 0
        for j in range(n_obs):
            if rao_blackwell:
                # systematic sampling of s_j on the weights: each segmentation generates its
                # share of the observations, up to one
                x = (j + offset) / n_obs * cum[n_u - 1]
                while u < n_u - 1 and cum[u] <= x:
                    u += 1
            else:
                x = _kernels.uniform(rng) * cum[n_u - 1]
                u = 0
                while u < n_u - 1 and cum[u] <= x:
                    u += 1
            g = min(int(_kernels.uniform(rng) * n_g), n_g - 1)
            _observe(u, c, g, atom_obj, n_obj, atom_size, gen_rates, moved, ones, rng)
            _score(c, atom_obj, n_obj, off, tab_p, tab_n, ones, n1, lp_r, lp_v)
            mx = -np.inf
            for v in range(n_u):
                if logw[v] + lp_v[v] > mx:
                    mx = logw[v] + lp_v[v]
            acc = 0.0
            for v in range(n_u):
                acc += math.exp(logw[v] + lp_v[v] - mx)
            log_po = mx + math.log(acc)
            # E over s given o of the paper's term: KL(p(s | o) || p(s)) >= 0
            rb_term = 0.0
            for v in range(n_u):
                lq = logw[v] + lp_v[v] - log_po
                if lq > -700.0:
                    contrib = math.exp(lq) * (lp_v[v] - log_po)
                    rb_term += contrib
                    d_acc[v] += contrib
            term = rb_term if rao_blackwell else lp_v[u] - log_po
            total += term
            total_sq += term * term
        mean = total / n_obs
        out[ci] = mean
        var_mc = max(total_sq / n_obs - mean * mean, 0.0) / max(n_obs - 1, 1)
        second = 0.0
        for v in range(n_u):
            d_v = d_acc[v] / (n_obs * math.exp(logw[v]))
            second += math.exp(logw[v]) * d_v * d_v
        var_post = max(second - mean * mean, 0.0) / n_samples
        out_se[ci] = math.sqrt(var_mc + var_post)


def estimate_mutual_information(
    posterior: Posterior,
    candidates: np.ndarray | list[int],
    rng: np.random.Generator,
    *,
    n_obs: int = 100,
    n_seg: int = 100,
    n_rates: int | None = None,
    observable: np.ndarray | None = None,
    estimator: Estimator = "rao-blackwell",
) -> MutualInformation:
    """Expected information gain in nats of pushing each candidate part, with its standard
    error (`MutualInformation`, both (len(candidates),)).

    n_obs is J (observations drawn), n_seg is K: every posterior sample is used, merged when
    identical, if that leaves at most K distinct segmentations; else K evenly spaced samples
    (the cost grows with the distinct segmentations, not with the samples). n_rates: the rate
    draws per merged segmentation (None: 16 at ~100 distinct segmentations, up to 1024 when
    there are few, where they cost little and matter most: with few steps the rate
    posteriors are broad, and 16 draws there leave +11-16% bias and 20-40% spread on small
    exact cases, 1024 draws 3-10% spread). `observable` (N,) bool: the parts the next
    observation is expected to see (default: every part that exists); a part that will not
    be seen tells nothing, so counting it would credit pushes with information they cannot
    give. Candidates must be born. `estimator`: "rao-blackwell" (default, see the module
    docstring) or "nested", the paper's Eq. (3) term as this module computed it before (K
    evenly spaced samples, independent rate draws, at most 128 of them), for comparison.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}: use one of {', '.join(ESTIMATORS)}")
    if n_obs < 1 or n_seg < 1:
        raise ValueError("n_obs and n_seg must be >= 1")
    cand = np.asarray(candidates, dtype=np.int64).reshape(-1)
    active_idx = np.flatnonzero(posterior.active)
    where = -np.ones(posterior.n_parts, np.int64)
    where[active_idx] = np.arange(len(active_idx))
    if np.any((cand < 0) | (cand >= posterior.n_parts)) or np.any(where[cand] < 0):
        raise ValueError("candidates must be parts that exist")
    if len(cand) == 0:
        return MutualInformation(np.zeros(0), np.zeros(0), 0.0)
    n_samples = len(posterior.labels)
    pick = np.arange(n_samples)
    labels = posterior.labels[:, active_idx]
    uniq, inverse, counts = np.unique(labels, axis=0, return_inverse=True, return_counts=True)
    if len(uniq) > n_seg or estimator == "nested":
        # the cost grows with the distinct segmentations: keep K samples, evenly spaced
        pick = np.linspace(0, n_samples - 1, min(n_seg, n_samples)).round().astype(int)
        labels = labels[pick]
        uniq, inverse, counts = np.unique(labels, axis=0, return_inverse=True,
                                          return_counts=True)
    inverse = inverse.reshape(-1)
    n_u = len(uniq)
    if n_rates is None:
        # 16 draws at ~100 distinct segmentations, more when there are fewer: the cost per
        # observation (U * R) stays near its value at U = 100 down to U ~ 40, and small
        # problems, where the rates are least known, get up to 1024
        n_rates = int(np.clip(160_000 // n_u**2, 16, 1024) if estimator == "rao-blackwell"
                      else np.clip(1600 // n_u, 16, 128))
    if n_rates < 1:
        raise ValueError("n_rates must be >= 1")
    stratified = estimator == "rao-blackwell"
    rates = _rate_draws(posterior, pick, inverse, n_u, n_rates, rng, stratified)
    gen_rates = _rate_draws(posterior, pick, inverse, n_u, n_rates, rng, stratified)
    _, atom_of_part, first = _atoms(uniq)
    atom_obj = np.ascontiguousarray(uniq[:, first], dtype=np.int64)
    weight = None
    if observable is not None:
        observable = np.asarray(observable, bool).reshape(-1)
        if observable.shape != (posterior.n_parts,):
            raise ValueError(f"observable must hold {posterior.n_parts} flags")
        weight = observable[active_idx].astype(np.float64)
    atom_size = np.bincount(atom_of_part, weights=weight, minlength=len(first)).astype(np.int64)
    n_obj = (uniq.max(axis=1) + 1).astype(np.int64)
    n_r = rates.shape[1]
    width = len(active_idx) + int(n_obj.max()) + 1
    off = np.zeros((n_u, int(n_obj.max()) + 1), np.int64)
    tab_p = np.zeros((n_u, width, n_r))
    tab_n = np.zeros((n_u, width, n_r))
    _tables(atom_obj, n_obj, atom_size, np.log(rates), np.log1p(-rates), off, tab_p, tab_n)
    cand_atoms = atom_of_part[where[cand]]
    uniq_atoms, back = np.unique(cand_atoms, return_inverse=True)
    state = rng.integers(1, 2**63 - 1, size=4, dtype=np.int64).astype(np.uint64)
    logw = np.log(counts / counts.sum())
    out = np.zeros(len(uniq_atoms))
    out_se = np.zeros(len(uniq_atoms))
    _mi_kernel(
        atom_obj, n_obj, atom_size, logw, float(counts.sum()), gen_rates, off, tab_p, tab_n,
        uniq_atoms.astype(np.int64), int(n_obs), estimator == "rao-blackwell", state, out, out_se,
    )
    back = back.reshape(-1)
    w = counts / counts.sum()
    return MutualInformation(out[back], out_se[back], float(-np.sum(w * np.log(w))))


def mutual_information(
    posterior: Posterior,
    candidates: np.ndarray | list[int],
    rng: np.random.Generator,
    *,
    n_obs: int = 100,
    n_seg: int = 100,
    n_rates: int | None = None,
    observable: np.ndarray | None = None,
    estimator: Estimator = "rao-blackwell",
) -> np.ndarray:
    """(len(candidates),) expected information gain in nats of pushing each candidate part:
    `estimate_mutual_information(...).gain` (same arguments)."""
    return estimate_mutual_information(
        posterior, candidates, rng, n_obs=n_obs, n_seg=n_seg, n_rates=n_rates,
        observable=observable, estimator=estimator,
    ).gain


def _rate_draws(
    posterior: Posterior,
    pick: np.ndarray,
    inverse: np.ndarray,
    n_u: int,
    n_rates: int,
    rng: np.random.Generator,
    stratified: bool = True,
) -> np.ndarray:
    """(U, R, 4) draws of theta | s_u, D: Beta conditionals given the counts of samples of s_u,
    pooled over the samples merged into s_u. Fixed rates: (U, 1, 4) copies.

    `stratified`: the draws are stratified and shared, one Latin hypercube of R points in
    [0, 1)^4 for all segmentations mapped through each one's Beta quantiles, with the merged
    samples taken in turn. Independent draws per segmentation (`stratified=False`, the
    nested estimator's) make p(o | s_v) noisy in a different way for every v, and that noise
    reads as information about s: MI comes out too high, most where the rates are least
    known (+5-16% on small exact cases at 200 samples, against +-5% stratified)."""
    if posterior.fixed_rates is not None:
        return np.broadcast_to(posterior.fixed_rates.as_array(), (n_u, 1, 4)).copy()
    rates = np.zeros((n_u, n_rates, 4))
    sample_counts = posterior.counts[pick]
    if not stratified:
        for u in range(n_u):
            members = np.flatnonzero(inverse == u)
            chosen = sample_counts[rng.choice(members, size=n_rates)]
            rates[u] = rng.beta(1.0 + chosen[:, 0::2], 1.0 + chosen[:, 1::2])
        return np.clip(rates, 1e-9, 1 - 1e-9)
    strata = np.stack([rng.permutation(n_rates) for _ in range(4)], axis=1)
    grid = (strata + rng.random((n_rates, 4))) / n_rates  # (R, 4) Latin hypercube
    for u in range(n_u):
        members = rng.permutation(np.flatnonzero(inverse == u))
        chosen = sample_counts[members[np.arange(n_rates) % len(members)]]
        rates[u] = betaincinv(1.0 + chosen[:, 0::2], 1.0 + chosen[:, 1::2], grid)
    return np.clip(rates, 1e-9, 1 - 1e-9)


def _atoms(uniq: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """Group parts that share an object in every merged segmentation.

    Returns (number of atoms, (Na,) atom of each part, (A,) a representative part per atom).
    """
    _, first, atom_of_part = np.unique(uniq.T, axis=0, return_index=True, return_inverse=True)
    return len(first), atom_of_part.reshape(-1).astype(np.int64), first
