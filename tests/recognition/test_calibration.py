"""Per-region likelihood scales from held-out views (core.recognition.calibration)."""

from __future__ import annotations

import numpy as np
import pytest

from core.recognition import particle_filter as pf
from core.recognition import planners
from core.recognition.calibration import heldout_distances, scale_map, with_scale
from core.recognition.view_map import MapGrid, ViewMaps
from core.recognition.view_sphere import PAPER_REGION

GRID = MapGrid(step_deg=3.0)


def flat_maps(k: int = 2) -> ViewMaps:
    feats = np.zeros((k, GRID.n_el, GRID.n_az, 3), np.float32)
    feats[..., 0] = 1.0
    return ViewMaps(GRID, feats, np.ones((k, GRID.n_el, GRID.n_az), bool))


def views_with_distances(rng: np.random.Generator, n: int, far_band: tuple[float, float],
                         d_near: float, d_far: float) -> tuple[np.ndarray, np.ndarray]:
    """n held-out views of a flat map whose distance is d_far inside an azimuth band, d_near
    elsewhere (the feature is moved along the second axis by exactly that much)."""
    vp = PAPER_REGION.sample_uniform(rng, n)
    far = (vp[:, 1] >= far_band[0]) & (vp[:, 1] <= far_band[1])
    f = np.zeros((n, 3), np.float32)
    f[:, 0] = 1.0
    f[:, 1] = np.where(far, d_far, d_near)
    return vp, f


def test_scale_map_follows_the_local_distance_with_floor_and_cap() -> None:
    rng = np.random.default_rng(0)
    maps = flat_maps()
    v0 = views_with_distances(rng, 400, (240.0, 270.0), 0.1, 0.4)
    v1 = views_with_distances(rng, 400, (0.0, 0.0), 0.1, 0.1)
    d = heldout_distances(maps, [v0, v1])
    np.testing.assert_allclose(np.sort(np.unique(np.round(d[0], 6))), [0.1, 0.4], rtol=1e-5)
    rms = np.sqrt(np.mean(np.concatenate(d) ** 2))
    s = scale_map(maps, [v0, v1], k_nearest=8, floor=1.0, cap=10.0)
    assert s.shape == maps.learned.shape and s.dtype == np.float32
    i_el = int(round((45.0 - GRID.el0) / GRID.step_deg))
    deep = s[0, i_el, int(255 / 3)]
    assert deep == pytest.approx(0.4 / rms, rel=1e-3)  # every neighbour lies in the band
    assert s[0, i_el, int(180 / 3)] == pytest.approx(1.0)  # 0.1 / rms < 1: the floor
    assert np.all(s[1] == pytest.approx(1.0))
    capped = scale_map(maps, [v0, v1], k_nearest=8, floor=1.0, cap=1.5)
    assert capped.max() == pytest.approx(1.5)
    per_object = scale_map(maps, [v0, v1], per_object=True, floor=0.1)
    assert np.ptp(per_object[0]) == 0 and per_object[0, 0, 0] == pytest.approx(
        np.sqrt(np.mean(d[0] ** 2)) / rms, rel=1e-5)
    # No held-out views for object 1: it keeps the floor.
    s2 = scale_map(maps, [v0, (np.zeros((0, 2)), np.zeros((0, 3), np.float32))], k_nearest=8)
    assert np.all(s2[1] == 1.0)


def test_scale_map_rejects_bad_input() -> None:
    maps = flat_maps()
    rng = np.random.default_rng(1)
    v = views_with_distances(rng, 20, (240.0, 270.0), 0.1, 0.2)
    with pytest.raises(ValueError, match="each of the 2"):
        scale_map(maps, [v])
    with pytest.raises(ValueError, match="floor"):
        scale_map(maps, [v, v], floor=2.0, cap=1.0)
    with pytest.raises(ValueError, match="dimensions"):
        scale_map(maps, [v, (v[0], np.zeros((20, 5), np.float32))])
    empty = (np.zeros((0, 2)), np.zeros((0, 3), np.float32))
    with pytest.raises(ValueError, match="no held-out"):
        scale_map(maps, [empty, empty])
    with pytest.raises(ValueError, match="positive"):
        ViewMaps(GRID, maps.features, maps.learned, np.zeros(maps.learned.shape))


def two_bands() -> ViewMaps:
    """Two objects alike except in two azimuth bands, 150-165 and 240-255 degrees, where
    they differ by the same amount."""
    centres = GRID.centres()
    base = np.zeros((GRID.n_el, GRID.n_az, 4), np.float32)
    base[..., :2] = 0.7
    other = base.copy()
    for lo in (150.0, 240.0):
        band = (centres[..., 1] >= lo) & (centres[..., 1] <= lo + 15.0)
        other[band] = (0.0, 0.7, 0.7, 0.0)
    return ViewMaps(GRID, np.stack([base, other]), np.ones((2, GRID.n_el, GRID.n_az), bool))


@pytest.mark.parametrize("criterion", ["variance", "entropy"])
def test_planners_prefer_the_band_the_filter_trusts(criterion: str) -> None:
    maps = two_bands()
    current = np.array([45.0, 200.0])
    state = pf.FilterState(np.repeat([0, 1], 50), np.repeat(current[None], 100, axis=0),
                           np.full(100, -np.log(100)))
    cfg = planners.PlannerConfig(criterion=criterion)  # type: ignore[arg-type]
    fc = pf.FilterConfig(sigma=0.3)
    chosen = []
    for unreliable in (150.0, 240.0):
        scale = np.ones(maps.learned.shape, np.float32)
        az = GRID.centres()[..., 1]
        scale[:, (az >= unreliable - 6) & (az <= unreliable + 21)] = 3.0
        scaled = with_scale(maps, scale)
        prop = planners.plan(np.random.default_rng(0), state, current, PAPER_REGION,
                             planners.PlanningMaps(scaled, n_components=4), fc, cfg)
        chosen.append(prop.viewpoint[1])
    # Each time the planner goes to the other band.
    assert 238.5 <= chosen[0] <= 256.5
    assert 148.5 <= chosen[1] <= 166.5


def test_uniform_scale_divides_the_variance_criterion() -> None:
    maps = two_bands()
    current = np.array([45.0, 200.0])
    state = pf.FilterState(np.repeat([0, 1], 50), np.repeat(current[None], 100, axis=0),
                           np.full(100, -np.log(100)))
    cands = PAPER_REGION.grid(3, 6)
    cfg = planners.PlannerConfig()
    plain = planners.variance_scores(state, current, cands, planners.PlanningMaps(maps, 4), cfg)
    doubled = with_scale(maps, np.full(maps.learned.shape, 2.0, np.float32))
    got = planners.variance_scores(state, current, cands, planners.PlanningMaps(doubled, 4), cfg)
    np.testing.assert_allclose(got, plain / 4.0, rtol=1e-6, atol=1e-12)
    assert plain.max() > 0.1
