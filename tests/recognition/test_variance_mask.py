"""The variance criterion ignores hypotheses outside their object's learned region: features
there are extrapolated from distant keyframes, and their spread is no difference between the
objects (as the expected-entropy criterion gives them the filter's fixed outside score)."""

from __future__ import annotations

import numpy as np

from core.recognition import particle_filter as pf
from core.recognition import planners
from core.recognition.view_map import MapGrid, ViewMaps
from core.recognition.view_sphere import PAPER_REGION

CURRENT = np.array([45.0, 180.0])
UNLEARNED = np.array([45.0, 210.0])  # object 1 was never taught here
LEARNED = np.array([45.0, 250.0])  # both taught; the objects differ a little


def _maps() -> ViewMaps:
    grid = MapGrid(step_deg=3.0)
    az = grid.centres()[..., 1]
    base = np.full((grid.n_el, grid.n_az, 4), 0.5, np.float32)
    other = base.copy()
    other[(az >= 240) & (az <= 260), 0] = 0.7  # a real, small difference
    hole = (az >= 200) & (az <= 220)
    other[hole] = (1.5, -1.0, 1.5, -1.0)  # what interpolation from far keyframes made of it
    learned = np.ones((2, grid.n_el, grid.n_az), bool)
    learned[1][hole] = False
    return ViewMaps(grid, np.stack([base, other]), learned)


def _state() -> pf.FilterState:
    return pf.FilterState(np.repeat([0, 1], 50), np.repeat(CURRENT[None], 100, axis=0),
                          np.full(100, -np.log(100)))


def _with_hole(maps: ViewMaps, value: tuple[float, ...]) -> ViewMaps:
    """The same maps with other extrapolated features in object 1's unlearned hole."""
    feats = maps.features.copy()
    feats[1][~maps.learned[1]] = value
    return ViewMaps(maps.grid, feats, maps.learned)


def test_the_variance_criterion_ignores_an_unlearned_cell() -> None:
    maps = _maps()
    candidates = np.stack([UNLEARNED, LEARNED])
    other = _with_hole(maps, (0.6, 0.5, 0.6, 0.5))
    # one set of principal axes, so that only the hole's contents differ
    pm, pm_other = planners.PlanningMaps(maps, 4), None
    pm_other = planners.PlanningMaps(other, 4, axes_of=pm)
    for how in ("outside", "drop"):
        cfg = planners.PlannerConfig(unlearned=how)
        a = planners.variance_scores(_state(), CURRENT, candidates, pm, cfg)
        b = planners.variance_scores(_state(), CURRENT, candidates, pm_other, cfg)
        # what the map holds where object 1 was never taught does not matter
        np.testing.assert_allclose(a, b, rtol=1e-6)
    # left out, the unlearned hypotheses leave only object 0 there: no spread between objects
    drop = planners.variance_scores(_state(), CURRENT, candidates, pm, planners.PlannerConfig(unlearned="drop"))
    assert drop[1] > 0 and drop[0] < 1e-9 * drop[1]
    prop = planners.plan(np.random.default_rng(0), _state(), CURRENT, PAPER_REGION, pm,
                         pf.FilterConfig(sigma=0.2),
                         planners.PlannerConfig(max_levels=1, unlearned="drop"))
    assert 240 <= prop.viewpoint[1] <= 260
    # at the filter's outside distance, an unlearned hypothesis counts as that far from the
    # learned ones: D grows with it
    near, far = (planners.variance_scores(_state(), CURRENT, UNLEARNED[None], pm,
                                          planners.PlannerConfig(), outside_distance=d)
                 for d in (0.1, 1.0))
    assert far[0] > 10 * near[0]
    # with the extrapolated features, the hole's contents decide the score
    ext = planners.PlannerConfig(unlearned="extrapolate")
    a = planners.variance_scores(_state(), CURRENT, candidates, pm, ext)
    b = planners.variance_scores(_state(), CURRENT, candidates, pm_other, ext)
    assert a[0] > a[1] and abs(a[0] - b[0]) > 0.1 * a[0]


def test_the_mask_keeps_learned_hypotheses_and_the_scale_average() -> None:
    maps = _maps()
    scale = np.where(maps.learned, 1.0, 3.0).astype(np.float32)
    scaled = ViewMaps(maps.grid, maps.features, maps.learned, scale)
    pmaps = planners.PlanningMaps(scaled, n_components=4)
    plain = planners.PlanningMaps(maps, n_components=4)
    cand = LEARNED[None]
    # where every hypothesis is learned the handling of unlearned ones changes nothing
    for pm in (pmaps, plain):
        b = planners.variance_scores(_state(), CURRENT, cand, pm, planners.PlannerConfig(unlearned="extrapolate"))
        for how in ("outside", "drop"):
            a = planners.variance_scores(_state(), CURRENT, cand, pm, planners.PlannerConfig(unlearned=how))
            np.testing.assert_allclose(a, b, rtol=1e-6)
    # at the hole the unlearned hypotheses' scale (3) does not enter the dropped mean
    s = planners.variance_scores(_state(), CURRENT, UNLEARNED[None], pmaps,
                                 planners.PlannerConfig(unlearned="drop"))
    assert np.isfinite(s).all() and s[0] < 1e-9
