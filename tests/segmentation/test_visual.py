"""The spatial likelihood: closed form against numerical integration, learning recovers truth."""

import numpy as np
import pytest
from scipy import integrate
from scipy.optimize import approx_fprime
from scipy.special import gammaln
from scipy.stats import invwishart, norm

from core.segmentation.gibbs import GibbsConfig, ShapePrior, VisualPrior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.visual import (
    _objective,
    builtin_prior,
    calibrate_weight,
    learn_prior,
    learn_shape_prior,
    load_prior,
    log_marginal,
    object_stats,
    pair_log_score,
    save_prior,
    shape_log_marginal,
)


def test_closed_form_matches_numerical_integration():
    xy = np.array([[0.02, -0.01], [0.05, 0.01], [0.03, 0.04]])
    sigma, v = 0.02**2, 0.05**2
    closed = log_marginal(object_stats(xy, [0, 0, 0]), sigma, v)
    # phi integrated per coordinate (the coordinates are independent)
    total = 0.0
    for d in range(2):
        def f(phi, d=d):
            return np.prod(norm.pdf(xy[:, d], phi, np.sqrt(sigma))) * norm.pdf(phi, 0, np.sqrt(v))
        val, _ = integrate.quad(f, -1, 1, points=[xy[:, d].mean()], epsabs=0, epsrel=1e-10)
        total += np.log(val)
    assert np.isclose(closed, total, rtol=1e-7)


def test_gradient_is_exact():
    rng = np.random.default_rng(0)
    n = np.array([3.0, 5.0, 1.0])
    s2 = rng.uniform(0, 0.01, 3)
    q = s2 / n + rng.uniform(0.001, 0.01, 3)
    theta = np.log([0.001, 0.01])
    _, grad = _objective(theta, n, s2, q)
    num = approx_fprime(theta, lambda t: _objective(t, n, s2, q)[0], 1e-7)
    assert np.allclose(grad, num, rtol=1e-4, atol=1e-4)


def test_learning_recovers_the_generating_values():
    rng = np.random.default_rng(1)
    sigma, v = 0.03**2, 0.15**2
    scenes = []
    for _ in range(60):
        labels = np.repeat(np.arange(4), 6)
        phi = rng.normal(0, np.sqrt(v), (4, 2))
        xy = phi[labels] + rng.normal(0, np.sqrt(sigma), (24, 2))
        scenes.append((xy, labels.tolist()))
    prior = learn_prior(scenes)
    assert abs(np.log(prior.sigma / sigma)) < 0.15
    assert abs(np.log(prior.v / v)) < 0.3


def test_builtin_prior_is_deterministic_and_saved_priors_round_trip(tmp_path):
    a, b = builtin_prior(), builtin_prior()
    assert a == b and a.sigma < a.v
    save_prior(a, tmp_path / "p.json", scenes=20)
    assert load_prior(tmp_path / "p.json") == a
    (tmp_path / "bad.json").write_text('{"format": "nudge.visual-prior/1", "sigma": -1, "v": 1}')
    try:
        load_prior(tmp_path / "bad.json")
    except ValueError as exc:
        assert "positive" in str(exc)
    else:
        raise AssertionError("a negative sigma was accepted")


def test_learning_from_labelled_logs_skips_unusable_ones():
    from core.segmentation.interaction_log import InteractionLog
    from core.segmentation.synthetic import SyntheticConfig, SyntheticScene
    from core.segmentation.visual import learn_prior_from_logs

    logs = [SyntheticScene(SyntheticConfig(), np.random.default_rng(s)).log() for s in range(5)]
    bare = InteractionLog(3, np.zeros(0, np.int64), np.zeros((0, 3), np.int8))
    prior, used = learn_prior_from_logs(logs + [bare])
    assert used == 5 and prior.sigma < prior.v
    try:
        learn_prior_from_logs([bare])
    except ValueError as exc:
        assert "no labelled scene" in str(exc)
    else:
        raise AssertionError("learning from nothing succeeded")


def test_with_the_clue_mi_prefers_the_ambiguous_cluster():
    from core.segmentation.gibbs import GibbsConfig, VisualPrior, sample_posterior
    from core.segmentation.interaction_log import InteractionLog
    from core.segmentation.movement import Rates
    from core.segmentation.mutual_information import mutual_information

    # three touching objects of two parts each, and one object standing 40 cm away
    cluster = [[0.50, 0.00], [0.52, 0.01], [0.55, 0.03], [0.57, 0.02], [0.53, 0.06], [0.51, 0.05]]
    far = [[0.50, 0.40], [0.52, 0.41]]
    positions = np.array([[x, y, 0.02] for x, y in cluster + far])
    log = InteractionLog(8, np.zeros(0, np.int64), np.zeros((0, 8), np.int8), positions=positions)
    prior = VisualPrior(sigma=0.02**2, v=0.2**2)
    config = GibbsConfig(n_samples=2000, fixed_rates=Rates(0.9, 0.1, 0.95, 0.02))
    rng = np.random.default_rng(0)
    seen = sample_posterior(log, config, rng, visual=prior)
    mi = mutual_information(seen, np.arange(8), rng, n_obs=400, n_seg=400)
    assert mi[:6].min() > mi[6:].max()
    # the clue is what makes the difference: blind, the isolated parts are no better known
    blind = sample_posterior(log, config, rng)
    mi_blind = mutual_information(blind, np.arange(8), rng, n_obs=400, n_seg=400)
    assert mi_blind[6:].mean() > mi[6:].mean()


# ---- the per-object shape clue (normal-inverse-Wishart) ---------------------------------


