"""Viewpoint planners (Sec. V-B): both criteria find the one disambiguating view."""

from __future__ import annotations

import numpy as np
import pytest

from core.recognition import particle_filter as pf
from core.recognition import planners
from core.recognition.view_map import MapGrid, ViewMaps
from core.recognition.view_sphere import PAPER_REGION


def two_objects() -> ViewMaps:
    """Two objects that look alike everywhere except azimuth 240-260 degrees (any elevation),
    where the second shows another feature."""
    grid = MapGrid(step_deg=3.0)
    centres = grid.centres()
    base = np.zeros((grid.n_el, grid.n_az, 4), np.float32)
    base[..., 0] = 0.7
    base[..., 1] = 0.7
    other = base.copy()
    band = (centres[..., 1] >= 240) & (centres[..., 1] <= 260)
    other[band] = (0.0, 0.7, 0.7, 0.0)
    learned = np.ones((2, grid.n_el, grid.n_az), bool)
    return ViewMaps(grid, np.stack([base, other]), learned)


def _state(current: np.ndarray) -> pf.FilterState:
    objects = np.repeat([0, 1], 50)
    vp = np.repeat(current[None], 100, axis=0)
    return pf.FilterState(objects, vp, np.full(100, -np.log(100)))


@pytest.mark.parametrize("criterion", ["variance", "entropy"])
def test_planner_prefers_the_disambiguating_view(criterion: str) -> None:
    maps = two_objects()
    pmaps = planners.PlanningMaps(maps, n_components=4)
    current = np.array([45.0, 180.0])
    fc = pf.FilterConfig(sigma=0.2)
    cfg = planners.PlannerConfig(criterion=criterion)  # type: ignore[arg-type]
    prop = planners.plan(np.random.default_rng(0), _state(current), current, PAPER_REGION, pmaps, fc, cfg)
    # The band covers the map cells centred at 240..258 degrees (each 3 degrees wide).
    assert 238.5 <= prop.viewpoint[1] <= 259.5
    assert PAPER_REGION.contains(prop.viewpoint)
    assert prop.score > 0
    assert prop.alternatives.shape == (5, 2)
    assert np.all(np.diff(prop.alternative_scores) <= 0)


def test_scores_are_flat_where_the_objects_agree() -> None:
    maps = two_objects()
    pmaps = planners.PlanningMaps(maps, n_components=4)
    current = np.array([45.0, 180.0])
    cands = np.array([[30.0, 160.0], [60.0, 200.0], [45.0, 250.0]])
    cfg = planners.PlannerConfig()
    d = planners.variance_scores(_state(current), current, cands, pmaps, cfg)
    assert d[0] == pytest.approx(0.0, abs=1e-9) and d[1] == pytest.approx(0.0, abs=1e-9)
    assert d[2] > 0.1
    fc = pf.FilterConfig(sigma=0.2)
    h = planners.expected_entropy(_state(current), current, cands, pmaps, fc, cfg)
    assert h[0] == pytest.approx(np.log(2)) and h[1] == pytest.approx(np.log(2))
    assert h[2] < 0.1


def test_random_planner_stays_in_the_region_and_is_seeded() -> None:
    maps = two_objects()
    pmaps = planners.PlanningMaps(maps, n_components=4)
    cfg = planners.PlannerConfig(criterion="random")
    state = _state(np.array([45.0, 180.0]))
    a = [planners.plan(np.random.default_rng(s), state, np.array([45.0, 180.0]), PAPER_REGION, pmaps,
                       pf.FilterConfig(), cfg).viewpoint for s in range(20)]
    assert all(PAPER_REGION.contains(v) for v in a)
    b = planners.plan(np.random.default_rng(3), state, np.array([45.0, 180.0]), PAPER_REGION, pmaps,
                      pf.FilterConfig(), cfg).viewpoint
    np.testing.assert_array_equal(a[3], b)
    with pytest.raises(ValueError):
        planners.PlannerConfig(criterion="greedy")  # type: ignore[arg-type]


def test_variance_between_objects_ignores_pose_spread() -> None:
    """Where the view changes with the pose but not with the object, the pairwise Eq. (21)
    sees variance; the between-objects form does not, and prefers where objects differ."""
    grid = MapGrid(step_deg=3.0)
    centres = grid.centres()
    feats = np.zeros((2, grid.n_el, grid.n_az, 2), np.float32)
    az = centres[..., 1]
    pose_band = (az >= 150) & (az < 180)
    parity = (np.rint(az / 3.0).astype(int) % 2).astype(bool)
    for k in range(2):
        feats[k][pose_band & parity] = (1.0, 0.0)
        feats[k][pose_band & ~parity] = (0.0, 1.0)
    obj_band = (az >= 220) & (az < 250)
    feats[0][obj_band] = (0.5, 0.5)
    feats[1][obj_band] = (0.6, 0.4)
    maps = ViewMaps(grid, feats, np.ones((2, grid.n_el, grid.n_az), bool))
    pmaps = planners.PlanningMaps(maps, n_components=2)
    current = np.array([45.0, 200.0])
    # Each object: half its particles at the current view, half 3 degrees further round.
    vp = np.array([[45.0, 200.0], [45.0, 203.0]] * 50)
    state = pf.FilterState(np.repeat([0, 1], 50), vp, np.full(100, -np.log(100)))
    cands = np.array([[45.0, 165.0], [45.0, 235.0]])
    pair = planners.variance_scores(state, current, cands, pmaps,
                                    planners.PlannerConfig(between_objects=False, beta=0.0))
    between = planners.variance_scores(state, current, cands, pmaps,
                                       planners.PlannerConfig(between_objects=True, beta=0.0))
    assert pair[0] > pair[1]
    assert between[1] > between[0] and between[0] == pytest.approx(0.0, abs=1e-9)


