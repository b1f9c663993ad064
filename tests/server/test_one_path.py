"""One loop, one path: what the operator does through REST, in sequences.

Reads stay reads; bad input is refused when it is given; a refused or failed act never
strands a session; proposals carry the episode's planned pushes, and approving executes
exactly them; one viewpoint convention from REST to the 3-D view."""

from __future__ import annotations

import os
import signal
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from core.recognition.view_sphere import to_unit

AUTH = {"Authorization": "Bearer test-operator-token"}


def _started(client: TestClient, sid: str, timeout: float = 240.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = client.get(f"/api/sessions/{sid}").json()
        if s["robot_started"] and s["status"] != "starting":
            return s
        assert s["status"] != "error", s
        time.sleep(0.05)
    raise AssertionError("the robot did not start")


def _proposal(client: TestClient, sid: str) -> dict[str, Any]:
    for _ in range(20):
        r = client.get(f"/api/sessions/{sid}/proposal")
        if r.status_code != 503:
            assert r.status_code == 200, r.text
            return r.json()
    raise AssertionError("no proposal")


def _approve_and_interrupt(client: TestClient, sid: str, proposal_id: str, interrupt) -> Any:
    """Approve in the background, call `interrupt()` once the robot is acting on it, and
    return the approval's answer."""
    with ThreadPoolExecutor(1) as pool:
        fut = pool.submit(client.post, f"/api/sessions/{sid}/proposal/approve",
                          json={"proposal_id": proposal_id}, headers=AUTH)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if client.get(f"/api/sessions/{sid}").json()["status"] == "acting":
                break
            time.sleep(0.01)
        interrupt()
        return fut.result(timeout=60)


class Recorder:
    """Wraps the robot process: every call the robot gets is recorded."""

    def __init__(self, process: Any) -> None:
        self.calls: list[str] = []
        self._call, self._open = process.call, process.open
        process.call = self.call
        process.open = self.open

    async def call(self, method: str, *args: Any, **kw: Any) -> Any:
        self.calls.append(method)
        return await self._call(method, *args, **kw)

    async def open(self, factory: str, kwargs: dict[str, Any], timeout: float = 300.0) -> None:
        self.calls.append("open")
        return await self._open(factory, kwargs, timeout)


READS = ("", "/proposal", "/parts", "/steps", "/ground-truth", "/quality", "/log")


def _read_everything(client: TestClient, sid: str) -> None:
    for path in READS:
        r = client.get(f"/api/sessions/{sid}{path}")
        assert r.status_code < 500, (path, r.text)
    for path in ("/api/sessions", "/api/config", "/api/health", "/openapi.json", "/api/visual-prior"):
        assert client.get(path).status_code == 200, path


def test_no_get_reaches_the_robot(make_client, tmp_path) -> None:
    db = tmp_path / "reads.sqlite3"
    client = make_client(db=db)
    rec = Recorder(client.app.state.manager.robot.process)
    sid = client.post("/api/sessions", json={"seed": 5}, headers=AUTH).json()["id"]
    _started(client, sid)
    first = _proposal(client, sid)
    assert "open" in rec.calls and "reset" in rec.calls  # creating the session started it
    rec.calls.clear()
    _read_everything(client, sid)
    assert rec.calls == []
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": first["proposal_id"]},
                    headers=AUTH)
    assert r.status_code == 200 and "push" in rec.calls
    second = _proposal(client, sid)
    client.__exit__(None, None, None)

    # After a restart the session proposes from what was stored, without the robot.
    again = make_client(db=db)
    rec2 = Recorder(again.app.state.manager.robot.process)
    p = _proposal(again, sid)
    assert p["target"] == second["target"] and p["made_at_step"] == 1
    _read_everything(again, sid)
    assert rec2.calls == []
    r = again.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]},
                   headers=AUTH)
    assert r.status_code == 200, r.text
    assert rec2.calls[:3] == ["open", "reset", "restore_scene"] and "push" in rec2.calls
    assert r.json()["step"]["plan"] == p["target"]["plan"]


def test_unknown_scene_is_refused_at_creation(make_client) -> None:
    client = make_client(robot="sim")
    rec = Recorder(client.app.state.manager.robot.process)
    for body in ({"scene": "no-such-scene"}, {"kind": "recognition", "scene": "spheres"},
                 {"kind": "recognition", "scene": "cups:teapot"}):
        r = client.post("/api/sessions", json=body, headers=AUTH)
        assert r.status_code == 422, (body, r.text)
        assert body["scene"].split(":")[-1] in r.json()["detail"]
    assert client.get("/api/sessions").json() == []
    assert rec.calls == []


