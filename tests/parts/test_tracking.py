"""Parts and tracking on real pybullet renders: coverage, purity, one push, state round-trip."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from core.parts.cloud import View, fuse
from core.parts.push_planning import plan_push
from core.parts.tracker import PartTracker, TrackerConfig
from core.parts.truth import part_links
from robots.config import RobotConfig
from robots.episodes.segmentation import SimEpisode
from robots.scene import Placement, SceneSpec
from robots.sim import PybulletRobot

CFG = RobotConfig().with_camera(width=320, height=240)
#: the key point rules under test alone: the geometric fallback (tests/parts/test_surface_fit.py)
#: would find the parts these tests blind
KEY_POINTS_ONLY = TrackerConfig(surface_fit=False)


def _views(obs) -> list[View]:
    return [View(f.rgb, f.depth, f.K, f.T_robot_camera, ~f.self_mask, f.labels)
            for f in obs.frames]


@pytest.fixture(scope="module")
def apart_scene():
    """Three objects well apart: a push moves exactly one of them."""
    scene = SceneSpec("apart", 0, (
        Placement("shoe_box", 0.56, 0.14, 0.2),
        Placement("book", 0.58, -0.12, -0.3),
        Placement("tissue_box", 0.72, 0.0, 1.4),
    ))
    robot = PybulletRobot(CFG, scene)
    yield robot
    robot.close()


def test_core_parts_is_pure() -> None:
    banned = {"pybullet", "fastapi", "uvicorn", "viser", "robots", "server"}
    for path in Path("core/parts").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for n in names:
                assert n.split(".")[0] not in banned, f"{path} imports {n}"


def test_fuse_drops_table_and_robot(apart_scene: PybulletRobot) -> None:
    obs = apart_scene.observe()
    cloud = fuse(_views(obs))
    assert len(cloud) > 1000
    assert cloud.points[:, 2].min() > 0.006
    # every kept point is on an object (the table and the arm are gone)
    assert np.all(cloud.labels >= 0)
    assert np.allclose(np.linalg.norm(cloud.normals, axis=1)[np.linalg.norm(
        cloud.normals, axis=1) > 0], 1.0)


def test_parts_cover_the_cloud_and_are_pure() -> None:
    with PybulletRobot(CFG, "cluster4", seed=2) as robot:
        obs = robot.observe()
        # without the key point rule for new parts the grid covers the whole cloud; so it
        # does with the geometric fallback, which tracks parts without key points
        for cfg in (TrackerConfig(min_part_keypoints=0, surface_fit=False), TrackerConfig()):
            every = PartTracker(cfg)
            every.first(_views(obs))
            covered = np.zeros(len(every.last.cloud), bool)
            for m in every.last.members:
                covered[m] = True
            assert covered.mean() > 0.95
        # the paper's rule: a part needs key points
        tracker = PartTracker(TrackerConfig(surface_fit=False))
        res = tracker.first(_views(obs))
        assert tracker.n_parts == res.n_new > 8
        assert np.all(res.observed == -1) and np.all(tracker.born == 0)
        p = tracker.last
        covered = np.zeros(len(p.cloud), bool)
        for m in p.members:
            covered[m] = True
        assert covered.mean() > 0.8  # texture-poor patches get no part
        assert min(len(k) for k in tracker.part_keypoints) >= 12
        # every part is a ball of radius r around its centre
        for c, m in zip(tracker.centres, p.members, strict=True):
            assert np.linalg.norm(p.cloud.points[m] - c, axis=1).max() <= 0.06 + 1e-9
        _, _, purity = part_links(p.members, p.cloud.labels, robot.link_object)
        assert np.mean(purity[~np.isnan(purity)] >= 0.9) >= 0.9
        # the plain balls of the paper straddle more
        plain = PartTracker(TrackerConfig(segments=None))
        plain.first(_views(obs))
        _, _, purity_plain = part_links(plain.last.members, plain.last.cloud.labels,
                                        robot.link_object)
        assert np.nanmean(purity_plain) < np.nanmean(purity)


def test_a_push_moves_one_object_and_the_tracker_says_so(apart_scene: PybulletRobot) -> None:
    robot = apart_scene
    saved = robot.save_state()
    tracker = PartTracker()
    tracker.first(_views(robot.observe()))
    links, objs, _ = part_links(tracker.last.members, tracker.last.cloud.labels,
                                robot.link_object)
    target = int(np.flatnonzero(objs == 0)[0])
    plan = plan_push(tracker.last.cloud.points, tracker.centres[target],
                     tracker.normals[target])
    before = robot.link_poses()[:, :3, 3]
    robot.push(plan.start, plan.direction, plan.distance)
    moved_obj = np.linalg.norm(robot.link_poses()[:, :3, 3] - before, axis=1) > 0.03
    assert moved_obj.tolist() == [True, False, False]
    res = tracker.step(_views(robot.observe()), np.random.default_rng(0))
    assert tracker.n_steps == 1
    obs = res.observed[: len(objs)]
    seen = obs >= 0
    # parts of the still objects: seen still, none seen moving
    assert np.all(obs[seen & (objs != 0)] == 0)
    # (parts with fewer than six key points cannot be confirmed: not seen, never wrong)
    assert np.sum(seen & (objs != 0)) >= 0.6 * np.sum(objs != 0)
    # parts of the pushed object that were seen: seen moving, with a displacement near the
    # object's
    assert np.all(obs[seen & (objs == 0)] == 1)
    assert np.sum(seen & (objs == 0)) >= 2
    assert obs[target] == 1
    robot.restore_state(saved)


def test_tracker_state_round_trip(apart_scene: PybulletRobot) -> None:
    tracker = PartTracker(TrackerConfig(radius=0.05))
    tracker.first(_views(apart_scene.observe()))
    again = PartTracker.load(tracker.save())
    assert again.config == tracker.config
    np.testing.assert_array_equal(again.centres, tracker.centres)
    np.testing.assert_array_equal(again.born, tracker.born)
    for a, b in zip(again.part_keypoints, tracker.part_keypoints, strict=True):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
    # a still scene observed again: every seen part still, from the saved and the live one
    views = _views(apart_scene.observe())
    r1 = tracker.step(views, np.random.default_rng(1))
    r2 = again.step(views, np.random.default_rng(1))
    np.testing.assert_array_equal(r1.observed, r2.observed)
    assert np.all(r1.observed[: len(again.born)] <= 0)
    assert np.mean(r1.observed >= 0) > 0.6  # parts with < 6 key points stay unseen


def test_push_plan_starts_in_free_space() -> None:
    rng = np.random.default_rng(0)
    # a 10 cm cube of points centred at (0.6, 0, 0.05)
    pts = rng.uniform(-0.05, 0.05, (3000, 3)) + np.array([0.6, 0.0, 0.05])
    centre = np.array([0.55, 0.0, 0.05])
    plan = plan_push(pts, centre, np.array([-1.0, 0.0, 0.0]))
    np.testing.assert_allclose(plan.direction, [1.0, 0.0, 0.0])
    assert plan.start[0] < 0.55 - 0.008 and plan.start[2] == pytest.approx(0.025)
    assert np.min(np.linalg.norm(pts[:, :2] - plan.start[:2], axis=1)) > 0.008
    # a top-face part is pushed towards the scene's centre
    top = plan_push(pts, np.array([0.64, 0.0, 0.1]), np.array([0.0, 0.0, 1.0]))
    assert top.direction[0] < -0.9
    with pytest.raises(ValueError):
        plan_push(pts, centre, np.array([-1.0, 0, 0]), direction=np.array([0.0, 0, 1]))


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        TrackerConfig(radius=0)
    with pytest.raises(ValueError):
        TrackerConfig(min_inliers=2)
    with pytest.raises(ValueError):
        TrackerConfig(move_rotation=-1.0)
    with pytest.raises(ValueError, match="turn_support"):
        TrackerConfig(turn_support=-1)
    with pytest.raises(ValueError):
        PartTracker().step([], np.random.default_rng(0))


def test_a_part_without_key_points_reads_its_movement_off_its_segment(
        apart_scene: PybulletRobot) -> None:
    """Segment fits: a part whose own key points cannot be matched is still seen moving,
    by the fit of its surface segment; without segment fits it is not seen."""
    robot = apart_scene
    saved = robot.save_state()
    try:
        tracker = PartTracker(KEY_POINTS_ONLY)
        tracker.first(_views(robot.observe()))
        _, objs, _ = part_links(tracker.last.members, tracker.last.cloud.labels,
                                robot.link_object)
        on0 = np.flatnonzero(objs == 0)
        # a part of object 0 that shares its segment with others
        shared = [i for i in on0 if np.sum(tracker.part_segment[on0]
                                           == tracker.part_segment[i]) >= 2]
        assert shared
        j = int(shared[0])
        # its key points no longer describe anything in the scene: its own fit must fail
        pk = tracker.part_keypoints[j]
        tracker.part_keypoints[j] = type(pk)(pk.points, np.zeros_like(pk.descriptors) + 255.0,
                                             pk.view)
        state = tracker.save()
        plan = plan_push(tracker.last.cloud.points, tracker.centres[j], tracker.normals[j])
        robot.push(plan.start, plan.direction, plan.distance)
        views = _views(robot.observe())
        with_seg = PartTracker.load(state)
        without = PartTracker.load({**state, "config": {**state["config"],
                                                        "segment_fit": False,
                                                        "still_check": False}})
        r_with = with_seg.step(views, np.random.default_rng(0))
        r_without = without.step(views, np.random.default_rng(0))
        assert r_without.observed[j] == -1
        assert r_with.observed[j] == 1
        # its centre followed its object (the truth: object 0's link motion)
        assert r_with.displacement[j] > 0.03
        # parts of the other objects: nothing is seen moving either way
        others = np.flatnonzero(objs != 0)
        assert np.all(r_with.observed[others] <= 0)
    finally:
        robot.restore_state(saved)


def test_a_part_no_fit_finds_is_found_by_its_surface(apart_scene: PybulletRobot) -> None:
    """Surface checks: a part whose key points match nothing is found still by its kept
    surface and colours when its object did not move, and found where a neighbour's fit
    says (refined by ICP, checked by surface and colour) when it did; without the checks
    it is not seen."""
    robot = apart_scene
    saved = robot.save_state()
    try:
        cfg = TrackerConfig(segment_fit=False, surface_fit=False)
        tracker = PartTracker(cfg)
        tracker.first(_views(robot.observe()))
        links, objs, _ = part_links(tracker.last.members, tracker.last.cloud.labels,
                                    robot.link_object)
        on0 = np.flatnonzero(objs == 0)
        others = np.flatnonzero((objs >= 0) & (objs != 0))
        assert len(on0) >= 3 and len(others) >= 2
        blind = [int(on0[0]), int(others[0])]  # one on the pushed object, one elsewhere
        for j in blind:
            pk = tracker.part_keypoints[j]
            tracker.part_keypoints[j] = type(pk)(pk.points,
                                                 np.zeros_like(pk.descriptors) + 255.0, pk.view)
        state = tracker.save()
        poses0 = robot.link_poses()
        centre0 = tracker.centres[blind[0]].copy()
        plan = plan_push(tracker.last.cloud.points, tracker.centres[on0[1]],
                         tracker.normals[on0[1]])
        robot.push(plan.start, plan.direction, plan.distance)
        views = _views(robot.observe())
        poses1 = robot.link_poses()
        checked = PartTracker.load(state)
        plain = PartTracker.load({**state, "config": {**state["config"],
                                                      "still_check": False}})
        r = checked.step(views, np.random.default_rng(0))
        r_plain = plain.step(views, np.random.default_rng(0))
        assert r_plain.observed[blind[0]] == -1 and r_plain.observed[blind[1]] == -1
        assert r.observed[blind[1]] == 0  # its object stood: seen still
        assert r.observed[blind[0]] == 1  # moved with its object
        T0, T1 = poses0[links[blind[0]]], poses1[links[blind[0]]]
        truth = T1[:3, :3] @ (T0[:3, :3].T @ (centre0 - T0[:3, 3])) + T1[:3, 3]
        assert np.linalg.norm(truth - centre0) > 0.03
        assert np.linalg.norm(checked.centres[blind[0]] - truth) < 0.015
    finally:
        robot.restore_state(saved)


def test_a_fit_its_surface_does_not_follow_is_rejected(apart_scene: PybulletRobot) -> None:
    """Surface check: key points that agree on a transform the part's surface does not
    follow (here: its stored key points 7 cm above where they were seen, so that RANSAC
    accepts a 7 cm drop into the table) give no movement; without the check it is false
    movement. The part is then seen still by its surface."""
    robot = apart_scene
    tracker = PartTracker(TrackerConfig())
    tracker.first(_views(robot.observe()))
    j = int(np.argmax([len(k) for k in tracker.part_keypoints]))
    pk = tracker.part_keypoints[j]
    tracker.part_keypoints[j] = type(pk)(pk.points + [0.0, 0.0, 0.07], pk.descriptors,
                                         pk.view)
    state = tracker.save()
    views = _views(robot.observe())
    off = PartTracker.load({**state, "config": {**state["config"], "surface_check": 0.0,
                                                "still_check": False}})
    r_off = off.step(views, np.random.default_rng(0))
    r_on = PartTracker.load(state).step(views, np.random.default_rng(0))
    assert r_off.observed[j] == 1 and r_off.displacement[j] > 0.06
    assert r_on.observed[j] == 0


def test_a_part_lost_for_longer_is_found_again_anywhere(apart_scene: PybulletRobot) -> None:
    """Re-finding: object 1 is taken away for two observations and put back 15 cm off; its
    parts are looked for in the whole scene, found, and their centres follow the object
    (their observation stays "not seen": when it moved is not known)."""
    robot = apart_scene
    saved = robot.save_state()
    try:
        cfg = TrackerConfig(search_radius=0.0, surface_fit=False)  # local search: within r of a part only
        tracker = PartTracker(cfg)
        tracker.first(_views(robot.observe()))
        links, objs, _ = part_links(tracker.last.members, tracker.last.cloud.labels,
                                    robot.link_object)
        on1 = np.flatnonzero(objs == 1)
        assert len(on1) >= 2
        before = tracker.centres[on1].copy()
        robot.move_object(1, 1.6, -0.8, -0.3)  # out of every view
        tracker.step(_views(robot.observe()), np.random.default_rng(0))
        tracker.step(_views(robot.observe()), np.random.default_rng(1))
        robot.move_object(1, 0.50, -0.25, -0.3)  # back, 15 cm from where it was
        views = _views(robot.observe())
        state = tracker.save()
        no_refind = PartTracker.load({**state, "config": {**state["config"], "refind": False}})
        res = tracker.step(views, np.random.default_rng(2))
        no_refind.step(views, np.random.default_rng(2))
        moved = np.linalg.norm(tracker.centres[on1] - before, axis=1)
        stayed = np.linalg.norm(no_refind.centres[on1] - before, axis=1)
        # without re-finding none is found where the object went
        assert not np.any(stayed > 0.1)
        # with it, most of its parts are, and carried about as far as the object went
        found = moved > 0.1
        assert found.mean() >= 0.6
        assert np.all(np.abs(moved[found] - np.hypot(0.08, 0.13)) < 0.03)
        # found again after a loss: moved, but when is not known
        assert np.all(res.observed[on1[found]] == -1)
        # the other objects' parts: found still (and not carried off)
        others = np.flatnonzero(objs != 1)
        assert np.all(res.observed[others] <= 0)
    finally:
        robot.restore_state(saved)


def test_growing_model_keeps_key_points_of_earlier_observations(
        apart_scene: PybulletRobot) -> None:
    """model_steps = 2: after a second observation a seen part holds the key points of both;
    the state round-trips with them."""
    tracker = PartTracker(TrackerConfig(model_steps=2, model_fallback=False, surface_fit=False))
    tracker.first(_views(apart_scene.observe()))
    n0 = [len(k) for k in tracker.part_keypoints]
    res = tracker.step(_views(apart_scene.observe()), np.random.default_rng(0))
    seen = np.flatnonzero(res.observed[: len(n0)] == 0)
    assert len(seen) > 3
    for i in seen:
        steps = tracker.part_kp_step[i]
        assert len(tracker.part_keypoints[i]) > n0[i]
        assert set(steps.tolist()) == {0, 1}
    again = PartTracker.load(tracker.save())
    for a, b in zip(again.part_kp_step, tracker.part_kp_step, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError):
        TrackerConfig(model_steps=0)


def test_older_key_points_find_a_part_its_latest_do_not(apart_scene: PybulletRobot) -> None:
    """The growing model (here as a fallback): part j's latest key points match nothing;
    with model_steps = 2 its key points of the observation before find it (seen moving after
    a push of its object), with model_steps = 1 it is not seen."""
    robot = apart_scene
    saved = robot.save_state()
    try:
        tracker = PartTracker(TrackerConfig(model_steps=2, model_fallback=True, surface_fit=False,
                                            segment_fit=False, carry_lost=False,
                                            still_check=False))
        tracker.first(_views(robot.observe()))
        tracker.step(_views(robot.observe()), np.random.default_rng(0))
        _, objs, _ = part_links(tracker.last.members, tracker.last.cloud.labels,
                                robot.link_object)
        j = int(np.flatnonzero(objs[: len(tracker.born)] == 0)[0])
        pk, steps = tracker.part_keypoints[j], tracker.part_kp_step[j]
        assert set(steps.tolist()) == {0, 1}
        desc = pk.descriptors.copy()
        desc[steps == 1] = 255.0  # the latest look at it matches nothing
        tracker.part_keypoints[j] = type(pk)(pk.points, desc, pk.view)
        state = tracker.save()
        plan = plan_push(tracker.last.cloud.points, tracker.centres[j], tracker.normals[j])
        robot.push(plan.start, plan.direction, plan.distance)
        views = _views(robot.observe())
        one = PartTracker.load({**state, "config": {**state["config"], "model_steps": 1}})
        two = PartTracker.load(state)
        assert one.step(views, np.random.default_rng(3)).observed[j] == -1
        assert two.step(views, np.random.default_rng(3)).observed[j] == 1
    finally:
        robot.restore_state(saved)


def _turn_box(robot: PybulletRobot, pivot: np.ndarray, link: int, degrees: float) -> None:
    """Turn object 0 (the shoe box, yaw 0.2 rad in `apart_scene`) by `degrees` about the
    table point `pivot`; `link` is the box's link (for its pose)."""
    base = robot.link_poses()[link][:2, 3]
    turn = np.radians(degrees)
    c, s = np.cos(turn), np.sin(turn)
    x, y = pivot + np.array([[c, -s], [s, c]]) @ (base - pivot)
    robot.move_object(0, float(x), float(y), 0.2 + turn)


