"""RANSAC rigid fit (Sec. III-B) on synthetic matches with known transforms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core.parts.ransac import fit_rigid, ransac_rigid


def _transform(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix()
    return R, rng.uniform(-0.1, 0.1, 3)


@given(st.integers(0, 10_000))
@settings(max_examples=40, deadline=None)
def test_fit_rigid_is_exact_without_noise(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R, t = _transform(seed)
    P = rng.uniform(-0.05, 0.05, (int(rng.integers(3, 30)), 3))
    R_hat, t_hat = fit_rigid(P, P @ R.T + t)
    np.testing.assert_allclose(R_hat, R, atol=1e-9)
    np.testing.assert_allclose(t_hat, t, atol=1e-9)
    assert np.linalg.det(R_hat) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(10))
def test_ransac_recovers_transform_with_30_percent_outliers(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R, t = _transform(seed + 100)
    m = 50
    P = rng.uniform(-0.06, 0.06, (m, 3))
    Q = P @ R.T + t + rng.normal(0, 0.001, (m, 3))
    bad = rng.choice(m, 15, replace=False)  # 30 % wrong matches
    Q[bad] = rng.uniform(-0.2, 0.2, (15, 3))
    fit = ransac_rigid(P, Q, rng)
    assert fit is not None
    truth = np.ones(m, bool)
    truth[bad] = False
    np.testing.assert_array_equal(fit.inliers, truth)
    # the accepted transform (a 3-point sample unless the refit had more inliers) moves
    # points where the true one does to within the inlier threshold; the least-squares
    # fit on its inliers to about the noise
    probe = rng.uniform(-0.06, 0.06, (20, 3))
    err = np.linalg.norm(fit.apply(probe) - (probe @ R.T + t), axis=1)
    assert err.max() < 0.01
    R2, t2 = fit_rigid(P[fit.inliers], Q[fit.inliers])
    assert np.linalg.norm(probe @ R2.T + t2 - (probe @ R.T + t), axis=1).max() < 0.002


def test_ransac_needs_six_inliers_and_a_quarter_of_the_matches() -> None:
    rng = np.random.default_rng(1)
    R, t = _transform(7)
    P = rng.uniform(-0.06, 0.06, (5, 3))
    assert ransac_rigid(P, P @ R.T + t, rng) is None  # 5 perfect matches < 6
    P = rng.uniform(-0.06, 0.06, (6, 3))
    assert ransac_rigid(P, P @ R.T + t, rng).n_inliers == 6
    # 8 consistent among 40 (20 %) fail the quarter rule even though 8 >= 6
    P = rng.uniform(-0.06, 0.06, (40, 3))
    Q = rng.uniform(-0.5, 0.5, (40, 3))
    Q[:8] = P[:8] @ R.T + t
    assert ransac_rigid(P, Q, rng) is None
    # ... and 12 among 40 (30 %) pass
    Q[:12] = P[:12] @ R.T + t
    fit = ransac_rigid(P, Q, rng)
    assert fit is not None and fit.n_inliers == 12


def test_ransac_refit_is_kept_only_with_more_inliers() -> None:
    rng = np.random.default_rng(3)
    R, t = _transform(3)
    P = rng.uniform(-0.06, 0.06, (60, 3))
    Q = P @ R.T + t + rng.normal(0, 0.004, (60, 3))  # noise near the 1 cm threshold
    fit = ransac_rigid(P, Q, rng)
    assert fit is not None
    R2, t2 = fit_rigid(P[fit.inliers], Q[fit.inliers])
    n2 = int((np.linalg.norm(P @ R2.T + t2 - Q, axis=1) < 0.01).sum())
    if fit.refit_kept:
        assert fit.n_inliers == n2
    else:
        assert n2 <= fit.n_inliers


def test_ransac_is_deterministic_given_the_generator() -> None:
    rng = np.random.default_rng(0)
    P = rng.uniform(-0.06, 0.06, (30, 3))
    Q = rng.uniform(-0.06, 0.06, (30, 3))
    Q[:15] = P[:15] + 0.05
    a = ransac_rigid(P, Q, np.random.default_rng(5))
    b = ransac_rigid(P, Q, np.random.default_rng(5))
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_bad_input_is_a_value_error() -> None:
    with pytest.raises(ValueError):
        fit_rigid(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError):
        ransac_rigid(np.zeros((5, 3)), np.zeros((4, 3)), np.random.default_rng(0))