def test_a_refused_proposal_is_replaced_by_the_next_candidate(make_client) -> None:
    client = make_client(robot="robots.episodes.synthetic:RefusingEpisode")
    sid = client.post("/api/sessions", json={"seed": 2}, headers=AUTH).json()["id"]
    p = _proposal(client, sid)
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]},
                    headers=AUTH)
    assert r.status_code == 422 and "cannot be reached" in r.json()["detail"]
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 0
    q = _proposal(client, sid)
    assert q["proposal_id"] != p["proposal_id"] and q["status"] == "open"
    assert q["target"] == p["alternatives"][0]  # the next candidate, with its own plan
    assert q["failed"][0]["proposal_id"] == p["proposal_id"]
    assert "cannot be reached" in q["failed"][0]["reason"]
    again = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]},
                        headers=AUTH)
    assert again.status_code == 409 and "failed" in again.json()["detail"]
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": q["proposal_id"]},
                    headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["step"]["action"] == q["target"]["part"]
    assert r.json()["step"]["plan"] == q["target"]["plan"]


def test_robot_killed_during_an_approved_push(make_client) -> None:
    client = make_client(robot="robots.episodes.synthetic:slow_episode")
    manager = client.app.state.manager
    sid = client.post("/api/sessions", json={"seed": 4}, headers=AUTH).json()["id"]
    p = _proposal(client, sid)
    def kill() -> None:
        time.sleep(0.3)  # inside the 1.5 s push
        os.kill(manager.robot.process._proc.pid, signal.SIGKILL)

    r = _approve_and_interrupt(client, sid, p["proposal_id"], kill)
    assert r.status_code == 503, r.text
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 0
    assert client.get(f"/api/sessions/{sid}/steps").json() == []
    q = _proposal(client, sid)
    assert q["proposal_id"] != p["proposal_id"] and q["target"] == p["target"]
    assert q["failed"][0]["proposal_id"] == p["proposal_id"]
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": q["proposal_id"]},
                    headers=AUTH)
    assert r.status_code == 200, r.text
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 1


def test_a_latched_stop_then_reset_leaves_a_proposal_that_executes(make_client) -> None:
    client = make_client(robot="robots.episodes.synthetic:slow_episode")
    sid = client.post("/api/sessions", json={"seed": 6}, headers=AUTH).json()["id"]
    p = _proposal(client, sid)
    def stop() -> None:
        assert client.post(f"/api/sessions/{sid}/stop").status_code == 200

    assert _approve_and_interrupt(client, sid, p["proposal_id"], stop).status_code == 409
    assert client.post(f"/api/sessions/{sid}/stop/reset", headers=AUTH).status_code == 200
    q = _proposal(client, sid)
    assert q["status"] == "open" and q["target"] == p["target"]
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": q["proposal_id"]},
                    headers=AUTH)
    assert r.status_code == 200, r.text


def test_recognition_viewpoints_are_polar_end_to_end(make_client) -> None:
    client = make_client()
    sid = client.post("/api/sessions", json={"kind": "recognition", "seed": 3}, headers=AUTH).json()["id"]
    _started(client, sid)
    r = client.post(f"/api/sessions/{sid}/override", json={"viewpoint": [120, 90]}, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["step"]["viewpoint"] == [120.0, 90.0]
    for bad in ([181, 0], [-1, 0]):
        assert client.post(f"/api/sessions/{sid}/override", json={"viewpoint": bad},
                           headers=AUTH).status_code == 422
    # The 3-D view draws each particle at to_unit of its viewpoint.
    from server.viewer import snapshot_of

    session = client.app.state.manager.sessions[sid]
    snap = snapshot_of(session)
    vps = np.asarray(session.particles_info["viewpoints"], float)
    assert snap.particles is not None and len(vps) > 10
    np.testing.assert_allclose(snap.particles[0], to_unit(vps), atol=1e-12)
    assert np.all(vps[:, 0] >= 0) and np.all(vps[:, 0] <= 180)


def test_twelve_approvals_in_a_row_on_the_sim_robot(make_client) -> None:
    """The default scene on the pybullet robot: twelve proposals approved in a row all
    execute, and each pushes into its part's visible surface along the plan it showed."""
    client = make_client(robot="sim", samples=100)
    sid = client.post("/api/sessions", json={"scene": "cluster4", "seed": 0}, headers=AUTH).json()["id"]
    _started(client, sid)
    for k in range(12):
        p = _proposal(client, sid)
        target = p["target"]
        parts = {q["id"]: q for q in client.get(f"/api/sessions/{sid}/parts").json()["parts"]}
        part = parts[target["part"]]
        assert part["reachable"] and part["plan"] == target["plan"]
        n, d = np.asarray(part["normal"]), np.asarray(target["plan"]["direction"])
        if np.linalg.norm(n[:2]) >= 0.35 * np.linalg.norm(n):
            assert float(d[:2] @ n[:2]) < 0, (k, target, part["normal"])
        r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]},
                        headers=AUTH)
        assert r.status_code == 200, (k, r.text)
        assert r.json()["step"]["plan"] == target["plan"] and r.json()["step"]["action"] == target["part"]
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 12
