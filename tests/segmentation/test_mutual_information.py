"""Mutual information of a push against the exact value by enumeration."""

import numpy as np
import pytest

from core.segmentation.exact import exact_mutual_information
from core.segmentation.gibbs import GibbsConfig, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.movement import Rates
from core.segmentation.mutual_information import mutual_information
from core.segmentation.policy import random_push, rank_pushes

N = None


def make_log(n, steps):
    return InteractionLog.from_json({
        "format": "nudge.interaction-log/1", "n_parts": n,
        "steps": [{"action": a, "observed": o} for a, o in steps],
    })


LOGS = [
    make_log(4, [(0, [1, 1, 0, 0]), (2, [0, 0, 1, N])]),
    make_log(3, [(0, [1, 0, 0])]),
    make_log(4, [(1, [1, 1, 1, 0]), (3, [0, N, 1, 1])]),
]


@pytest.mark.parametrize("case", range(len(LOGS)))
def test_collapsed_mi_within_003_nats_of_exact(case):
    log = LOGS[case]
    rng = np.random.default_rng(case)
    post = sample_posterior(log, GibbsConfig(n_samples=4000), rng)
    est = mutual_information(post, np.arange(log.n_parts), rng, n_obs=4000, n_seg=4000)
    exact = np.array([exact_mutual_information(log, c) for c in range(log.n_parts)])
    assert np.abs(est - exact).max() < 0.03


def test_fixed_rates_mi_matches_exact():
    rates = Rates(0.9, 0.1, 0.95, 0.05)
    log = LOGS[0]
    rng = np.random.default_rng(5)
    post = sample_posterior(log, GibbsConfig(n_samples=4000, fixed_rates=rates), rng)
    est = mutual_information(post, np.arange(4), rng, n_obs=4000, n_seg=4000)
    exact = np.array([exact_mutual_information(log, c, rates=rates) for c in range(4)])
    assert np.abs(est - exact).max() < 0.03


def test_mi_prefers_the_ambiguous_part():
    # parts 0-1 moved together twice (settled); 2 and 3 never moved: pushing 2 or 3 tells more
    log = make_log(4, [(0, [1, 1, 0, 0]), (1, [1, 1, 0, 0])])
    rng = np.random.default_rng(0)
    post = sample_posterior(log, GibbsConfig(n_samples=2000), rng)
    ranked = rank_pushes(post, log, [0, 1, 2, 3], rng, n_obs=2000, n_seg=2000)
    assert {ranked[0].part, ranked[1].part} == {2, 3}
    assert ranked[0].gain >= ranked[-1].gain


def test_candidates_must_exist():
    post = sample_posterior(LOGS[1], GibbsConfig(n_samples=50), np.random.default_rng(0))
    with pytest.raises(ValueError):
        mutual_information(post, [5], np.random.default_rng(0))
    with pytest.raises(ValueError):
        random_push([], np.random.default_rng(0))


def test_parts_that_will_not_be_seen_carry_no_information():
    from core.segmentation.policy import expected_observable

    # part 3 was never seen: where it belongs is the open question
    log = make_log(4, [(0, [1, 1, 0, None]), (2, [0, 0, 1, None]), (0, [1, 1, 0, None])])
    assert expected_observable(log).tolist() == [True, True, True, False]
    rng = np.random.default_rng(0)
    post = sample_posterior(log, GibbsConfig(n_samples=2000), rng)
    none = mutual_information(post, [0, 2], rng, n_obs=500, n_seg=500, observable=np.zeros(4, bool))
    assert np.allclose(none, 0.0)
    all_seen = mutual_information(post, [2], rng, n_obs=2000, n_seg=2000)
    fewer = mutual_information(post, [2], rng, n_obs=2000, n_seg=2000,
                               observable=expected_observable(log))
    # if it will not be seen next either, a push tells little
    assert fewer[0] < 0.75 * all_seen[0]
    with pytest.raises(ValueError):
        mutual_information(post, [2], rng, observable=np.ones(3, bool))
