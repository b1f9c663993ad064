"""Exact posterior and mutual information by enumeration, for tiny problems (N <= 5, T <= 3).

Every partition s and every movement assignment m are enumerated; the rates are marginalised
in closed form exactly as in the sampler. This is the yardstick the sampler and the mutual
information estimator are tested against.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.special import logsumexp

from core.segmentation.crp import log_prior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.movement import Rates, log_marginal
from core.segmentation.partitions import enumerate_partitions


def _log_evidence_given_s(
    labels: np.ndarray, actions: np.ndarray, observed: np.ndarray, rates: Rates | None
) -> float:
    """log p(D | s) = log sum_m p(m | a, s) p(o | m), rates marginalised (or fixed).

    labels (Na,), actions (T,) as indices into the active parts, observed (T, Na) in {1, 0, -1}.
    """
    k_obj = int(labels.max()) + 1 if len(labels) else 0
    t_steps = len(actions)
    if t_steps == 0 or k_obj == 0:
        return 0.0
    n_bits = k_obj * t_steps
    m_all = np.array(list(itertools.product((0, 1), repeat=n_bits)), dtype=np.int64)
    m_all = m_all.reshape(-1, k_obj, t_steps)  # (n_m, K, T)
    pushed = np.zeros((k_obj, t_steps), bool)
    pushed[labels[actions], np.arange(t_steps)] = True
    counts = np.zeros((len(m_all), 8), np.int64)
    counts[:, 0] = (m_all * pushed).sum(axis=(1, 2))
    counts[:, 1] = ((1 - m_all) * pushed).sum(axis=(1, 2))
    counts[:, 2] = (m_all * ~pushed).sum(axis=(1, 2))
    counts[:, 3] = ((1 - m_all) * ~pushed).sum(axis=(1, 2))
    m_part = m_all[:, labels, :]  # (n_m, Na, T)
    o = observed.T[None]  # (1, Na, T)
    counts[:, 4] = ((o == 1) & (m_part == 1)).sum(axis=(1, 2))
    counts[:, 5] = ((o == 0) & (m_part == 1)).sum(axis=(1, 2))
    counts[:, 6] = ((o == 1) & (m_part == 0)).sum(axis=(1, 2))
    counts[:, 7] = ((o == 0) & (m_part == 0)).sum(axis=(1, 2))
    return float(logsumexp(log_marginal(counts, rates)))


def _active(log: InteractionLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx = np.flatnonzero(log.born_by(log.n_steps))
    where = {int(p): i for i, p in enumerate(idx)}
    actions = np.array([where[int(a)] for a in log.actions], np.int64)
    return idx, actions, log.observed[:, idx]


def exact_posterior(
    log: InteractionLog,
    alpha: float = 1.0,
    rates: Rates | None = None,
    visual_log_lik=None,
) -> tuple[list[np.ndarray], np.ndarray]:
    """All partitions of the active parts and their exact posterior probabilities.

    `visual_log_lik(labels) -> float`, if given, is multiplied in (log space).
    """
    idx, actions, observed = _active(log)
    parts = list(enumerate_partitions(len(idx)))
    logp = np.array(
        [
            log_prior(s, alpha)
            + _log_evidence_given_s(s, actions, observed, rates)
            + (visual_log_lik(s) if visual_log_lik is not None else 0.0)
            for s in parts
        ]
    )
    return parts, np.exp(logp - logsumexp(logp))


def exact_pair_probabilities(
    log: InteractionLog, alpha: float = 1.0, rates: Rates | None = None, visual_log_lik=None
) -> np.ndarray:
    """(N, N) exact p(s_i = s_j | D) over all parts (unborn parts: 0 off the diagonal)."""
    idx, _, _ = _active(log)
    parts, prob = exact_posterior(log, alpha, rates, visual_log_lik)
    out = np.eye(log.n_parts)
    sub = np.zeros((len(idx), len(idx)))
    for s, p in zip(parts, prob, strict=True):
        sub += p * (s[:, None] == s[None, :])
    out[np.ix_(idx, idx)] = sub
    return out


def exact_mutual_information(
    log: InteractionLog, candidate: int, alpha: float = 1.0, rates: Rates | None = None
) -> float:
    """I(s; o | a = candidate, D) in nats, every active part observed at the next step."""
    idx, actions, observed = _active(log)
    where = {int(p): i for i, p in enumerate(idx)}
    if candidate not in where:
        raise ValueError(f"part {candidate} is not born")
    a_new = np.append(actions, where[candidate])
    parts, prob = exact_posterior(log, alpha, rates)
    n_act = len(idx)
    outcomes = np.array(list(itertools.product((0, 1), repeat=n_act)), dtype=np.int8)
    log_p_o_given_s = np.zeros((len(parts), len(outcomes)))
    for u, s in enumerate(parts):
        base = _log_evidence_given_s(s, actions, observed, rates)
        for j, o in enumerate(outcomes):
            obs_new = np.concatenate([observed, o[None]], axis=0)
            log_p_o_given_s[u, j] = _log_evidence_given_s(s, a_new, obs_new, rates) - base
    p_o = prob @ np.exp(log_p_o_given_s)
    joint = prob[:, None] * np.exp(log_p_o_given_s)
    mask = joint > 0
    ratio = np.log(np.exp(log_p_o_given_s)[mask]) - np.log(np.broadcast_to(p_o, joint.shape)[mask])
    return float((joint[mask] * ratio).sum())


def _quadrature(degrees: np.ndarray, rates: Rates | None) -> tuple[np.ndarray, np.ndarray]:
    """(G, 4) nodes and (G,) log weights integrating a polynomial of the given degree in each
    rate exactly against the Beta(1, 1) priors (tensor Gauss-Legendre on [0, 1]^4); fixed
    rates: the one node at them, weight 1."""
    if rates is not None:
        return rates.as_array()[None, :], np.zeros(1)
    axes, logw = [], []
    for d in degrees:
        x, w = np.polynomial.legendre.leggauss(int(d) // 2 + 1)
        axes.append((x + 1.0) / 2.0)
        logw.append(np.log(w / 2.0))
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 4)
    lw = sum(np.meshgrid(*logw, indexing="ij")).reshape(-1)
    return grid, lw


def _log_lik_given_theta(
    labels: np.ndarray, actions: np.ndarray, observed: np.ndarray, theta: np.ndarray
) -> np.ndarray:
    """(G,) log p(D | s, theta_g): given the rates every (object, step) movement bit is
    independent, so the likelihood is a product over objects and steps of two-term sums.
    observed (T, Na) in {1, 0, -1}; -1 is left out."""
    lt = np.log(theta)
    l1t = np.log1p(-theta)
    out = np.zeros(len(theta))
    for t in range(len(actions)):
        pushed = labels[actions[t]]
        o = observed[t]
        for k in range(int(labels.max()) + 1 if len(labels) else 0):
            members = labels == k
            n1 = int(np.sum(members & (o == 1)))
            n0 = int(np.sum(members & (o == 0)))
            moved = n1 * lt[:, 2] + n0 * l1t[:, 2]
            still = n1 * lt[:, 3] + n0 * l1t[:, 3]
            r = 0 if k == pushed else 1
            out += np.logaddexp(lt[:, r] + moved, l1t[:, r] + still)
    return out


def exact_outcome_model(
    log: InteractionLog,
    candidates: list[int] | np.ndarray,
    alpha: float = 1.0,
    rates: Rates | None = None,
    observable: np.ndarray | None = None,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """The exact joint of s and the next observation o after pushing each candidate.

    Returns (partitions of the active parts, (P,) p(s | D), (C, P, O) log p(o | s, a_c, D))
    over the O = 2^n outcomes of the n active parts that are `observable` (default: all
    active parts; outcome j's bit i is the i-th observable part). The rates are integrated
    by Gauss-Legendre quadrature, which is exact here: given s, the likelihood is a
    polynomial in each rate of degree at most the number of its Bernoulli factors.
    """
    idx, actions, observed = _active(log)
    where = {int(p): i for i, p in enumerate(idx)}
    cand = [int(c) for c in np.asarray(candidates, np.int64).reshape(-1)]
    for c in cand:
        if c not in where:
            raise ValueError(f"part {c} is not born")
    seen = np.ones(len(idx), bool) if observable is None else np.asarray(observable, bool)[idx]
    n_act, t_steps = len(idx), len(actions) + 1
    n_obs = int(np.sum(observed != -1)) + int(seen.sum())
    degrees = np.array([t_steps, max(n_act - 1, 0) * t_steps, n_obs, n_obs])
    theta, logq = _quadrature(degrees, rates)
    parts = list(enumerate_partitions(n_act))
    outcomes = np.array(list(itertools.product((0, 1), repeat=int(seen.sum()))), dtype=np.int8)
    full = -np.ones((len(outcomes), n_act), np.int8)
    full[:, seen] = outcomes
    lt, l1t = np.log(theta), np.log1p(-theta)
    log_ev = np.zeros(len(parts))
    log_p_o = np.zeros((len(cand), len(parts), len(outcomes)))
    for u, s in enumerate(parts):
        base = _log_lik_given_theta(s, actions, observed, theta) + logq  # (G,)
        log_ev[u] = logsumexp(base)
        n_k = int(s.max()) + 1
        # per object, its factor of the new step pushed (0) and not pushed (1): (K, 2, O, G)
        fac = np.zeros((n_k, 2, len(outcomes), len(theta)))
        for k in range(n_k):
            members = s == k
            n1 = ((full == 1) & members).sum(axis=1)[:, None]
            n0 = ((full == 0) & members).sum(axis=1)[:, None]
            moved = n1 * lt[None, :, 2] + n0 * l1t[None, :, 2]
            still = n1 * lt[None, :, 3] + n0 * l1t[None, :, 3]
            for r in (0, 1):
                fac[k, r] = np.logaddexp(lt[None, :, r] + moved, l1t[None, :, r] + still)
        not_pushed = fac[:, 1].sum(axis=0)
        for ci, c in enumerate(cand):
            k = s[where[c]]
            new = not_pushed - fac[k, 1] + fac[k, 0]
            log_p_o[ci, u] = logsumexp(new + base[None, :], axis=1) - log_ev[u]
    logp = np.array([log_prior(s, alpha) for s in parts]) + log_ev
    return parts, np.exp(logp - logsumexp(logp)), log_p_o


def mutual_information_of(prob: np.ndarray, log_p_o: np.ndarray) -> float:
    """I(s; o) in nats of a joint given as (P,) p(s) and (P, O) log p(o | s)."""
    log_marg = logsumexp(log_p_o, axis=0, b=prob[:, None])
    joint = prob[:, None] * np.exp(log_p_o)
    return float(np.sum(joint * (log_p_o - log_marg[None, :])))


def exact_mutual_informations(
    log: InteractionLog,
    candidates: list[int] | np.ndarray,
    alpha: float = 1.0,
    rates: Rates | None = None,
    observable: np.ndarray | None = None,
) -> np.ndarray:
    """(C,) I(s; o | a = c, D) in nats for each candidate, by quadrature over the rates
    (`exact_outcome_model`): equal to `exact_mutual_information` (which enumerates m) and far
    cheaper at 5-6 parts. `observable`: the parts the next observation sees (default all)."""
    _, prob, log_p_o = exact_outcome_model(log, candidates, alpha, rates, observable)
    return np.array([mutual_information_of(prob, lp) for lp in log_p_o])
