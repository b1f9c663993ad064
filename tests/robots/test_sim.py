"""The pybullet robot: seeded reproducibility, state round-trip, pushes, stop, workspace."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from robots.catalogue import CATALOGUE, spec
from robots.config import RobotConfig
from robots.protocol import Robot
from robots.scene import SCENES, generate_scene
from robots.sim import PybulletRobot

SMALL = RobotConfig().with_camera(width=160, height=120)


def _push_start(robot: PybulletRobot, index: int, direction: np.ndarray) -> np.ndarray:
    """A start point 2 cm in front of object `index`'s footprint along -direction."""
    p = robot.scene.objects[index]
    half = 0.5 * max(spec(p.name).footprint)
    return np.array([p.x, p.y, 0.03]) - (half + 0.03) * direction


@pytest.fixture()
def robot():
    r = PybulletRobot(SMALL, "cluster4", seed=0)
    yield r
    r.close()


def test_is_a_robot(robot: PybulletRobot) -> None:
    assert isinstance(robot, Robot)


def test_same_seed_same_scene_and_same_push_outcome() -> None:
    d = np.array([1.0, 0.0, 0.0])
    poses = []
    for _ in range(2):
        with PybulletRobot(SMALL, "cluster4", seed=3) as r:
            start = _push_start(r, 0, d)
            r.push(start, d, 0.1)
            poses.append(r.link_poses())
            scene = r.scene
    assert scene == generate_scene("cluster4", 3)
    np.testing.assert_array_equal(poses[0], poses[1])
    assert generate_scene("cluster4", 3) != generate_scene("cluster4", 4)


def test_push_moves_the_pushed_object(robot: PybulletRobot) -> None:
    d = np.array([1.0, 0.0, 0.0])
    before = robot.link_poses()[:, :3, 3]
    result = robot.push(_push_start(robot, 0, d), d, 0.1)
    after = robot.link_poses()[:, :3, 3]
    assert result.reason == "done"
    assert result.travelled == pytest.approx(0.1, abs=0.015)
    moved = np.linalg.norm(after - before, axis=1)
    first = robot.link_object == 0
    assert moved[first].min() > 0.03
    # the push went along +x
    assert (after - before)[first, 0].min() > 0.03