def _student_t_logpdf(x, mu, scale, df):
    """Bivariate Student-t log density (location mu, scale matrix, df)."""
    d = 2
    diff = x - mu
    maha = diff @ np.linalg.solve(scale, diff)
    return (gammaln((df + d) / 2) - gammaln(df / 2) - d / 2 * np.log(df * np.pi)
            - 0.5 * np.linalg.slogdet(scale)[1] - (df + d) / 2 * np.log1p(maha / df))


def test_shape_marginal_is_the_chain_of_its_predictives():
    # The closed form against an independent route: p(x_1..x_n) = prod p(x_i | x_<i), each
    # a Student-t from the updated normal-inverse-Wishart.
    rng = np.random.default_rng(4)
    xy = rng.normal(0, 0.05, (6, 2)) * [1.0, 0.3]
    prior = ShapePrior(k0=0.2, nu0=3.5, psi=2e-3)
    total = 0.0
    for i in range(len(xy)):
        seen = xy[:i]
        n = len(seen)
        kn, nun = prior.k0 + n, prior.nu0 + n
        s = seen.sum(axis=0)
        psin = prior.psi * np.eye(2) + seen.T @ seen - np.outer(s, s) / kn
        mu = s / kn
        df = nun - 1
        total += _student_t_logpdf(xy[i], mu, psin * (kn + 1) / (kn * df), df)
    assert np.isclose(shape_log_marginal(xy, prior), total, rtol=1e-9)


def test_shape_learning_recovers_the_generating_values():
    rng = np.random.default_rng(6)
    k0, nu0, psi = 0.3, 6.0, 4e-3
    scenes = []
    for _ in range(80):
        labels = np.repeat(np.arange(4), 8)
        xy = np.zeros((32, 2))
        for k in range(4):
            cov = invwishart.rvs(df=nu0, scale=psi * np.eye(2), random_state=rng)
            mu = rng.multivariate_normal(np.zeros(2), cov / k0)
            xy[labels == k] = rng.multivariate_normal(mu, cov, 8)
        scenes.append((xy, labels.tolist()))
    got = learn_shape_prior(scenes)
    assert abs(np.log(got.k0 / k0)) < 0.3
    assert abs(np.log(got.nu0 / nu0)) < 0.3
    assert abs(np.log(got.psi / psi)) < 0.3
    with pytest.raises(ValueError):
        ShapePrior(k0=0.3, nu0=1.0, psi=1e-3)


def _labelled_log(rng, truthful):
    """Three objects of three parts each, in three tight groups on the table, two pushes
    that move one object each; the labels are the groups (`truthful`) or cut across them."""
    centres = np.array([[0.0, 0.0], [0.15, 0.0], [0.0, 0.15]])
    group = np.repeat(np.arange(3), 3)
    xy = centres[group] + rng.normal(0, 0.01, (9, 2))
    labels = group if truthful else np.tile(np.arange(3), 3)
    steps = []
    for k in (0, 1):
        steps.append({"action": int(np.flatnonzero(labels == k)[0]),
                      "observed": [int(x) for x in (labels == k)]})
    return InteractionLog.from_json({
        "format": "nudge.interaction-log/1", "n_parts": 9, "steps": steps,
        "positions": np.c_[xy, np.full(9, 0.02)].tolist(), "ground_truth": labels.tolist()})


def test_calibrated_weight_follows_how_well_positions_tell_objects_apart():
    """Where the labelled objects are the spatial groups the clue at full weight scores best;
    where the objects cut across the groups (the clue misleads) the smallest weight does.
    Every weight is scored, and the pair score rewards confident right answers."""
    prior = VisualPrior(sigma=0.01**2, v=0.1**2)
    cfg = GibbsConfig(n_samples=300)
    rng = np.random.default_rng(0)
    good = [_labelled_log(rng, True) for _ in range(3)]
    bad = [_labelled_log(rng, False) for _ in range(3)]
    weights = (0.25, 0.5, 1.0)
    p_good, s_good = calibrate_weight(prior, good, np.random.default_rng(1), weights=weights,
                                      every=1, config=cfg)
    p_bad, s_bad = calibrate_weight(prior, bad, np.random.default_rng(1), weights=weights,
                                    every=1, config=cfg)
    assert sorted(s_good) == list(weights) and p_good.weight == 1.0
    assert p_bad.weight == 0.25 and s_bad[0.25] > s_bad[1.0]
    assert (p_good.sigma, p_good.v) == (prior.sigma, prior.v)
    lab = [0, 0, 1, None]
    C = np.array([[1, 0.9, 0.2, 0.5], [0.9, 1, 0.1, 0.5], [0.2, 0.1, 1, 0.5],
                  [0.5, 0.5, 0.5, 1]])
    score, n = pair_log_score(C, lab, np.ones(4, bool))
    assert n == 3 and np.isclose(score, np.log(0.9) + np.log(0.8) + np.log(0.9))
    with pytest.raises(ValueError):
        calibrate_weight(prior, [], np.random.default_rng(0))


def test_prior_file_keeps_the_weight(tmp_path):
    p = tmp_path / "prior.json"
    save_prior(VisualPrior(0.002, 0.006, weight=0.5), p)
    assert load_prior(p) == VisualPrior(0.002, 0.006, weight=0.5)
    save_prior(ShapePrior(0.2, 9.0, 0.01, weight=0.35), p)
    assert load_prior(p).weight == 0.35
    p.write_text('{"format": "nudge.visual-prior/1", "sigma": 0.002, "v": 0.006}')
    assert load_prior(p).weight == 1.0
    for bad in ('"x"', "0", "-1", "11"):
        p.write_text('{"format": "nudge.visual-prior/1", "sigma": 0.002, "v": 0.006, '
                     f'"weight": {bad}}}')
        with pytest.raises(ValueError, match="weight"):
            load_prior(p)
    with pytest.raises(ValueError):
        VisualPrior(0.002, 0.006, weight=0.0)