def _bootstrap_like(counts: list[int], probs: list[float], current: np.ndarray) -> pf.FilterState:
    """A state as the bootstrap filter leaves it: object k's n_k particles share its mass
    P_k equally, all at `current`."""
    objects = np.repeat(np.arange(len(counts)), counts)
    lw = np.concatenate([np.full(n, np.log(p / n)) for n, p in zip(counts, probs, strict=True)])
    vp = np.repeat(current[None], len(objects), axis=0)
    return pf.FilterState(objects, vp, lw)


def test_planning_particles_keep_every_objects_share() -> None:
    # As measured on the boxes: P = (.19, .17, .45, .19) over 167/149/381/163 particles.
    state = _bootstrap_like([167, 149, 381, 163], [0.19, 0.17, 0.45, 0.19], np.array([45.0, 200.0]))
    # The plain 300 heaviest are all on one object (the one whose mass / count rounds highest).
    assert np.unique(state.objects[planners.heaviest(state, 300)]).size == 1
    idx, lw = planners.planning_particles(state, 300)
    assert idx.size == 300 and np.unique(idx).size == 300
    # Largest remainder of 300 * P = (57, 51, 135, 57).
    np.testing.assert_array_equal(np.bincount(state.objects[idx], minlength=4), [57, 51, 135, 57])
    kept = np.exp(pf.object_log_mass(state.objects[idx], lw, 4))
    np.testing.assert_allclose(kept, [0.19, 0.17, 0.45, 0.19], rtol=1e-12)
    # Fewer particles than slots: all of them, weights unchanged.
    small = _bootstrap_like([3, 2], [0.5, 0.5], np.array([45.0, 200.0]))
    idx, lw = planners.planning_particles(small, 300)
    np.testing.assert_array_equal(idx, np.arange(5))
    np.testing.assert_allclose(lw, small.log_weights, atol=1e-12)


@pytest.mark.parametrize("criterion", ["variance", "entropy"])
def test_planner_sees_both_objects_after_bootstrap_resampling(criterion: str) -> None:
    # 800 particles with equal object masses but 390 / 410 particles: the 300 heaviest would
    # all be object 0's, every candidate would score the same and the band would be missed.
    maps = two_objects()
    pmaps = planners.PlanningMaps(maps, n_components=4)
    current = np.array([45.0, 180.0])
    state = _bootstrap_like([390, 410], [0.5, 0.5], current)
    cfg = planners.PlannerConfig(criterion=criterion)  # type: ignore[arg-type]
    prop = planners.plan(np.random.default_rng(0), state, current, PAPER_REGION, pmaps,
                         pf.FilterConfig(sigma=0.2), cfg)
    assert 238.5 <= prop.viewpoint[1] <= 259.5
    assert prop.score > 0.1


@pytest.mark.parametrize("between", [True, False])
def test_variance_scores_equal_the_pairwise_sum(between: bool) -> None:
    """The O(N) form of the variance criterion equals Eq. (21)-(22) (as corrected) summed
    over every pair of the planning particles."""
    rng = np.random.default_rng(4)
    grid = MapGrid(step_deg=3.0)
    feats = rng.uniform(0, 1, (3, grid.n_el, grid.n_az, 5)).astype(np.float32)
    maps = ViewMaps(grid, feats, np.ones((3, grid.n_el, grid.n_az), bool))
    pmaps = planners.PlanningMaps(maps, n_components=5)
    objects = np.repeat([0, 1, 2], [30, 50, 20])
    vp = np.stack([rng.uniform(20, 70, 100), rng.uniform(150, 260, 100)], axis=1)
    lw = rng.normal(0, 1, 100)
    state = pf.FilterState(objects, vp, lw - np.log(np.sum(np.exp(lw))))
    current = np.array([45.0, 200.0])
    cands = PAPER_REGION.grid(3, 4)
    cfg = planners.PlannerConfig(between_objects=between, alpha=1.0, beta=0.3)
    got = planners.variance_scores(state, current, cands, pmaps, cfg)
    w = np.exp(state.log_weights)
    moved = planners._moved(state, np.arange(100), current, cands)
    want = []
    for c in range(len(cands)):
        z, _ = pmaps.projected.lookup(objects, moved[c])
        z = z.astype(np.float64)
        d2 = np.sum((z[:, None] - z[None]) ** 2, axis=2)
        same = objects[:, None] == objects[None]
        ww = w[:, None] * w[None]
        s_same = np.sum(ww * d2 * same)
        if between:
            wk = np.bincount(objects, w, 3)
            m = np.stack([np.sum(w[objects == k, None] * z[objects == k], axis=0) / wk[k] for k in range(3)])
            dm = np.sum((m[:, None] - m[None]) ** 2, axis=2)
            want.append(np.sum(wk[:, None] * wk[None] * dm) + 0.3 * s_same)
        else:
            want.append(np.sum(ww * d2 * ~same) + 0.3 * s_same)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert np.ptp(want) > 1e-3
