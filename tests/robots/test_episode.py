"""The simulated segmentation episode (robots.episodes.segmentation) and re-perception of its recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.segmentation.interaction_log import InteractionLog
from robots.reperceive import reperceive
from server.cli import main
from robots.episodes.segmentation import SimEpisode, make_sim_episode


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    rec = tmp_path_factory.mktemp("rec")
    ep = make_sim_episode(scene="cluster4", seed=1, recording_dir=rec)
    ep.rec_dir = rec
    yield ep
    ep.close()


def test_protocol_round(episode: SimEpisode) -> None:
    first = episode.reset()
    n = first["n_parts"]
    assert n > 5 and len(first["positions"]) == n
    info = episode.parts()
    assert len(info["centres"]) == len(info["normals"]) == len(info["clouds"]) == n
    assert all(c.dtype == np.float32 and c.shape[1] == 3 for c in info["clouds"])
    # the camera poses of the views (for the 3-D view's frustums): rigid, above the table,
    # looking down at the scene (OpenCV camera: +z is the viewing direction)
    cams = np.asarray(info["cameras"])
    assert cams.shape == (3, 4, 4)
    for T in cams:
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
        assert T[2, 3] > 0.2 and T[2, 2] < -0.3
    part = int(np.flatnonzero(info["reachable"])[0])
    out = episode.push(part)
    assert out["action"] == part
    assert out["n_parts"] >= n and len(out["observed"]) == out["n_parts"]
    assert set(out["observed"]) <= {-1, 0, 1}
    assert out["observed"][part] in (-1, 1)  # the pushed part moved unless lost
    gt = episode.ground_truth()
    assert len(gt) == out["n_parts"] and set(gt) <= {None, 0, 1, 2, 3}
    assert sum(g is not None for g in gt) >= 0.9 * len(gt)
    json.dumps(episode.save_scene())


def test_bad_pushes_change_nothing(episode: SimEpisode) -> None:
    state = episode.save_scene()
    n = episode.tracker.n_parts
    for bad in (-1, n, 10_000):
        with pytest.raises(ValueError, match="not a part"):
            episode.push(bad)
    with pytest.raises(ValueError):
        episode.push(0, [0.0, 0.0, 1.0])
    with pytest.raises(ValueError):
        episode.push(0, [np.nan, 0.0, 0.0])
    after = episode.save_scene()
    assert after["robot"] == state["robot"] and after["tracker"] == state["tracker"]


def test_a_part_not_found_now_is_not_pushed(episode: SimEpisode) -> None:
    # A part the latest observation did not find sits where it was last seen; the rod would
    # push whatever is there now. It is not offered, and a push of it is refused.
    t = episode.tracker
    reach = np.flatnonzero(episode.parts()["reachable"])
    k = int(reach[0])
    seen = t.last_seen[k]
    state = episode.save_scene()
    try:
        t.last_seen[k] = t.n_steps - 1
        info = episode.parts()
        assert not info["reachable"][k] and not info["found"][k]
        with pytest.raises(ValueError, match="not found in the latest observation"):
            episode.push(k)
        t.last_seen[k] = seen
        after = episode.save_scene()
        assert after["robot"] == state["robot"] and after["tracker"] == state["tracker"]
        assert episode.parts()["reachable"][k]
    finally:
        t.last_seen[k] = seen


def test_save_restore_gives_the_same_next_push(episode: SimEpisode) -> None:
    state = episode.save_scene()
    reach = np.flatnonzero(episode.parts()["reachable"])
    part = int(reach[-1])
    # (pybullet's contact caches are not part of its saved state, so the comparison is
    # restored against restored, not against the live simulation)
    episode.restore_scene(state)
    a = episode.push(part)
    episode.restore_scene(state)
    b = episode.push(part)
    assert a == b


def test_stop_latches(episode: SimEpisode) -> None:
    episode.stop()
    with pytest.raises(RuntimeError):
        episode.push(int(np.flatnonzero(episode.parts()["reachable"])[0]))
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
    from robots.sim import PybulletRobot
    from robots.episodes.segmentation import RobotEpisode

    with PybulletRobot(RobotConfig().with_camera(width=320, height=240), "cluster4", 2) as r:
        ep = RobotEpisode(_ProtocolOnly(r), seed=2)
        first = ep.reset()
        assert first["n_parts"] > 5
        part = int(np.flatnonzero(ep.parts()["reachable"])[0])
        out = ep.push(part)
        assert len(out["observed"]) == out["n_parts"]
        assert set(out["observed"]) <= {-1, 0, 1} and 1 in out["observed"]
        assert ep.ground_truth() == [None] * out["n_parts"]
        state = ep.save_scene()
        assert state["robot"] is None
        json.dumps(state)
        ep.restore_scene(state)
        assert ep.rescan()["action"] is None