def _first_parts(robot: PybulletRobot, config: TrackerConfig
                 ) -> tuple[PartTracker, np.ndarray, np.ndarray]:
    """A tracker that has seen the robot's scene once, and each part's link and object."""
    tracker = PartTracker(config)
    tracker.first(_views(robot.observe()))
    links, objs, _ = part_links(tracker.last.members, tracker.last.cloud.labels,
                                robot.link_object)
    return tracker, links, objs


def _with(tracker: PartTracker, **changes) -> PartTracker:
    """A copy of `tracker`'s state under other settings."""
    state = tracker.save()
    return PartTracker.load({**state, "config": {**state["config"], **changes}})


def _turn_keypoints(tracker: PartTracker, j: int, degrees: float) -> None:
    """Turn part j's stored key points about their centre, as a noisy fit would see them."""
    pk = tracker.part_keypoints[j]
    a = np.radians(degrees)
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    c = pk.points.mean(axis=0)
    tracker.part_keypoints[j] = type(pk)((pk.points - c) @ Rz.T + c, pk.descriptors, pk.view)


def test_a_part_turned_in_place_moved(apart_scene: PybulletRobot) -> None:
    """Rotation rule: the shoe box turned by 25 degrees about one of its parts leaves that
    part's centre where it was (< 3 cm), so the displacement rule alone calls it still; with
    `move_rotation` (10 degrees) it moved, and the measured rotation is the true one. The
    other objects stay still either way."""
    robot = apart_scene
    saved = robot.save_state()
    try:
        tracker, links, objs = _first_parts(robot, TrackerConfig())
        on0 = np.flatnonzero(objs == 0)
        j = int(on0[np.argmax([len(tracker.part_keypoints[i]) for i in on0])])
        _turn_box(robot, tracker.centres[j, :2].copy(), links[j], 25.0)
        views = _views(robot.observe())
        plain = _with(tracker, move_rotation=0.0, motion_consensus=False)
        r = tracker.step(views, np.random.default_rng(0))
        r_plain = plain.step(views, np.random.default_rng(0))
        assert r.displacement[j] < 0.03
        assert r.observed[j] == 1 and abs(r.rotation[j] - 25.0) < 5.0
        assert r_plain.observed[j] == 0
        others = np.flatnonzero((objs >= 0) & (objs != 0))
        assert np.all(r.observed[others] <= 0) and np.all(r_plain.observed[others] <= 0)
    finally:
        robot.restore_state(saved)


