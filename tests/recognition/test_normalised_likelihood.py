"""The filter's likelihood with a per-cell scale is a normalised one: against a brute-force
grid Bayes filter over (object, initial viewpoint) with Gaussian views of per-cell noise
sigma * s, the particle filter's P(object) agrees at every step; without the -D log s term
it does not (the unreliable object wins)."""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from core.recognition import particle_filter as pf
from core.recognition.view_map import MapGrid, ViewMaps
from core.recognition.view_sphere import ViewRegion

REGION = ViewRegion(40.0, 60.0, 180.0, 220.0)
GRID = MapGrid(REGION, step_deg=3.0, margin_deg=12.0)
D = 4
TAU = 0.12  # the views' noise per feature dimension at s = 1
SCALE = (2.0, 1.0)  # object 0's map is unreliable everywhere, object 1's reliable
ACTIONS = np.array([[0.0, 0.0], [4.0, 6.0], [-3.0, 5.0], [5.0, -8.0], [-2.0, 7.0]])  # a_0 = none


def _maps() -> ViewMaps:
    c = GRID.centres()
    el, az = np.radians(c[..., 0]), np.radians(c[..., 1])
    base = np.stack([np.sin(3 * el), np.cos(2 * az), np.sin(el + az), np.cos(4 * el - az)], axis=-1)
    # two near-identical objects: object 0 is object 1 shifted a little in one dimension
    feats = np.stack([base + np.array([0.12, 0.0, 0.0, 0.0]), base]).astype(np.float32)
    learned = np.ones(feats.shape[:3], bool)
    scale = np.stack([np.full(learned.shape[1:], s) for s in SCALE]).astype(np.float32)
    return ViewMaps(GRID, feats, learned, scale)


def _observations(maps: ViewMaps, rng: np.random.Generator, true_object: int,
                  start: np.ndarray) -> list[np.ndarray]:
    zs, vp = [], start.copy()
    for a in ACTIONS:
        vp = vp + a
        f, _ = maps.lookup(np.array([true_object]), vp[None])
        noise = rng.normal(0.0, TAU * SCALE[true_object], D)
        zs.append((f[0] + noise).astype(np.float32))
    return zs


def _grid_bayes(maps: ViewMaps, zs: list[np.ndarray]) -> np.ndarray:
    """P(object) after each view, (T, K): every initial viewpoint on a 0.2-degree raster of
    the region (weighted by area), moved exactly by the actions, scored by the Gaussian
    density N(z; V_est, (tau s)^2 I) with its normaliser."""
    el = np.arange(REGION.el_min + 0.1, REGION.el_max, 0.2)
    az = np.arange(REGION.az_min + 0.1, REGION.az_max, 0.2)
    e, a = np.meshgrid(el, az, indexing="ij")
    v0 = np.stack([e.ravel(), a.ravel()], axis=1)
    log_prior = np.log(np.sin(np.radians(v0[:, 0])))
    out = []
    acc = np.tile(log_prior, (maps.n_objects, 1))
    vp = v0.copy()
    for a_t, z in zip(ACTIONS, zs, strict=True):
        vp = vp + a_t
        for k in range(maps.n_objects):
            f, _ = maps.lookup(np.full(len(vp), k), vp)
            var = (TAU * SCALE[k]) ** 2
            d2 = np.sum((f.astype(np.float64) - z) ** 2, axis=1)
            acc[k] += -0.5 * d2 / var - 0.5 * D * np.log(2 * np.pi * var)
        mass = logsumexp(acc, axis=1)
        out.append(np.exp(mass - logsumexp(mass)))
    return np.asarray(out)


def _particle_filter(maps: ViewMaps, zs: list[np.ndarray], scale_dims: float, seed: int) -> np.ndarray:
    cfg = pf.FilterConfig(particles_per_object=20000, motion_sigma_deg=0.0, sigma=TAU,
                          outside_sigmas=1e3, scale_dims=scale_dims, floor=0,
                          log_mass_floor=None, region=REGION)
    rng = np.random.default_rng(seed)
    state, info = pf.init(rng, zs[0], maps, cfg)
    out = [info.probabilities]
    for a_t, z in zip(ACTIONS[1:], zs[1:], strict=True):
        state, info = pf.step(rng, state, a_t, z, maps, cfg)
        out.append(info.probabilities)
    return np.asarray(out)


def test_the_normalised_likelihood_matches_a_grid_bayes_filter() -> None:
    maps = _maps()
    for true_object, seed in ((1, 0), (0, 1), (1, 2)):
        rng = np.random.default_rng(seed)
        start = np.array([50.0, 195.0]) + rng.uniform(-3, 3, 2)
        zs = _observations(maps, rng, true_object, start)
        exact = _grid_bayes(maps, zs)
        normalised = _particle_filter(maps, zs, scale_dims=float(D), seed=seed)
        # tolerance: 20000 particles per object, the filter's viewpoint draws are random
        np.testing.assert_allclose(normalised, exact, atol=0.03)
        # the views carry information: P(object) moves well away from 1/2
        assert np.max(np.abs(exact[:, 0] - 0.5)) > 0.25
    # Without -D log s the unreliable object (s = 2) is favoured: views of the reliable one
    # are taken for it, far from what Bayes' rule says.
    rng = np.random.default_rng(0)
    zs = _observations(maps, rng, 1, np.array([50.0, 195.0]) + rng.uniform(-3, 3, 2))
    exact = _grid_bayes(maps, zs)
    unnormalised = _particle_filter(maps, zs, scale_dims=0.0, seed=0)
    assert np.max(np.abs(unnormalised - exact)) > 0.3
    assert np.all(unnormalised[:, 0] > exact[:, 0])


def test_without_a_scale_map_the_normaliser_changes_nothing() -> None:
    maps = _maps()
    plain = ViewMaps(maps.grid, maps.features, maps.learned)
    rng = np.random.default_rng(3)
    obj = rng.integers(0, 2, 200)
    vp = REGION.sample_uniform(rng, 200)
    z = maps.features[1, 5, 66]
    a, _ = pf.log_likelihood(z, obj, vp, plain, pf.FilterConfig(sigma=TAU, scale_dims=0.0))
    b, _ = pf.log_likelihood(z, obj, vp, plain, pf.FilterConfig(sigma=TAU, scale_dims=50.0))
    np.testing.assert_array_equal(a, b)
