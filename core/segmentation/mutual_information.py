"""Expected information gain of a push: I(s; o | a, D_T), van Hoof et al. (2014) Eq. (3).

    I ~= 1/J sum_j log [ p(o_j | s_j, a, D) / (1/K sum_k p(o_j | s_k, a, D)) ],
    (s_j, o_j) ~ p(s, o | a, D).

Three departures from the printed method, each because the printed one is wrong or unusable:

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
  a single plug-in rate underestimates it.

The next observation is assumed to see every part that exists (missing observations carry no
information about s). The compiled kernel precomputes, per merged segmentation and rate draw,
each object's log-likelihood as a function of its number of parts seen moving, so a candidate
costs J * U * (atoms + draws * objects) table look-ups. Parts that are together in every
merged segmentation ("atoms") are handled as one; candidates in one atom share one value.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from core.segmentation import _kernels
from core.segmentation.gibbs import Posterior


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
def _mi_kernel(atom_obj, n_obj, atom_size, logw, gen_rates, off, tab_p, tab_n, cand_atoms, n_obs,
               rng):
    n_u, n_r = tab_p.shape[0], tab_p.shape[2]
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
    out = np.zeros(cand_atoms.shape[0])
    moved = np.zeros(k_max, np.bool_)
    ones = np.zeros(n_atoms, np.int64)
    n1 = np.zeros(k_max, np.int64)
    lp_v = np.zeros(n_u)
    lp_r = np.zeros(n_r)
    log_r = math.log(n_r)
    start = rng.copy()
    for ci in range(cand_atoms.shape[0]):
        # common random numbers: every candidate sees the same stream, so the differences
        # between candidates (what the ranking needs) carry far less noise than the values
        rng[:] = start
        c = cand_atoms[ci]
        total = 0.0
        for _j in range(n_obs):
            # (s_j, theta_j, o_j) ~ p(s, theta, o | a, D)
            x = _kernels.uniform(rng) * cum[n_u - 1]
            u = 0
            while u < n_u - 1 and cum[u] <= x:
                u += 1
            # o_j comes from a rate draw of its own, not one of those that evaluate it: an
            # observation scored by the very rates that made it looks likelier than it is
            g = min(int(_kernels.uniform(rng) * n_g), n_g - 1)
            pushed = atom_obj[u, c]
            for k in range(n_obj[u]):
                th = gen_rates[u, g, 0] if k == pushed else gen_rates[u, g, 1]
                moved[k] = _kernels.uniform(rng) < th
            for a in range(n_atoms):
                th = gen_rates[u, g, 2] if moved[atom_obj[u, a]] else gen_rates[u, g, 3]
                cnt = 0
                for _ in range(atom_size[a]):
                    if _kernels.uniform(rng) < th:
                        cnt += 1
                ones[a] = cnt
            # log p(o_j | s_v, a, D) for every merged segmentation v
            for v in range(n_u):
                for k in range(n_obj[v]):
                    n1[k] = 0
                for a in range(n_atoms):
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
            mx = -np.inf
            for v in range(n_u):
                if logw[v] + lp_v[v] > mx:
                    mx = logw[v] + lp_v[v]
            acc = 0.0
            for v in range(n_u):
                acc += math.exp(logw[v] + lp_v[v] - mx)
            total += lp_v[u] - (mx + math.log(acc))
        out[ci] = total / n_obs
    return out


def mutual_information(
    posterior: Posterior,
    candidates: np.ndarray | list[int],
    rng: np.random.Generator,
    *,
    n_obs: int = 100,
    n_seg: int = 100,
    n_rates: int | None = None,
    observable: np.ndarray | None = None,
) -> np.ndarray:
    """(len(candidates),) expected information gain in nats of pushing each candidate part.

    n_obs is J (joint samples of (s, o)), n_seg is K (posterior samples of s, merged when
    identical), n_rates the rate draws pooled per merged segmentation (None: 16 when there
    are ~100 distinct segmentations, up to 128 when there are few, where they cost little and
    matter most: with few steps the rate posteriors are broad). `observable` (N,) bool: the
    parts the next observation is expected to see (default: every part that exists); a part
    that will not be seen tells nothing, so counting it would credit pushes with information
    they cannot give. Candidates must be born.
    """
    cand = np.asarray(candidates, dtype=np.int64).reshape(-1)
    active_idx = np.flatnonzero(posterior.active)
    where = -np.ones(posterior.n_parts, np.int64)
    where[active_idx] = np.arange(len(active_idx))
    if np.any((cand < 0) | (cand >= posterior.n_parts)) or np.any(where[cand] < 0):
        raise ValueError("candidates must be parts that exist")
    if len(cand) == 0:
        return np.zeros(0)
    n_samples = len(posterior.labels)
    pick = np.linspace(0, n_samples - 1, min(n_seg, n_samples)).round().astype(int)
    labels = posterior.labels[pick][:, active_idx]
    uniq, inverse, counts = np.unique(labels, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    n_u = len(uniq)
    if n_rates is None:
        n_rates = int(np.clip(1600 // n_u, 16, 128))
    if n_rates < 1:
        raise ValueError("n_rates must be >= 1")
    rates = _rate_draws(posterior, pick, inverse, n_u, n_rates, rng)
    gen_rates = _rate_draws(posterior, pick, inverse, n_u, n_rates, rng)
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
    values = _mi_kernel(
        atom_obj, n_obj, atom_size, logw, gen_rates, off, tab_p, tab_n,
        uniq_atoms.astype(np.int64), int(n_obs), state,
    )
    return values[back.reshape(-1)]


def _rate_draws(
    posterior: Posterior,
    pick: np.ndarray,
    inverse: np.ndarray,
    n_u: int,
    n_rates: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(U, R, 4) draws of theta | s_u, D: Beta conditionals given the counts of samples of s_u,
    pooled over the samples merged into s_u. Fixed rates: (U, 1, 4) copies."""
    if posterior.fixed_rates is not None:
        return np.broadcast_to(posterior.fixed_rates.as_array(), (n_u, 1, 4)).copy()
    rates = np.zeros((n_u, n_rates, 4))
    sample_counts = posterior.counts[pick]
    for u in range(n_u):
        members = np.flatnonzero(inverse == u)
        chosen = sample_counts[rng.choice(members, size=n_rates)]
        rates[u] = rng.beta(1.0 + chosen[:, 0::2], 1.0 + chosen[:, 1::2])
    return np.clip(rates, 1e-9, 1 - 1e-9)


def _atoms(uniq: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """Group parts that share an object in every merged segmentation.

    Returns (number of atoms, (Na,) atom of each part, (A,) a representative part per atom).
    """
    _, first, atom_of_part = np.unique(uniq.T, axis=0, return_index=True, return_inverse=True)
    return len(first), atom_of_part.reshape(-1).astype(np.int64), first

