"""The synthetic scene generator: reproducible, and as hard as it says."""

import numpy as np
import pytest

from core.segmentation.synthetic import SyntheticConfig, SyntheticScene


def play(seed, pushes=15, **kw):
    scene = SyntheticScene(SyntheticConfig(**kw), np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 100)
    for _ in range(pushes):
        scene.push(int(rng.choice(scene.candidates())))
    return scene


def test_same_seed_same_log():
    a, b = play(3).log(), play(3).log()
    assert a.to_json() == b.to_json()
    assert a.to_json() != play(4).log().to_json()


def test_losses_follow_table_1_and_co_movement_happens():
    lost_steps, co_moves, pushes = [], 0, 0
    for seed in range(60):
        scene = play(seed)
        log = scene.log()
        lost_steps += list((log.observed == -1).sum(axis=0))
        truth = np.array(scene.ground_truth)
        for a, row in zip(log.actions, log.observed, strict=True):
            pushes += 1
            others = truth != truth[a]
            co_moves += bool(np.any(row[others] == 1))
    lost = np.array(lost_steps)
    assert abs(np.mean(lost == 0) - 0.65) < 0.05
    assert abs(np.mean(lost >= 8) - 0.11) < 0.04
    assert 0.15 < co_moves / pushes < 0.8  # neighbours (or false positives) move too


def test_out_of_reach_objects_cannot_be_pushed_until_moved_in():
    scene = SyntheticScene(SyntheticConfig(n_objects=3, n_out_of_reach=2),
                           np.random.default_rng(0))
    far = np.flatnonzero(np.array(scene.ground_truth) >= 3)
    assert not set(far) & set(scene.candidates().tolist())
    with pytest.raises(ValueError):
        scene.push(int(far[0]))
    steps = scene.log().n_steps
    scene.operator_move()
    assert set(far) <= set(scene.candidates().tolist())
    assert scene.log().n_steps == steps  # an operator move logs no push
    scene.push(int(far[0]))
