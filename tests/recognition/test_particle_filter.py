"""The recognition particle filter (Alg. 1) against an exact grid Bayes filter, and its
resampling edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from core.recognition import particle_filter as pf
from core.recognition import planners
from core.recognition.view_map import MapGrid, ViewMaps
from core.recognition.view_sphere import ViewRegion, angle_between

REGION = ViewRegion(30.0, 60.0, 140.0, 270.0)
GRID = MapGrid(REGION, step_deg=10.0, margin_deg=0.0)


def band_maps(codes: np.ndarray) -> ViewMaps:
    """Maps whose feature depends only on the azimuth cell: codes (K, n_az) -> one-hot-ish
    2-D features [cos, sin] of code * 90 degrees, learned everywhere."""
    k, n_az = codes.shape
    assert n_az == GRID.n_az
    ang = np.radians(codes * 90.0)
    f = np.stack([np.cos(ang), np.sin(ang)], axis=-1).astype(np.float32)  # (K, n_az, 2)
    feats = np.repeat(f[:, None, :, :], GRID.n_el, axis=1)
    return ViewMaps(GRID, feats, np.ones((k, GRID.n_el, n_az), bool))


def exact_object_posterior(maps: ViewMaps, zs: list[np.ndarray], actions: list[np.ndarray],
                           sigma: float) -> np.ndarray:
    """P(object | z_0..T) by brute force: the initial azimuth on a 0.01-degree grid over the
    region (the prior is uniform in azimuth, independent of elevation; features depend on
    azimuth only), moved deterministically by the actions."""
    az0 = REGION.az_min + (np.arange(13000) + 0.5) * 0.01
    el = np.full_like(az0, 45.0)
    out = []
    for k in range(maps.n_objects):
        ll = np.zeros_like(az0)
        shift = 0.0
        for t, z in enumerate(zs):
            if t > 0:
                shift += actions[t - 1][1]
            exp, _ = maps.lookup(np.full(len(az0), k), np.stack([el, az0 + shift], axis=1))
            ll += -0.5 * np.sum((exp - z) ** 2, axis=1) / sigma**2
        out.append(logsumexp(ll) - np.log(len(az0)))
    out = np.asarray(out)
    return np.exp(out - logsumexp(out))


def test_filter_matches_exact_grid_bayes_filter() -> None:
    rng = np.random.default_rng(5)
    codes = np.zeros((3, GRID.n_az))
    # Random codes on the azimuth cells around the region (140..270 degrees) and beyond.
    codes[:, 13:29] = np.random.default_rng(11).integers(0, 4, (3, 16))
    maps = band_maps(codes)
    sigma = 0.6
    config = pf.FilterConfig(particles_per_object=4000, motion_sigma_deg=0.0, sigma=sigma,
                             floor=5, log_mass_floor=None, outside_sigmas=10.0, region=REGION)
    zs = [maps.features[2, 0, c] for c in (18, 20, 23, 22)]
    actions = [np.array([0.0, 20.0]), np.array([0.0, 30.0]), np.array([0.0, -10.0])]
    state, info = pf.init(rng, zs[0], maps, config)
    history = [info.probabilities]
    for a, z in zip(actions, zs[1:], strict=True):
        state, info = pf.step(rng, state, a, z, maps, config)
        history.append(info.probabilities)
    history_exact = []
    for t in range(len(zs)):
        exact = exact_object_posterior(maps, zs[: t + 1], actions[:t], sigma)
        np.testing.assert_allclose(history[t], exact, atol=0.03)
        history_exact.append(exact)
    # The posteriors change from step to step and end far from uniform: not a vacuous match.
    assert history_exact[1][0] - history_exact[0][0] > 0.1
    assert history_exact[-1][2] > 0.9


def test_filter_is_deterministic_given_seed() -> None:
    codes = np.zeros((2, GRID.n_az))
    codes[1, 20:24] = 2
    maps = band_maps(codes)
    config = pf.FilterConfig(particles_per_object=50, region=REGION, sigma=0.5)

    def run(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        state, _ = pf.init(rng, maps.features[1, 0, 21], maps, config)
        state, info = pf.step(rng, state, np.array([2.0, -5.0]), maps.features[1, 0, 20], maps, config)
        return np.r_[info.probabilities, state.viewpoints.ravel()]

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_step_rejects_bad_input() -> None:
    maps = band_maps(np.zeros((2, GRID.n_az)))
    rng = np.random.default_rng(0)
    state, _ = pf.init(rng, maps.features[0, 0, 0], maps, pf.FilterConfig(particles_per_object=10, region=REGION))
    with pytest.raises(ValueError, match="action"):
        pf.step(rng, state, np.array([1.0, np.nan]), maps.features[0, 0, 0], maps)
    with pytest.raises(ValueError, match="observation"):
        pf.step(rng, state, np.array([1.0, 0.0]), np.zeros(3), maps)
    with pytest.raises(ValueError):
        pf.FilterConfig(particles_per_object=4, floor=5)
    with pytest.raises(ValueError):
        pf.FilterConfig(resampling="greedy")  # type: ignore[arg-type]


def _state(weights: np.ndarray, n_objects: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(weights)
    objects = np.repeat(np.arange(n_objects), n // n_objects)
    viewpoints = np.stack([np.linspace(10, 80, n), np.linspace(150, 260, n)], axis=1)
    with np.errstate(divide="ignore"):
        lw = np.log(np.asarray(weights, float))
    return objects, viewpoints, lw - logsumexp(lw)


def test_resampling_one_surviving_particle_is_copied_everywhere() -> None:
    w = np.zeros(20)
    w[7] = 1.0
    objects, vp, lw = _state(w, 2)
    o, v, nlw = pf.resample(np.random.default_rng(0), objects, vp, lw, lw, 2, floor=0,
                            keep_weights=False)
    assert np.all(o == 0)
    np.testing.assert_array_equal(v, np.repeat(vp[7:8], 20, axis=0))
    np.testing.assert_allclose(np.exp(nlw), np.full(20, 1 / 20))


def test_resampling_floor_keeps_every_object_and_its_mass() -> None:
    w = np.r_[np.full(10, 1.0), np.full(10, 1e-9), np.full(10, 1e-3)]
    objects, vp, lw = _state(w, 3)
    o, v, nlw = pf.resample(np.random.default_rng(1), objects, vp, lw, lw, 3, floor=4,
                            keep_weights=False)
    counts = np.bincount(o, minlength=3)
    assert counts.min() >= 4 and counts.sum() == 30
    before = np.exp(pf.object_log_mass(objects, lw, 3))
    after = np.exp(pf.object_log_mass(o, nlw, 3))
    np.testing.assert_allclose(after, before, rtol=1e-9)
    # Drawn within their own object: each particle's viewpoint comes from its object's block.
    for k in range(3):
        src = vp[objects == k]
        assert all(any(np.array_equal(x, y) for y in src) for x in v[o == k])


def test_zero_weight_object_is_reinjected_at_the_mass_floor() -> None:
    w = np.r_[np.full(10, 1.0), np.zeros(10)]
    objects, vp, lw = _state(w, 2)
    o, _, nlw = pf.resample(np.random.default_rng(2), objects, vp, lw, lw, 2, floor=3,
                            keep_weights=False, log_mass_floor=20.0)
    mass = pf.object_log_mass(o, nlw, 2)
    assert np.bincount(o)[1] >= 3
    assert mass[0] - mass[1] == pytest.approx(20.0)
    with pytest.raises(ValueError, match="zero weight"):
        pf.resample(np.random.default_rng(2), objects, vp, np.full(20, -np.inf),
                    np.full(20, -np.inf), 2, floor=3, keep_weights=False)


def test_paper_resampling_selects_by_current_view_and_keeps_weights() -> None:
    objects, vp, lw = _state(np.r_[np.full(5, 1.0), np.full(5, 3.0)], 2)
    select = np.log(np.r_[1.0, np.zeros(4), 1.0, np.zeros(4)] + 1e-300)
    o, v, nlw = pf.resample(np.random.default_rng(0), objects, vp, lw, select, 2, floor=0,
                            keep_weights=True)
    # Only particles 0 and 5 can be drawn; each keeps its accumulated weight (1 : 3).
    assert {tuple(x) for x in v} == {tuple(vp[0]), tuple(vp[5])}
    ratio = np.exp(nlw[o == 1][0] - nlw[o == 0][0])
    assert ratio == pytest.approx(3.0)


def test_entropy() -> None:
    assert pf.entropy(np.full(4, 0.25)) == pytest.approx(np.log(4))
    assert pf.entropy(np.array([1.0, 0.0, 0.0])) == 0.0
    assert str(pf.entropy(np.array([1.0, 0.0]))) == "0.0"
    assert pf.entropy(np.array([0.5, 0.25, 0.25])) == pytest.approx(1.5 * np.log(2))


def test_viewpoint_change_round_trips() -> None:
    rng = np.random.default_rng(0)
    a = REGION.sample_uniform(rng, 50)
    b = REGION.sample_uniform(rng, 50)
    moved = pf.move(rng, a, np.zeros(2), 0.0)
    np.testing.assert_allclose(moved, a)
    d = pf.viewpoint_change(a, b)
    assert np.all(np.abs(d[:, 1]) <= 180)
    back = np.stack([pf.move(rng, a[i:i + 1], d[i], 0.0)[0] for i in range(50)])
    np.testing.assert_allclose(back, b, atol=1e-9)


def _random_maps(rng: np.random.Generator, k: int = 4, d: int = 6) -> ViewMaps:
    feats = rng.uniform(0.0, 1.0, (k, GRID.n_el, GRID.n_az, d)).astype(np.float32)
    learned = rng.uniform(size=(k, GRID.n_el, GRID.n_az)) > 0.2
    return ViewMaps(GRID, feats, learned)


def test_log_likelihood_equals_the_plain_distance_formula() -> None:
    rng = np.random.default_rng(7)
    maps = _random_maps(rng)
    objects = rng.integers(0, 4, 300)
    vp = np.stack([rng.uniform(20, 70, 300), rng.uniform(0, 360, 300)], axis=1)
    z = rng.uniform(0, 1, 6).astype(np.float32)
    config = pf.FilterConfig(sigma=0.3, outside_sigmas=4.0)
    ll, inside = pf.log_likelihood(z, objects, vp, maps, config)
    i, j, on = GRID.cell_index(vp)
    exp = maps.features[objects, i, j].astype(np.float64)
    d2 = np.sum((exp - z) ** 2, axis=1)
    ref_inside = on & maps.learned[objects, i, j]
    ref = -0.5 * np.where(ref_inside, np.minimum(d2, (4.0 * 0.3) ** 2), (4.0 * 0.3) ** 2) / 0.3**2
    np.testing.assert_array_equal(inside, ref_inside)
    np.testing.assert_allclose(ll, ref, rtol=1e-5, atol=1e-5)
    assert ref_inside.any() and not ref_inside.all() and np.ptp(ll) > 1.0
    # A per-cell scale s divides the distance and adds its normaliser D log s; the cap on
    # the cost of one view stays outside_sigmas^2 / 2.
    scale = rng.uniform(0.5, 2.0, maps.learned.shape).astype(np.float32)
    scaled = ViewMaps(GRID, maps.features, maps.learned, scale)
    for dims in (0.0, 3.0):
        cfg = pf.FilterConfig(sigma=0.3, outside_sigmas=4.0, scale_dims=dims)
        ll_s, _ = pf.log_likelihood(z, objects, vp, scaled, cfg)
        s = scale[objects, i, j].astype(np.float64)
        cost = 0.5 * d2 / (s * 0.3) ** 2 + dims * np.log(s)
        ref_s = -np.where(ref_inside, np.minimum(cost, 0.5 * 4.0**2), 0.5 * 4.0**2)
        np.testing.assert_allclose(ll_s, ref_s, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("case", ["plain", "dead-object", "no-floor", "absent-object"])
def test_fast_bootstrap_resampling_equals_the_general_one(case: str) -> None:
    """The filter's grouped bootstrap path draws the same particles as `resample` and gives
    the same weights and P(object) (up to rounding)."""
    rng = np.random.default_rng(3)
    counts = {"plain": [40, 25, 60, 25], "dead-object": [40, 25, 60, 25],
              "no-floor": [40, 25, 60, 25], "absent-object": [50, 0, 60, 40]}[case]
    objects = np.repeat(np.arange(4), counts)
    n = len(objects)
    vp = np.stack([rng.uniform(10, 80, n), rng.uniform(140, 270, n)], axis=1)
    lw = rng.normal(0.0, 3.0, n)
    lw[objects == 2] -= 25.0  # far behind: the mass floor acts on it
    if case == "dead-object":
        lw[objects == 1] = -np.inf
    lw -= logsumexp(lw)
    floor, mass_floor = (0, None) if case == "no-floor" else (5, 20.0)
    for seed in range(5):
        o1, v1, w1 = pf.resample(np.random.default_rng(seed), objects, vp, lw, lw, 4, floor,
                                 keep_weights=False, log_mass_floor=mass_floor)
        o2, v2, w2, p2 = pf._bootstrap_grouped(np.random.default_rng(seed), objects, vp, lw, 4,
                                               floor, mass_floor)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_allclose(np.exp(w1), np.exp(w2), rtol=1e-9, atol=1e-300)
        p1 = pf.probabilities(pf.FilterState(o1, v1, w1), 4)
        np.testing.assert_allclose(p2, p1, rtol=1e-9, atol=1e-15)
        with np.errstate(divide="ignore"):  # without a floor object 2 may get no particle
            gap = np.log(p2.max()) - np.log(p2[2])
        # Object 2 starts ~25 nats behind: the mass floor pulls it up to 20, without it stays.
        assert gap == pytest.approx(20.0) if mass_floor is not None else gap > 20.0


def test_motion_keeps_the_chart_offset_across_the_pole() -> None:
    """Eq. (11) adds the action on the unnormalised chart: a particle that the noise takes
    across the pole keeps its azimuth offset, so a later move takes it along with the truth
    (normalising would put it on the opposite azimuth, 180 degrees off)."""
    rng = np.random.default_rng(3)
    truth = np.array([0.5, 200.0])
    vp = np.repeat(truth[None], 400, axis=0)
    for _ in range(5):  # five looks into the cup from above, each with motion noise
        vp = pf.move(rng, vp, np.zeros(2), 3.0)
    assert np.mean(vp[:, 0] < 0) > 0.3  # many crossed the pole on the chart
    after = pf.move(rng, vp, np.array([50.0, 0.0]), 0.0)
    err = angle_between(after, truth + np.array([50.0, 0.0]))
    assert np.all(err < 25.0) and np.median(err) < 10.0
    # A particle below the pole is looked up where it is on the sphere.
    grid = MapGrid(step_deg=3.0)
    np.testing.assert_array_equal(np.stack(grid.cell_index(np.array([[-1.5, 150.0]]))),
                                  np.stack(grid.cell_index(np.array([[1.5, 330.0]]))))
    # The planners move particles the same way.
    state = pf.FilterState(np.zeros(len(vp), np.int64), vp, np.full(len(vp), -np.log(len(vp))))
    moved = planners._moved(state, np.arange(len(vp)), truth, np.array([[50.5, 200.0]]))[0]
    np.testing.assert_allclose(moved, after, atol=1e-9)
