"""The Gibbs sampler against the exact posterior by enumeration of every partition and every m."""

import numpy as np
import pytest

from core.segmentation.exact import exact_pair_probabilities
from core.segmentation.gibbs import GibbsConfig, ShapePrior, VisualPrior, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.movement import Rates
from core.segmentation.visual import log_marginal, object_stats, shape_log_marginal

N = None  # JSON null: not seen

CASES = {
    # two objects, clean
    "clean": (4, [(0, [1, 1, 0, 0]), (2, [0, 0, 1, 1])], None),
    # missing observations and a contradiction
    "missing": (5, [(0, [1, 1, N, 0, 0]), (3, [0, 1, 0, 1, 1]), (1, [1, 1, N, N, 0])], None),
    # a part born after the first step
    "unborn": (4, [(0, [1, 1, 0, N]), (3, [0, 0, 1, 1])], [0, 0, 0, 1]),
    # no information but the prior
    "still": (3, [(0, [0, 0, 0])], None),
}


def make_log(n, steps, born=None, positions=None):
    return InteractionLog.from_json({
        "format": "nudge.interaction-log/1", "n_parts": n,
        "steps": [{"action": a, "observed": o} for a, o in steps],
        **({"born": born} if born else {}),
        **({"positions": positions} if positions else {}),
    })


@pytest.mark.parametrize("name", sorted(CASES))
def test_collapsed_sampler_matches_enumeration(name):
    n, steps, born = CASES[name]
    log = make_log(n, steps, born)
    exact = exact_pair_probabilities(log)
    post = sample_posterior(log, GibbsConfig(n_samples=20000, n_chains=4, burn_in=100),
                            np.random.default_rng(1))
    # 20k samples, thinned: Monte-Carlo standard error <= ~0.005 per pair
    assert np.abs(post.coassignment() - exact).max() < 0.025


def test_fixed_rates_match_enumeration():
    rates = Rates(0.9, 0.1, 0.95, 0.05)
    n, steps, born = CASES["missing"]
    log = make_log(n, steps, born)
    exact = exact_pair_probabilities(log, rates=rates)
    post = sample_posterior(log, GibbsConfig(n_samples=20000, fixed_rates=rates),
                            np.random.default_rng(2))
    assert np.abs(post.coassignment() - exact).max() < 0.025


def test_visual_likelihood_matches_enumeration():
    positions = [[0.0, 0.0, 0.02], [0.03, 0.01, 0.02], [0.2, 0.1, 0.02], [0.22, 0.12, 0.02],
                 [0.1, 0.05, 0.02]]
    log = make_log(5, [(0, [1, N, 0, 0, N]), (2, [0, 0, 1, N, 1])], positions=positions)
    prior = VisualPrior(sigma=0.03**2, v=0.2**2)
    xy = np.array(positions)[:, :2]
    xy = xy - xy.mean(axis=0)

    def vis(labels):
        return log_marginal(object_stats(xy, list(labels)), prior.sigma, prior.v)

    exact = exact_pair_probabilities(log, visual_log_lik=vis)
    post = sample_posterior(log, GibbsConfig(n_samples=20000), np.random.default_rng(3),
                            visual=prior)
    assert np.abs(post.coassignment() - exact).max() < 0.025
    # and the clue matters here: without it the answer is measurably different
    assert np.abs(exact - exact_pair_probabilities(log)).max() > 0.1


@pytest.mark.parametrize("clue", ["compact", "shape"])
def test_a_weighted_clue_in_the_sampler_matches_enumeration(clue):
    # The clue's log-likelihood times 0.4: the sampler gives the enumerated posterior of the
    # weighted model, which lies between the blind and the full-weight one.
    positions = [[0.0, 0.0, 0.02], [0.03, 0.01, 0.02], [0.2, 0.1, 0.02], [0.22, 0.12, 0.02],
                 [0.1, 0.05, 0.02]]
    log = make_log(5, [(0, [1, N, 0, 0, N]), (2, [0, 0, 1, N, 1])], positions=positions)
    xy = np.array(positions)[:, :2]
    xy = xy - xy.mean(axis=0)
    if clue == "compact":
        full, weighted = VisualPrior(0.03**2, 0.2**2), VisualPrior(0.03**2, 0.2**2, weight=0.4)

        def vis(labels):
            return log_marginal(object_stats(xy, list(labels)), full.sigma, full.v)
    else:
        full, weighted = ShapePrior(0.2, 3.0, 1e-3), ShapePrior(0.2, 3.0, 1e-3, weight=0.4)

        def vis(labels):
            labels = np.asarray(labels)
            return sum(shape_log_marginal(xy[labels == k], full) for k in np.unique(labels))

    exact = exact_pair_probabilities(log, visual_log_lik=lambda s: 0.4 * vis(s))
    post = sample_posterior(log, GibbsConfig(n_samples=20000), np.random.default_rng(4),
                            visual=weighted)
    assert np.abs(post.coassignment() - exact).max() < 0.025
    at_full = exact_pair_probabilities(log, visual_log_lik=vis)
    assert np.abs(exact - at_full).max() > 0.05