def test_the_parts_of_one_turn_decide_together(apart_scene: PybulletRobot) -> None:
    """Motion consensus: the shoe box turned by 8 degrees (below the rotation rule's 10) about
    one of its parts leaves the parts beside the pivot under 3 cm while the far end moves
    more. Each part on its own: some still, some moved, one object cut in two. Deciding
    together (the same rigid motion), every found part of the box moved; the other objects
    stay still either way."""
    robot = apart_scene
    saved = robot.save_state()
    try:
        tracker, links, objs = _first_parts(robot, TrackerConfig())
        on0 = np.flatnonzero(objs == 0)
        ends = tracker.centres[on0, :2]
        far = np.linalg.norm(ends[:, None] - ends[None], axis=2)
        a, _ = np.unravel_index(np.argmax(far), far.shape)
        # about one end of the box: the other end swings furthest
        _turn_box(robot, ends[a].copy(), links[on0[a]], 8.0)
        views = _views(robot.observe())
        alone = _with(tracker, motion_consensus=False)
        r = tracker.step(views, np.random.default_rng(0))
        r_alone = alone.step(views, np.random.default_rng(0))
        seen = on0[r_alone.observed[on0] >= 0]
        assert np.any(r_alone.observed[seen] == 0) and np.any(r_alone.observed[seen] == 1)
        assert np.all(r.observed[on0[r.observed[on0] >= 0]] == 1)
        others = np.flatnonzero((objs >= 0) & (objs != 0))
        assert np.all(r.observed[others] <= 0) and np.all(r_alone.observed[others] <= 0)
    finally:
        robot.restore_state(saved)