def test_push_outside_workspace_is_refused_and_changes_nothing(robot: PybulletRobot) -> None:
    before = robot.save_state()
    with pytest.raises(ValueError, match="outside the workspace"):
        robot.push(np.array([0.1, 0.0, 0.03]), np.array([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="outside the workspace"):
        robot.push(np.array([0.8, 0.0, 0.03]), np.array([1.0, 0.0, 0.0]), 0.2)
    with pytest.raises(ValueError, match="horizontal"):
        robot.push(np.array([0.6, 0.0, 0.03]), np.array([0.0, 0.0, 1.0]))
    with pytest.raises(ValueError):
        robot.push(np.array([0.6, np.nan, 0.03]), np.array([1.0, 0.0, 0.0]))
    assert robot.save_state() == before


def test_save_restore_round_trip(robot: PybulletRobot) -> None:
    d = np.array([0.0, 1.0, 0.0])
    robot.push(_push_start(robot, 1, d), d, 0.08)
    saved = robot.save_state()
    P_saved = robot.link_poses()
    # after a restore the same push has the same outcome, twice
    outcomes = []
    for _ in range(2):
        robot.restore_state(saved)
        np.testing.assert_allclose(robot.link_poses(), P_saved, atol=1e-9)
        robot.push(_push_start(robot, 0, d), d, 0.08)
        outcomes.append(robot.link_poses())
    np.testing.assert_array_equal(outcomes[0], outcomes[1])
    robot.restore_state(saved)
    again = robot.save_state()
    assert again["scene"] == saved["scene"]
    np.testing.assert_allclose(
        [o["position"] for o in again["objects"]], [o["position"] for o in saved["objects"]],
        atol=1e-9)


def test_stop_halts_a_push_and_latches(robot: PybulletRobot) -> None:
    d = np.array([1.0, 0.0, 0.0])
    start = _push_start(robot, 0, d)
    timer = threading.Timer(0.02, robot.stop)
    timer.start()
    result = robot.push(start, d, 0.25)
    timer.join()
    assert result.reason == "stopped"
    assert result.travelled < 0.2
    assert robot.state().stopped
    with pytest.raises(RuntimeError, match="stopped"):
        robot.push(start, d, 0.05)
    with pytest.raises(RuntimeError):
        robot.observe()
    robot.reset_stop()
    assert not robot.state().stopped
    robot.observe()


def test_observation_and_ground_truth_masks(robot: PybulletRobot) -> None:
    obs = robot.observe()
    assert len(obs.frames) == 3
    assert obs.link_object is not None and obs.link_poses is not None
    n_obj = len(robot.scene.objects)
    for f in obs.frames:
        assert f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (120, 160)
        H, W = f.depth.shape
        v, u = np.nonzero((f.labels >= 0) & (f.depth > 0))
        z = f.depth[v, u]
        K = f.K
        pts_cam = np.c_[(u + 0.5 - K[0, 2]) * z / K[0, 0], (v + 0.5 - K[1, 2]) * z / K[1, 1], z]
        pts = pts_cam @ f.T_robot_camera[:3, :3].T + f.T_robot_camera[:3, 3]
        lab = f.labels[v, u]
        # every labelled pixel lies on its link: within the link's size of its origin
        for i in np.unique(lab):
            obj = spec(robot.scene.objects[obs.link_object[i]].name)
            reach = 0.5 * np.linalg.norm(np.r_[obj.footprint, obj.height]) + 0.01
            dist = np.linalg.norm(pts[lab == i] - obs.link_poses[i, :3, 3], axis=1)
            assert np.percentile(dist, 99) < reach
        seen = {int(obs.link_object[i]) for i in np.unique(lab)}
        assert len(seen) >= n_obj - 1  # one object may hide behind another in one view
        assert not np.any(f.labels[f.self_mask] >= 0)


def test_operator_move_puts_object_elsewhere() -> None:
    with PybulletRobot(SMALL, "cluster3_far2", seed=1) as r:
        m = r.scene.operator_moves[0]
        assert r.operator_move()
        pos = r.link_poses()[r.link_object == m.index][0, :3, 3]
        assert np.hypot(pos[0] - m.x, pos[1] - m.y) < 0.1
        assert r.operator_move()
        assert not r.operator_move()


def test_catalogue() -> None:
    assert len(CATALOGUE) >= 12
    names = [o.name for o in CATALOGUE]
    assert len(set(names)) == len(names)
    assert spec("train").kind == "train" and spec("train").links >= 2
    assert any(o.kind == "chain" for o in CATALOGUE)  # the flexible one
    with pytest.raises(ValueError, match="unknown object"):
        spec("teapot")
    for s in SCENES:
        scene = generate_scene(s, 0)
        assert len({p.name for p in scene.objects}) == len(scene.objects)
    with pytest.raises(ValueError):
        generate_scene("nowhere", 0)


def test_articulated_train_is_one_object() -> None:
    scene = generate_scene("cluster4", 0, objects=["train", "caterpillar", "mug", "book"])
    with PybulletRobot(SMALL, scene) as r:
        assert (r.link_object == 0).sum() == 3
        assert (r.link_object == 1).sum() == 4
        obs = r.observe()
        assert len(obs.link_poses) == 3 + 4 + 1 + 1


def test_config_round_trip(tmp_path) -> None:
    path = tmp_path / "robot.json"
    SMALL.dump(path)
    assert RobotConfig.load(path) == SMALL
    path.write_text('{"bogus": 1}')
    with pytest.raises(ValueError, match="unknown"):
        RobotConfig.load(path)
