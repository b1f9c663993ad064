"""The simulated segmentation episode (robots.episodes.segmentation) and re-perception of its recording."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from core.segmentation.interaction_log import InteractionLog
from robots.episodes.protocol import SegmentationEpisode
from robots.episodes.segmentation import SimEpisode
from robots.episodes.types import FirstLook, PartsView, PlannedPush, PushOutcome
from robots.reperceive import reperceive
from server.cli import main


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    rec = tmp_path_factory.mktemp("rec")
    ep = SimEpisode(scene="cluster4", seed=1, recording_dir=rec)
    ep.rec_dir = rec
    yield ep
    ep.close()


def _same(a, b) -> bool:
    """Field by field equality of two result dataclasses (they compare by identity)."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def _reachable(view: PartsView) -> np.ndarray:
    return np.flatnonzero(view.reachable)


class _PushSpy:
    """Wraps a robot's push and records exactly what the robot was asked to do."""

    def __init__(self, push) -> None:
        self._push = push
        self.calls: list[tuple[np.ndarray, np.ndarray, float | None]] = []

    def __call__(self, start, direction, distance=None):
        self.calls.append((np.array(start, float, copy=True), np.array(direction, float, copy=True),
                           None if distance is None else float(distance)))
        return self._push(start, direction, distance)


def _nothing_moved(before: dict, after: dict) -> None:
    assert after["robot"] == before["robot"]
    assert after["tracker"] == before["tracker"]
    assert after["recording"] == before["recording"]


def _manifest(episode: SimEpisode) -> dict:
    return json.loads((episode.recorder.folder / "manifest.json").read_text(encoding="utf-8"))


def test_protocol_round(episode: SimEpisode) -> None:
    assert isinstance(episode, SegmentationEpisode)
    first = episode.reset()
    assert isinstance(first, FirstLook)
    n = first.n_parts
    assert n > 5 and first.positions.shape == (n, 3)
    info = episode.parts()
    assert isinstance(info, PartsView)
    assert info.n_parts == len(info.plans) == n
    assert len(info.centres) == len(info.normals) == len(info.clouds) == len(info.found) == n
    assert all(c.dtype == np.float32 and c.shape[1] == 3 for c in info.clouds)
    assert info.reachable.dtype == bool and info.reachable.shape == (n,)
    assert all((p is not None) == r for p, r in zip(info.plans, info.reachable, strict=True))
    # the camera poses of the views (for the 3-D view's frustums): rigid, above the table,
    # looking down at the scene (OpenCV camera: +z is the viewing direction)
    cams = np.asarray(info.cameras)
    assert cams.shape == (3, 4, 4)
    for T in cams:
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
        assert T[2, 3] > 0.2 and T[2, 2] < -0.3
    # the geometry survives its JSON form (what the server stores with a step)
    back = PartsView.from_geometry_json(json.loads(json.dumps(info.geometry_json())))
    assert np.array_equal(back.centres, info.centres) and np.array_equal(back.reachable,
                                                                         info.reachable)
    part = int(_reachable(info)[0])
    out = episode.push(info.plans[part])
    assert isinstance(out, PushOutcome)
    assert out.action == part
    assert out.n_parts >= n and len(out.observed) == out.n_parts
    assert out.positions.shape == (out.n_parts, 3)
    assert set(out.observed.tolist()) <= {-1, 0, 1}
    assert out.observed[part] in (-1, 1)  # the pushed part moved unless lost
    gt = episode.ground_truth()
    assert len(gt) == out.n_parts and set(gt) <= {None, 0, 1, 2, 3}
    assert sum(g is not None for g in gt) >= 0.9 * len(gt)
    json.dumps(episode.save_scene())