def test_a_fit_turned_by_noise_on_a_still_part_is_still(apart_scene: PybulletRobot) -> None:
    """Rotation rule guard: a part whose stored key points are turned by 12 degrees about
    their centre (as a noisy fit on few key points would be) gets a fit that turns it by about
    12 degrees, but nothing moved and its kept surface is where it was: still, not moved."""
    robot = apart_scene
    tracker = PartTracker(TrackerConfig())
    tracker.first(_views(robot.observe()))
    j = int(np.argmax([len(k) for k in tracker.part_keypoints]))
    _turn_keypoints(tracker, j, 12.0)
    r = tracker.step(_views(robot.observe()), np.random.default_rng(0))
    assert r.n_inliers[j] >= 6 and r.rotation[j] > 10.0
    assert r.displacement[j] < 0.03
    assert r.observed[j] == 0
    assert np.all(r.observed <= 0)


def test_a_turn_on_few_key_points_does_not_count(apart_scene: PybulletRobot) -> None:
    """Turn support: the tissue box slid by 2 cm (under the 3 cm rule), not turned. One part
    of it keeps 10 of its key points, turned by 12 degrees about their centre (a fit on that
    few is that noisy): its fit turns it by about 12 degrees on under 20 inliers. With
    `turn_support` 20 that turn does not count and the part is still, as the rest of the
    box; with every turn counting (0, the default) it is "moved" and the box cut in two."""
    robot = apart_scene
    saved = robot.save_state()
    try:
        tracker, _, objs = _first_parts(robot, TrackerConfig(turn_support=20))
        on2 = np.flatnonzero(objs == 2)
        j = int(on2[np.argmax([len(tracker.part_keypoints[i]) for i in on2])])
        tracker.part_keypoints[j] = tracker.part_keypoints[j].take(np.arange(10))
        tracker.part_kp_step[j] = tracker.part_kp_step[j][:10]
        _turn_keypoints(tracker, j, 12.0)
        robot.move_object(2, 0.74, 0.0, 1.4)
        views = _views(robot.observe())
        every = _with(tracker, turn_support=0)
        r = tracker.step(views, np.random.default_rng(0))
        r_every = every.step(views, np.random.default_rng(0))
        assert r.displacement[j] < 0.03 and r.rotation[j] > 10.0 and r.n_inliers[j] < 20
        assert r_every.observed[j] == 1
        assert r.observed[j] == 0
        assert np.all(r.observed[on2] <= 0) and np.any(r.observed[on2] == 0)
    finally:
        robot.restore_state(saved)


def test_a_part_carried_to_an_edge_stays_on_its_own_object() -> None:
    """Anchor by surface: in scene 9 of `nudge bench pipeline --seed 0` (sponge, book, jam jar
    and toy block touching) the first two pushes (the plans of parts 11 and 9) carry a part of
    the book and one of the toy block to where the cloud point nearest their centre is on the
    object beside them. Re-anchored on that point's segment, they go over to the neighbour for
    good; re-anchored where their carried surface lands, every part found stays on the object
    it was born on."""
    hopped = {}
    for on in (True, False):
        ep = SimEpisode("cluster4", 9, tracker=TrackerConfig(anchor_by_surface=on))
        try:
            ep.reset()
            for part in (11, 9):
                ep.push(ep.parts().plans[part])
            p = ep.tracker.last
            _, now, _ = part_links(p.members, p.cloud.labels, ep.robot.link_object)
            birth = np.array([-1 if g is None else int(g) for g in ep.ground_truth()])
            birth = birth[: len(now)]
            hopped[on] = int(np.sum((now >= 0) & (birth >= 0) & (now != birth)))
        finally:
            ep.close()
    assert hopped[False] >= 1 and hopped[True] == 0, hopped
