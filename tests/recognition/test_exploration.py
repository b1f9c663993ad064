"""Exploration for learning (Eq. 6-8) and keyframes (Sec. IV) with a synthetic camera."""

from __future__ import annotations

import numpy as np
import pytest

from core.recognition.exploration import (
    ExplorationConfig,
    exploration_cost,
    explore,
    next_target,
    path,
    seen_score,
)
from core.recognition.features import FeatureConfig
from core.recognition.view_sphere import PAPER_REGION, angle_between


def test_seen_score_equation_8() -> None:
    visited = np.array([[45.0, 200.0]])
    c = np.array([[45.0, 200.0], [55.0, 200.0], [45.0, 100.0]])
    tau = seen_score(c, visited, fov_deg=20.0)
    np.testing.assert_allclose(tau, [1.0, 0.5, 0.0], atol=1e-6)
    assert np.all(seen_score(c, np.zeros((0, 2)), 20.0) == 0)
    with pytest.raises(ValueError):
        seen_score(c, visited, 0.0)


def test_next_target_is_near_but_new() -> None:
    visited = np.array([[45.0, 200.0], [45.0, 210.0]])
    cands = np.array([[45.0, 205.0], [45.0, 240.0], [45.0, 150.0], [85.0, 140.0]])
    cost = exploration_cost(cands, visited[-1], visited, alpha=0.7, fov_deg=20.0)
    assert np.argmin(cost) == 1
    np.testing.assert_array_equal(next_target(visited[-1], visited, cands, 0.7, 20.0), cands[1])
    # alpha = 0: only distance counts, the nearest candidate wins.
    assert np.argmin(exploration_cost(cands, visited[-1], visited, 0.0, 20.0)) == 0


def test_path_steps() -> None:
    p = path(np.array([10.0, 150.0]), np.array([80.0, 260.0]), step_deg=4.0)
    np.testing.assert_allclose(p[-1], [80.0, 260.0], atol=1e-9)
    steps = angle_between(p[1:], p[:-1])
    assert np.all(steps <= 4.0 + 1e-9)


def _look(vp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 48x48 grey frame with a centred square whose colour depends on the azimuth band."""
    img = np.full((48, 48, 3), 80, np.uint8)
    band = int(vp[1] // 30) % 3
    img[16:32, 16:32] = [(220, 40, 40), (40, 200, 40), (230, 220, 40)][band]
    return img, np.asarray(vp, float)


def test_explore_covers_the_region_and_keeps_keyframes_at_changes() -> None:
    cfg = ExplorationConfig(candidates=(4, 6), max_frames=200, keyframe_threshold=2.0,
                            keyframe_gap_deg=360.0)
    ex = explore(np.random.default_rng(0), _look, np.array([20.0, 160.0]), cfg, FeatureConfig())
    cands = PAPER_REGION.grid(4, 6)
    assert np.all(seen_score(cands, ex.frame_viewpoints, cfg.fov_deg) >= cfg.coverage)
    assert ex.keyframe_features.shape == (len(ex.keyframe_viewpoints), FeatureConfig().size)
    # Keyframes: the first frame plus one per colour change, far fewer than the frames.
    bands = (ex.frame_viewpoints[:, 1] // 30).astype(int) % 3
    changes = int(np.sum(bands[1:] != bands[:-1]))
    assert len(ex.keyframe_viewpoints) == changes + 1
    assert len(ex.heldout_features) > 0


def _plain_look(vp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A frame that never changes: keyframes come from the angular gap rule alone."""
    img = np.full((48, 48, 3), 80, np.uint8)
    img[16:32, 16:32] = (200, 120, 60)
    return img, np.asarray(vp, float)


def _largest_hole(cfg: ExplorationConfig, keyframes: np.ndarray) -> float:
    fine = PAPER_REGION.grid(*cfg.fill_grid)
    return float(np.max(np.min(angle_between(fine[:, None, :], keyframes[None, :, :]), axis=1)))


def test_explore_fills_the_holes_between_the_candidates() -> None:
    base = dict(candidates=(4, 6), max_frames=3000, keyframe_threshold=1e9, keyframe_gap_deg=8.0)
    start = np.array([20.0, 160.0])
    plain = explore(np.random.default_rng(0), _plain_look, start,
                    ExplorationConfig(fill_gap_deg=0.0, **base), FeatureConfig())
    cfg = ExplorationConfig(fill_gap_deg=8.0, **base)
    filled = explore(np.random.default_rng(0), _plain_look, start, cfg, FeatureConfig())
    # Eq. (8)'s coverage of the candidates alone leaves holes wider than the keyframe gap ...
    assert _largest_hole(cfg, plain.keyframe_viewpoints) > 10.0
    # ... the fill phase closes every one of them, and only adds to the keyframes.
    assert _largest_hole(cfg, filled.keyframe_viewpoints) <= 8.0
    n = len(plain.keyframe_viewpoints)
    np.testing.assert_allclose(filled.keyframe_viewpoints[:n], plain.keyframe_viewpoints)
    assert len(filled.frame_viewpoints) < base["max_frames"]
