"""Mutual information of a push against the exact value, at the dashboard's settings.

The exact value comes from enumerating every segmentation and outcome
(`core.segmentation.exact`). The calibration check (relative error and the regret of the
chosen push, at 200 posterior samples and J = K = 100) is shown to tell a good estimate from
bad ones: a constant, observations scored by the very rates that generated them, and the
paper's nested form all fail it.
"""

import numpy as np
import pytest

import core.segmentation.mutual_information as mi
from core.segmentation.belief import STREAM_MI, STREAM_POSTERIOR, belief, stream
from core.segmentation.exact import exact_mutual_information, exact_mutual_informations
from core.segmentation.gibbs import GibbsConfig, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.movement import Rates
from core.segmentation.mutual_information import estimate_mutual_information, mutual_information
from core.segmentation.policy import (
    RankedPush,
    expected_observable,
    random_push,
    rank_pushes,
    should_stop,
    stop_decision,
)

N = None
RATES = Rates(0.85, 0.05, 0.95, 0.03)
SAMPLES, SEEDS = 200, 6  # the dashboard's posterior samples; J = K = 100 are the defaults


def make_log(n, steps):
    return InteractionLog.from_json({
        "format": "nudge.interaction-log/1", "n_parts": n,
        "steps": [{"action": a, "observed": o} for a, o in steps],
    })


def model_log(seed, n, t, k):
    """t random pushes on n parts of k objects, outcomes drawn from the model with RATES."""
    rng = np.random.default_rng(seed)
    truth = np.sort(rng.integers(0, k, n))
    th = RATES.as_array()
    actions = rng.integers(0, n, t)
    obs = np.zeros((t, n), np.int8)
    for s in range(t):
        moved = rng.random(k) < np.where(np.arange(k) == truth[actions[s]], th[0], th[1])
        obs[s] = rng.random(n) < np.where(moved[truth], th[2], th[3])
    return InteractionLog(n, actions.astype(np.int64), obs)


# (log, fixed rates or None): exact MI from 0.01 to 1.4 nats
CASES = [
    (make_log(3, [(0, [1, 0, 0])]), None),  # ~0.013
    (make_log(4, [(0, [1, 1, 0, 0]), (2, [0, 0, 1, N])]), None),  # ~0.03
    (make_log(4, [(0, [1, 1, 0, 0]), (2, [0, 0, 1, 1]), (0, [1, 1, 0, 0])]), None),  # ~0.12
    # 0-1 settled, 2-3 open: 0.03 against 0.25, part 0 is a poor push
    (make_log(4, [(0, [1, 1, 0, 0]), (1, [1, 1, 0, 0]), (0, [1, 1, 0, 0]),
                  (1, [1, 1, 0, 0]), (0, [1, 1, 0, 0])]), None),
    # fixed rates (Sec. IV-C), pushes that differ: 0.07-0.39, 0.08-0.74, 0.41-0.84
    (model_log(0, 6, 2, 3), RATES),
    (model_log(0, 5, 2, 2), RATES),
    (model_log(1, 6, 3, 2), RATES),
    (make_log(5, []), RATES),  # ~1.4
]


@pytest.fixture(scope="module")
def exact_values():
    return [exact_mutual_informations(log, range(log.n_parts), rates=rates,
                                      observable=expected_observable(log))
            for log, rates in CASES]


def dashboard_estimate(log, rates, seed, **kwargs):
    """(N,) gains of every part as the dashboard ranks them (its seed streams)."""
    t = log.n_steps
    post = sample_posterior(log, GibbsConfig(n_samples=SAMPLES, fixed_rates=rates),
                            stream(seed, STREAM_POSTERIOR, t))
    ranked = rank_pushes(post, log, np.arange(log.n_parts), stream(seed, STREAM_MI, t),
                         **kwargs)
    gains, ses = np.zeros(log.n_parts), np.zeros(log.n_parts)
    for r in ranked:
        gains[r.part], ses[r.part] = r.gain, r.se
    return gains, ses


def calibration(estimate, exact_values):
    """Relative error (sum |est - exact| / sum exact over the candidates) and the regret of the
    chosen push (its exact MI short of the best's, over the best's): each averaged over cases
    and seeds, and the worst case's mean relative error."""
    rel, regret, worst = [], [], 0.0
    for (log, rates), ex in zip(CASES, exact_values, strict=True):
        case_rel = []
        for seed in range(SEEDS):
            g = np.asarray(estimate(log, rates, seed), float)
            case_rel.append(np.abs(g - ex).sum() / ex.sum())
            chosen = int(np.argmax(g))  # the ranking's first: ties to the lower part id
            regret.append((ex.max() - ex[chosen]) / ex.max())
        rel.extend(case_rel)
        worst = max(worst, float(np.mean(case_rel)))
    return float(np.mean(rel)), float(np.mean(regret)), worst


