"""View-estimate maps: interpolation of keyframes onto the grid, learned region, lookups."""

from __future__ import annotations

import numpy as np
import pytest

from core.recognition.view_map import MapGrid, ViewMaps, build_view_map


def test_map_reproduces_keyframes_at_their_cells_and_marks_the_learned_region() -> None:
    grid = MapGrid(step_deg=3.0)
    vp = np.array([[30.0, 180.0], [60.0, 240.0]])
    feats = np.array([[1.0, 0.0], [0.0, 1.0]], np.float32)
    f, learned = build_view_map(vp, feats, grid, k=1, learned_radius_deg=10.0)
    assert f.shape == (grid.n_el, grid.n_az, 2) and learned.shape == (grid.n_el, grid.n_az)
    maps = ViewMaps(grid, f[None], learned[None])
    exp, inside = maps.lookup(np.zeros(3, int), np.array([[30.0, 180.0], [61.0, 239.0], [80.0, 150.0]]))
    np.testing.assert_allclose(exp[:2], feats)
    assert inside.tolist() == [True, True, False]
    # With k=2 a point halfway between gets an even blend.
    f2, _ = build_view_map(vp, feats, grid, k=2)
    mid = ViewMaps(grid, f2[None], np.ones((1, grid.n_el, grid.n_az), bool))
    e, _ = mid.lookup(np.zeros(1, int), np.array([[45.0, 210.0]]))
    assert abs(e[0, 0] - e[0, 1]) < 0.2


def test_map_checks_input() -> None:
    grid = MapGrid()
    with pytest.raises(ValueError):
        build_view_map(np.zeros((0, 2)), np.zeros((0, 3)), grid)
    with pytest.raises(ValueError):
        build_view_map(np.zeros((2, 2)), np.zeros((3, 3)), grid)
    with pytest.raises(ValueError):
        ViewMaps(grid, np.zeros((1, 2, 2, 3), np.float32), np.zeros((1, 2, 2), bool))