def test_shape_clue_in_the_sampler_matches_enumeration():
    # Two long objects side by side: the compact clue would cut each in two; the shape clue,
    # in the sampler, gives exactly the enumerated posterior.
    positions = [[0.0, 0.0, 0.02], [0.1, 0.0, 0.02], [0.2, 0.0, 0.02],
                 [0.0, 0.06, 0.02], [0.2, 0.06, 0.02]]
    log = make_log(5, [(0, [1, N, 1, 0, N]), (3, [0, 0, N, 1, 1])], positions=positions)
    prior = ShapePrior(k0=0.2, nu0=3.0, psi=1e-3)
    xy = np.array(positions)[:, :2]
    xy = xy - xy.mean(axis=0)

    def vis(labels):
        labels = np.asarray(labels)
        return sum(shape_log_marginal(xy[labels == k], prior) for k in np.unique(labels))

    exact = exact_pair_probabilities(log, visual_log_lik=vis)
    post = sample_posterior(log, GibbsConfig(n_samples=20000), np.random.default_rng(5),
                            visual=prior)
    assert np.abs(post.coassignment() - exact).max() < 0.025
    assert np.abs(exact - exact_pair_probabilities(log)).max() > 0.05


def test_same_seed_same_samples():
    log = make_log(*CASES["missing"])
    cfg = GibbsConfig(n_samples=200)
    a = sample_posterior(log, cfg, np.random.default_rng(7))
    b = sample_posterior(log, cfg, np.random.default_rng(7))
    c = sample_posterior(log, cfg, np.random.default_rng(8))
    assert np.array_equal(a.labels, b.labels)
    assert not np.array_equal(a.labels, c.labels)


def test_unborn_parts_are_singletons_and_inactive():
    log = make_log(*CASES["unborn"]).prefix(0)  # part 3 exists only after one step
    post = sample_posterior(log, GibbsConfig(n_samples=100), np.random.default_rng(0))
    assert not post.active[3]
    co = post.coassignment()
    assert co[3, :3].max() == 0.0 and co[3, 3] == 1.0


def test_large_scene_burns_in_from_singletons():
    # 40 parts of 8 objects, each pushed twice, clean: the posterior mass is on the truth
    rng = np.random.default_rng(0)
    truth = np.repeat(np.arange(8), 5)
    steps = []
    for t in range(16):
        obj = t % 8
        moved = (truth == obj).astype(int)
        steps.append((int(rng.choice(np.flatnonzero(truth == obj))), moved.tolist()))
    log = make_log(40, steps)
    post = sample_posterior(log, GibbsConfig(n_samples=100), np.random.default_rng(1))
    assert np.array_equal(post.consensus(), truth)


def test_map_rates_are_canonical():
    n, steps, born = CASES["clean"]
    log = make_log(n, steps * 3, born)
    rates = sample_posterior(log, GibbsConfig(n_samples=400), np.random.default_rng(0)).map_rates()
    # canonical: a pushed object moves more often than an unpushed one, the observation agrees
    assert rates.theta_p > rates.theta_np
    assert rates.theta_m > rates.theta_nm


def test_parts_born_after_pushes_are_left_out_of_the_visual_term():
    # part 4 first appears after the first push, where its object was pushed to: its position
    # is no clue to the starting arrangement
    positions = [[0.0, 0.0, 0.02], [0.03, 0.01, 0.02], [0.2, 0.1, 0.02], [0.22, 0.12, 0.02],
                 [0.1, 0.05, 0.02]]
    log = make_log(5, [(0, [1, N, 0, 0, N]), (2, [0, 0, 1, N, 1])], born=[0, 0, 0, 0, 1],
                   positions=positions)
    prior = VisualPrior(sigma=0.03**2, v=0.2**2)
    xy = np.array(positions)[:4, :2]
    xy = xy - xy.mean(axis=0)

    def vis(labels):
        return log_marginal(object_stats(xy, list(labels[:4])), prior.sigma, prior.v)

    exact = exact_pair_probabilities(log, visual_log_lik=vis)
    post = sample_posterior(log, GibbsConfig(n_samples=20000), np.random.default_rng(4),
                            visual=prior)
    assert np.abs(post.coassignment() - exact).max() < 0.025