def test_every_plan_pushes_into_the_visible_surface(episode: SimEpisode, monkeypatch) -> None:
    view = episode.parts()
    assert view.n_parts == episode.tracker.n_parts
    reach = _reachable(view)
    assert len(reach) > 5
    side = 0
    for i, plan in enumerate(view.plans):
        if plan is None:
            continue
        assert isinstance(plan, PlannedPush)
        assert plan.part == i
        d = np.asarray(plan.direction)
        assert d.shape == (3,) and abs(np.linalg.norm(d) - 1.0) < 1e-9 and d[2] == 0.0
        assert 0.0 < plan.distance <= 0.3
        n = view.normals[i]
        if np.linalg.norm(n[:2]) >= 0.35 * np.linalg.norm(n):
            side += 1
            assert float(d[:2] @ n[:2]) < 0.0, f"part {i}: the plan pushes out of its surface"
        # plan() plans the same push as parts() does
        again = episode.plan(i)
        assert again.part == i
        assert np.array_equal(again.start, plan.start)
        assert np.array_equal(again.direction, plan.direction)
        assert again.distance == plan.distance
    assert side > 5  # the check above is not empty

    # push(plan) executes and records exactly the plan, for a few of them
    spy = _PushSpy(episode.robot.push)
    monkeypatch.setattr(episode.robot, "push", spy)
    state = episode.save_scene()
    try:
        for k in sorted({int(reach[0]), int(reach[len(reach) // 2]), int(reach[-1])}):
            episode.restore_scene(state)
            now = episode.parts()
            plan = now.plans[k]
            assert plan is not None and plan.part == k
            n_calls = len(spy.calls)
            out = episode.push(plan)
            assert out.action == k
            assert len(spy.calls) == n_calls + 1
            start, direction, distance = spy.calls[-1]
            assert np.array_equal(start, plan.start)
            assert np.array_equal(direction, plan.direction)
            assert distance == plan.distance
            entry = _manifest(episode)["observations"][-1]
            assert entry["kind"] == "push" and entry["action"] == k
            assert entry["push"]["start"] == plan.start.tolist()
            assert entry["push"]["direction"] == plan.direction.tolist()
            assert entry["push"]["distance"] == plan.distance
            assert entry["push"]["part_centre"] == now.centres[k].tolist()
    finally:
        episode.restore_scene(state)


def test_bad_pushes_change_nothing(episode: SimEpisode) -> None:
    state = episode.save_scene()
    n = episode.tracker.n_parts
    view = episode.parts()
    k = int(_reachable(view)[0])
    good = view.plans[k]
    for bad in (-1, n, 10_000):
        with pytest.raises(ValueError, match="not a part"):
            episode.plan(bad)
        with pytest.raises(ValueError, match="not a part"):
            episode.push(PlannedPush(bad, good.start, good.direction, good.distance))
    with pytest.raises(ValueError, match="horizontal part"):
        episode.plan(k, [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="unit vector in the table plane"):
        episode.push(PlannedPush(k, good.start, np.array([0.0, 0.0, 1.0]), good.distance))
    with pytest.raises(ValueError, match="horizontal part"):
        episode.plan(k, [np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        episode.push(PlannedPush(k, good.start, np.array([np.nan, 0.0, 0.0]), good.distance))
    after = episode.save_scene()
    _nothing_moved(state, after)


def test_push_refuses_a_bad_plan_and_nothing_moves(episode: SimEpisode, monkeypatch) -> None:
    spy = _PushSpy(episode.robot.push)
    monkeypatch.setattr(episode.robot, "push", spy)
    state = episode.save_scene()
    n = episode.tracker.n_parts
    view = episode.parts()
    k = int(_reachable(view)[0])
    good = view.plans[k]
    ws = episode.robot.workspace
    d = np.asarray(good.direction, float)

    def refused(plan, match: str) -> None:
        with pytest.raises(ValueError, match=match):
            episode.push(plan)

    # a start outside the workspace: beyond x, below the table, out of reach
    for start in (good.start + [1.0, 0.0, 0.0], np.r_[good.start[:2], -0.05],
                  np.array([ws.x[1], ws.y[1], good.start[2]])):
        refused(PlannedPush(k, np.asarray(start, float), d, good.distance), "outside the workspace")
    # a start inside whose push leaves it
    edge = np.array([min(ws.x[1], ws.reach) - 0.04, 0.0, good.start[2]])
    assert ws.contains(edge)
    refused(PlannedPush(k, edge, np.array([1.0, 0.0, 0.0]), good.distance), "outside the workspace")
    # a direction that is not a unit vector in the table plane
    tilted = np.r_[d[:2], 0.5]
    for bad in (2.0 * d, 0.5 * d, np.zeros(3), tilted / np.linalg.norm(tilted),
                np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])):
        refused(PlannedPush(k, good.start, bad, good.distance), "unit vector in the table plane")
    for bad in (np.array([np.nan, 0.0, 0.0]), np.array([np.inf, 0.0, 0.0]), d[:2]):
        refused(PlannedPush(k, good.start, bad, good.distance), "finite start and direction")
    # a distance outside (0, 0.3] m
    for dist in (0.0, -0.05, 0.31, np.nan):
        refused(PlannedPush(k, good.start, d, dist), "distance")
    # an unknown part id
    for part in (-1, n, n + 1, 10_000, True, 1.0, "0", None):
        refused(PlannedPush(part, good.start, d, good.distance), "not a part")  # type: ignore[arg-type]
    # not a PlannedPush (the old API's part id, its JSON, a tuple, nothing)
    for bad in (k, np.int64(k), good.to_json(), (k, good.start, d, good.distance), None):
        refused(bad, "PlannedPush")  # type: ignore[arg-type]
    assert spy.calls == []
    after = episode.save_scene()
    _nothing_moved(state, after)
    # and the good plan still goes
    out = episode.push(good)
    assert out.action == k and len(spy.calls) == 1


def test_a_part_not_found_now_is_not_pushed(episode: SimEpisode) -> None:
    # A part the latest observation did not find sits where it was last seen; the rod would
    # push whatever is there now. It is not offered, and a push of it is refused.
    t = episode.tracker
    view = episode.parts()
    k = int(_reachable(view)[0])
    plan = view.plans[k]
    state = episode.save_scene()
    try:
        t.found[k] = False
        info = episode.parts()
        assert info.plans[k] is None
        assert not info.reachable[k] and not info.found[k]
        with pytest.raises(ValueError, match="not found in the latest observation"):
            episode.push(plan)
        with pytest.raises(ValueError, match="not found in the latest observation"):
            episode.plan(k)
        t.found[k] = True
        after = episode.save_scene()
        _nothing_moved(state, after)
        assert episode.parts().reachable[k]
    finally:
        t.found[k] = True


def test_save_restore_gives_the_same_next_push(episode: SimEpisode) -> None:
    state = episode.save_scene()
    part = int(_reachable(episode.parts())[-1])
    # (pybullet's contact caches are not part of its saved state, so the comparison is
    # restored against restored, not against the live simulation)
    episode.restore_scene(state)
    pa = episode.parts().plans[part]
    a = episode.push(pa)
    episode.restore_scene(state)
    pb = episode.parts().plans[part]
    b = episode.push(pb)
    assert _same(pa, pb)
    assert _same(a, b)


def test_stop_latches(episode: SimEpisode) -> None:
    plan = episode.parts().plans[int(_reachable(episode.parts())[0])]
    episode.stop()
    try:
        with pytest.raises(RuntimeError):
            episode.push(plan)
    finally:
        episode.reset_stop()


def test_reperceive_recording(episode: SimEpisode, tmp_path, capsys) -> None:
    log = reperceive(str(episode.rec_dir))
    assert log.n_steps >= 2
    assert log.ground_truth is not None
    # another radius: other parts, same pushes
    log2 = reperceive(str(episode.rec_dir), radius=0.08)
    assert log2.n_steps == log.n_steps
    assert log2.n_parts < log.n_parts
    out = tmp_path / "log.json"
    assert main(["reperceive", str(episode.rec_dir), "--radius", "0.05", "--out", str(out)]) == 0
    assert InteractionLog.load(out).provenance["settings"]["part_radius"] == 0.05
    assert main(["reperceive", str(tmp_path)]) == 2
    assert main(["reperceive", str(episode.rec_dir), "--radius", "-1"]) == 2
    assert "error" in capsys.readouterr().err


class _ProtocolOnly:
    """The simulator seen through the Robot protocol alone, as a real driver would be: no
    reset, no saved state, no labels or link poses."""

    def __init__(self, robot) -> None:
        self._r = robot

    config = property(lambda self: self._r.config)
    workspace = property(lambda self: self._r.workspace)

    def observe(self, views=None):
        from dataclasses import replace

        obs = self._r.observe(views)
        frames = tuple(replace(f, labels=None) for f in obs.frames)
        return replace(obs, frames=frames, link_poses=None, link_object=None,
                       object_names=None)

    def push(self, start, direction, distance=None):
        return self._r.push(start, direction, distance)

    def stop(self) -> None:
        self._r.stop()

    def reset_stop(self) -> None:
        self._r.reset_stop()

    def state(self):
        return self._r.state()


def test_episode_on_a_protocol_only_robot() -> None:
    from robots.config import RobotConfig
    from robots.episodes.segmentation import RobotEpisode
    from robots.sim import PybulletRobot

    with PybulletRobot(RobotConfig().with_camera(width=320, height=240), "cluster4", 2) as r:
        ep = RobotEpisode(_ProtocolOnly(r), seed=2)
        first = ep.reset()
        assert first.n_parts > 5
        view = ep.parts()
        # a part inside the cluster: its push moves an object (a part on the cluster's rim may
        # be pushed past its object's edge and move nothing)
        reach = _reachable(view)
        middle = np.asarray(view.centres)[reach].mean(axis=0)
        part = int(reach[np.argmin(np.linalg.norm(np.asarray(view.centres)[reach] - middle, axis=1))])
        out = ep.push(view.plans[part])
        assert out.action == part
        assert len(out.observed) == out.n_parts
        assert set(out.observed.tolist()) <= {-1, 0, 1} and 1 in out.observed
        assert ep.ground_truth() == [None] * out.n_parts
        state = ep.save_scene()
        assert state["robot"] is None
        json.dumps(state)
        ep.restore_scene(state)
        again = ep.rescan()
        assert again.action is None
        assert len(again.observed) == again.n_parts and set(again.observed.tolist()) == {-1}


def test_parts_a_rescan_does_not_find_again_are_not_found_planned_or_counted_on() -> None:
    """A rescan keeps the step count, so "seen at the latest step" cannot tell a part the
    rescan found from one it did not: the parts of an object the operator moved away that
    were not found at its new place are not found (shown, planned, pushed or counted on to
    report the next push), and a push then finds what it sees."""
    from core.parts.tracker import PartTracker
    from core.segmentation.interaction_log import UNSEEN
    from core.segmentation.policy import expected_observable

    ep = SimEpisode(scene="cluster3_far2", seed=0)
    try:
        first = ep.reset()
        before = ep.parts().centres.copy()
        log = InteractionLog(first.n_parts, np.zeros(0, np.int64),
                             np.zeros((0, first.n_parts), np.int8), positions=first.positions)
        out = ep.rescan()  # the first operator move: object 3 beside the cluster
        log = log.extend(None, out.observed, out.n_parts, out.positions)
        view = ep.parts()
        truth = np.array([-1 if g is None else g for g in ep.ground_truth()])
        lost = np.flatnonzero(~view.found)
        assert len(lost) > 0 and set(truth[lost].tolist()) == {3}
        # they are where they were before object 3 was moved (with its turn, 6 cm away)
        assert np.array_equal(view.centres[lost], before[lost])
        assert all(view.plans[i] is None for i in lost)
        with pytest.raises(ValueError, match="not found"):
            ep.plan(int(lost[0]))
        assert expected_observable(log)[lost].all()  # the log's last row alone counts them
        assert not expected_observable(log, view.found)[lost].any()
        # kept with the tracker's state
        assert np.array_equal(PartTracker.load(ep.tracker.save()).found, ep.tracker.found)
        part = next(i for i, p in enumerate(view.plans) if p is not None)
        res = ep.push(view.plans[part])
        log = log.extend(res.action, res.observed, res.n_parts, res.positions)
        seen = log.observed[-1] != UNSEEN
        assert seen.any() and not np.any(seen & ~ep.parts().found)
    finally:
        ep.close()