def passes(rel, regret, worst):
    # the targets (relative error <= 15%, regret <= 5%), and no case far off
    return rel <= 0.15 and regret <= 0.05 and worst <= 0.3


def test_exact_cases_span_small_and_large_information(exact_values):
    top = [float(ex.max()) for ex in exact_values]
    assert min(top) < 0.02 and max(top) > 1.0
    # and cases where the pushes differ, so a ranking can be wrong
    assert sum(float(ex.max() - ex.min()) / float(ex.max()) > 0.3 for ex in exact_values) >= 3


def test_calibrated_at_the_dashboard_settings(exact_values):
    rel, regret, worst = calibration(lambda *a: dashboard_estimate(*a)[0], exact_values)
    assert passes(rel, regret, worst), (rel, regret, worst)


def test_a_constant_fails_the_check(exact_values):
    every = np.concatenate(exact_values)
    for c in (0.0, float(np.median(every)), float(np.mean(every)), float(every.max())):
        rel, regret, worst = calibration(lambda log, rates, seed, c=c: np.full(log.n_parts, c),
                                         exact_values)
        assert not passes(rel, regret, worst), c


def test_scoring_with_the_generating_rates_fails_the_check(exact_values, monkeypatch):
    # one rate draw per segmentation that both makes each observation and scores it: the
    # observation looks likelier under its own segmentation than it is
    draws = mi._rate_draws
    state = {}

    def same_draws(*args, **kwargs):
        if "scoring" not in state:
            state["scoring"] = draws(*args, **kwargs)
            return state["scoring"]
        return state.pop("scoring")

    monkeypatch.setattr(mi, "_rate_draws", same_draws)
    rel, regret, worst = calibration(_same_rates, exact_values)
    assert not passes(rel, regret, worst), (rel, regret, worst)


def _same_rates(log, rates, seed):
    t = log.n_steps
    post = sample_posterior(log, GibbsConfig(n_samples=SAMPLES, fixed_rates=rates),
                            stream(seed, STREAM_POSTERIOR, t))
    return mutual_information(post, np.arange(log.n_parts), stream(seed, STREAM_MI, t),
                              n_rates=1, observable=expected_observable(log))


def test_the_papers_nested_form_fails_the_check_at_200_samples(exact_values):
    rel, regret, worst = calibration(
        lambda *a: dashboard_estimate(*a, estimator="nested")[0], exact_values)
    assert not passes(rel, regret, worst), (rel, regret, worst)


def test_standard_error_matches_the_spread_across_seeds():
    ratios = []
    for log, rates in CASES[1:7]:
        runs = [dashboard_estimate(log, rates, 100 + s) for s in range(12)]
        gains = np.array([g for g, _ in runs])
        ses = np.array([s for _, s in runs])
        ratios.extend(ses.mean(axis=0) / gains.std(axis=0, ddof=1))
    # the SE holds the posterior samples' noise too (without it the ratio is ~0.5-0.7)
    assert 0.7 < np.median(ratios) < 1.5, np.median(ratios)


@pytest.mark.parametrize("rates", [None, Rates(0.9, 0.1, 0.95, 0.05)])
def test_quadrature_equals_enumeration(rates):
    for log in (CASES[0][0], CASES[1][0], make_log(4, [(1, [1, 1, 1, 0]), (3, [0, N, 1, 1])])):
        fast = exact_mutual_informations(log, range(log.n_parts), rates=rates)
        slow = [exact_mutual_information(log, c, rates=rates) for c in range(log.n_parts)]
        assert np.allclose(fast, slow, rtol=1e-9, atol=1e-12)


def test_mi_prefers_the_ambiguous_part():
    # parts 0-1 moved together twice (settled); 2 and 3 never moved: pushing 2 or 3 tells more
    log = make_log(4, [(0, [1, 1, 0, 0]), (1, [1, 1, 0, 0])])
    rng = np.random.default_rng(0)
    post = sample_posterior(log, GibbsConfig(n_samples=2000), rng)
    ranked = rank_pushes(post, log, [0, 1, 2, 3], rng)
    assert {ranked[0].part, ranked[1].part} == {2, 3}  # exact: 0.076 against 0.064
    assert ranked[0].gain > ranked[-1].gain


def test_candidates_must_exist():
    post = sample_posterior(CASES[0][0], GibbsConfig(n_samples=50), np.random.default_rng(0))
    with pytest.raises(ValueError):
        mutual_information(post, [5], np.random.default_rng(0))
    with pytest.raises(ValueError):
        estimate_mutual_information(post, [0], np.random.default_rng(0), estimator="other")
    with pytest.raises(ValueError):
        random_push([], np.random.default_rng(0))


