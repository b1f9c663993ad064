"""View-sphere geometry, Eq. (1)-(2): charts, round trips, regions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.recognition.view_sphere import (
    PAPER_REGION,
    ViewRegion,
    angle_between,
    from_unit,
    normalize,
    to_unit,
)

viewpoints = st.tuples(st.floats(0.5, 179.5), st.floats(0.0, 359.99))


@given(viewpoints)
@settings(max_examples=200, deadline=None)
def test_unit_vector_round_trip(v: tuple[float, float]) -> None:
    u = to_unit(np.array(v))
    assert np.linalg.norm(u) == pytest.approx(1.0)
    back = from_unit(3.0 * u)
    assert back[0] == pytest.approx(v[0], abs=1e-9)
    assert (back[1] - v[1] + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-9)


def test_equations_1_2_on_axes() -> None:
    # Elevation is the angle from the hand's z axis; azimuth from x towards y.
    np.testing.assert_allclose(from_unit(np.array([0.0, 0.0, 1.0])), [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(from_unit(np.array([-1.0, 0.0, 0.0])), [90.0, 180.0])
    np.testing.assert_allclose(from_unit(np.array([0.0, -1.0, 0.0])), [90.0, 270.0])
    with pytest.raises(ValueError):
        from_unit(np.zeros(3))


def test_normalize_crosses_the_pole() -> None:
    np.testing.assert_allclose(normalize(np.array([-10.0, 200.0])), [10.0, 20.0])
    np.testing.assert_allclose(normalize(np.array([190.0, 10.0])), [170.0, 190.0])
    v = np.array([[-10.0, 200.0], [190.0, 10.0], [45.0, 400.0]])
    np.testing.assert_allclose(to_unit(normalize(v)), to_unit(v), atol=1e-12)


def test_angle_between() -> None:
    assert angle_between(np.array([90.0, 0.0]), np.array([90.0, 90.0])) == pytest.approx(90.0)
    assert angle_between(np.array([0.0, 10.0]), np.array([0.0, 250.0])) == pytest.approx(0.0, abs=1e-6)


def test_region_contains_clip_sample_grid() -> None:
    r = PAPER_REGION
    assert r.az_span == pytest.approx(130.0)
    assert r.contains(np.array([45.0, 200.0]))
    assert not r.contains(np.array([45.0, 100.0]))
    assert r.contains(np.array([45.0, 135.0]), margin_deg=6.0)
    np.testing.assert_allclose(r.clip(np.array([100.0, 100.0])), [90.0, 140.0])
    np.testing.assert_allclose(r.clip(np.array([40.0, 300.0])), [40.0, 270.0])
    rng = np.random.default_rng(0)
    s = r.sample_uniform(rng, 20000)
    assert np.all(r.contains(s))
    # Uniform in area: cos(elevation) is uniform on [0, 1].
    c = np.cos(np.radians(s[:, 0]))
    assert abs(np.mean(c) - 0.5) < 0.01 and abs(np.mean(c < 0.25) - 0.25) < 0.01
    g = r.grid(9, 14)
    assert g.shape == (126, 2) and np.all(r.contains(g))
    wrap = ViewRegion(0.0, 90.0, 300.0, 40.0)
    assert wrap.az_span == pytest.approx(100.0)
    assert wrap.contains(np.array([30.0, 10.0])) and not wrap.contains(np.array([30.0, 100.0]))
    with pytest.raises(ValueError):
        ViewRegion(50.0, 40.0)
