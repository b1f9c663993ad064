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