def test_parts_that_will_not_be_seen_carry_no_information():
    # part 3 was never seen: where it belongs is the open question
    log = make_log(4, [(0, [1, 1, 0, None]), (2, [0, 0, 1, None]), (0, [1, 1, 0, None])])
    assert expected_observable(log).tolist() == [True, True, True, False]
    rng = np.random.default_rng(0)
    post = sample_posterior(log, GibbsConfig(n_samples=2000), rng)
    none = estimate_mutual_information(post, [0, 2], rng, observable=np.zeros(4, bool))
    assert np.allclose(none.gain, 0.0) and np.allclose(none.se, 0.0)
    all_seen = mutual_information(post, [2], rng, n_obs=2000, n_seg=2000)
    fewer = mutual_information(post, [2], rng, n_obs=2000, n_seg=2000,
                               observable=expected_observable(log))
    exact_fewer = exact_mutual_informations(log, [2], observable=expected_observable(log))
    # if it will not be seen next either, a push tells little
    assert fewer[0] < 0.75 * all_seen[0]
    assert abs(fewer[0] - exact_fewer[0]) < 0.15 * exact_fewer[0]
    with pytest.raises(ValueError):
        mutual_information(post, [2], rng, observable=np.ones(3, bool))


def test_parts_the_latest_observation_did_not_find_are_not_counted_on():
    # a rescan logs no row: the last row (the push before it) saw parts 0-2, and the rescan
    # found 0 and 2 only (part 1's object was moved away by hand)
    log = make_log(4, [(0, [1, 1, 0, None]), (2, [0, 0, 1, None])])
    assert expected_observable(log).tolist() == [True, True, True, False]
    assert expected_observable(log, np.array([True, False, True, True])).tolist() == [
        True, False, True, False]
    assert expected_observable(log, np.array([True, True])).tolist() == [True, True, False, False]
    rng = np.random.default_rng(0)
    post = sample_posterior(log, GibbsConfig(n_samples=400), rng)
    found = np.array([True, False, True, True])
    ranked = rank_pushes(post, log, [0, 2], np.random.default_rng(1), found=found)
    # the ranking is the one with part 1 left out of the outcome, not the log's rule alone
    est = estimate_mutual_information(post, [0, 2], np.random.default_rng(1),
                                      observable=expected_observable(log, found))
    est_log = estimate_mutual_information(post, [0, 2], np.random.default_rng(1),
                                          observable=expected_observable(log))
    by_part = {r.part: r.gain for r in ranked}
    assert [by_part[0], by_part[2]] == pytest.approx(list(est.gain))
    assert not np.allclose(est.gain, est_log.gain)


def test_belief_reports_a_standard_error_per_ranked_part():
    log = CASES[2][0]
    b = belief(log, seed=3, samples=SAMPLES, candidates=[0, 1, 2, 3])
    assert [p for p, _ in b.gains] and set(b.gain_se) == {p for p, _ in b.gains}
    assert all(np.isfinite(v) and v > 0 for v in b.gain_se.values())
    assert all(isinstance(p, int) and isinstance(g, float) for p, g in b.gains)


def test_stopping_rule_compares_gain_plus_two_standard_errors():
    ranked = [RankedPush(3, 0.04, 0.01), RankedPush(1, 0.02, 0.02)]
    # 0.04 + 2 * 0.01 = 0.06 and 0.02 + 2 * 0.02 = 0.06
    assert not should_stop(ranked, 0.05)
    assert should_stop(ranked, 0.07)
    assert should_stop(ranked, 0.05, z=0.0)
    d = stop_decision(ranked, 0.07)
    assert (d.done, d.part, d.gain, d.se) == (True, 3, 0.04, 0.01)
    assert d.bound == pytest.approx(0.06)
    assert should_stop([], 0.1)  # nothing left to push
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            should_stop(ranked, bad)


def test_stopping_rule_on_a_settled_and_an_open_scene():
    open_log = make_log(4, [(0, [1, 1, 0, 0])])
    settled = make_log(4, [(a, [1, 1, 0, 0] if a < 2 else [0, 0, 1, 1]) for a in
                           (0, 2, 1, 3, 0, 2, 1, 3, 0, 2, 1, 3)])
    verdict = {}
    for name, log in (("open", open_log), ("settled", settled)):
        post = sample_posterior(log, GibbsConfig(n_samples=SAMPLES), np.random.default_rng(1))
        ranked = rank_pushes(post, log, range(4), np.random.default_rng(2))
        verdict[name] = should_stop(ranked, 0.02)
    assert verdict == {"open": False, "settled": True}
