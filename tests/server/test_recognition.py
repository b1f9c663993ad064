"""Recognition sessions (a viewpoint is the action, an object name the ground truth) with the
synthetic in-hand episode: the same REST surface as segmentation."""

from __future__ import annotations

import math
import socket
import time

from fastapi.testclient import TestClient

from robots.episodes.synthetic import SyntheticRecognitionEpisode

AUTH = {"Authorization": "Bearer test-operator-token"}


def _new(client: TestClient, seed: int = 1) -> str:
    r = client.post("/api/sessions", json={"kind": "recognition", "seed": seed}, headers=AUTH)
    assert r.status_code == 201, r.text
    assert r.json()["kind"] == "recognition" and r.json()["robot_started"] is False
    return r.json()["id"]


def _proposal(client: TestClient, sid: str) -> dict:
    r = client.get(f"/api/sessions/{sid}/proposal")
    assert r.status_code == 200, r.text
    return r.json()


def test_recognition_proposal_approve_override_quality(client: TestClient) -> None:
    sid = _new(client)
    assert "recognition" in client.get("/api/config").json()["kinds"]
    p = _proposal(client, sid)
    gains = [p["target"]["gain"]] + [a["gain"] for a in p["alternatives"]]
    assert gains == sorted(gains, reverse=True)
    assert len(p["target"]["viewpoint"]) == 2 and p["target"]["part"] is None
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert r.status_code == 200, r.text
    step = r.json()["step"]
    assert step["viewpoint"] == p["target"]["viewpoint"] and step["source"] == "approve"
    assert math.isclose(sum(step["probabilities"]), 1.0, rel_tol=1e-9) and step["entropy"] >= 0
    assert r.json()["session"]["n_steps"] == 1
    again = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert again.status_code == 409

    r = client.post(f"/api/sessions/{sid}/override", json={"viewpoint": [30, 90]}, headers=AUTH)
    assert r.status_code == 200 and r.json()["step"]["viewpoint"] == [30.0, 90.0]
    for bad in ({"viewpoint": [200, 0]}, {"viewpoint": [-10, 0]}, {"part": 1}, {}, {"viewpoint": [0, 0], "part": 0}):
        assert client.post(f"/api/sessions/{sid}/override", json=bad, headers=AUTH).status_code == 422, bad
    assert client.post(f"/api/sessions/{sid}/rescan", headers=AUTH).status_code == 409
    assert client.post(f"/api/sessions/{sid}/override", json={"viewpoint": [0, 0]}).status_code == 401

    # ground truth is an object name; unknown names are refused
    assert client.put(f"/api/sessions/{sid}/ground-truth", json={"object": "teapot"}, headers=AUTH).status_code == 422
    assert client.put(f"/api/sessions/{sid}/ground-truth", json={"labels": {"0": 1}}, headers=AUTH).status_code == 422
    truth = SyntheticRecognitionEpisode(seed=1).ground_truth()
    r = client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH)
    assert r.status_code == 200 and r.json()["object"] == truth
    q = client.get(f"/api/sessions/{sid}/quality").json()
    assert q["kind"] == "recognition" and q["steps"] == [0, 1, 2]
    steps = client.get(f"/api/sessions/{sid}/steps").json()
    k = int(truth.split("-")[1])
    assert q["true_probability"][1:] == [s["probabilities"][k] for s in steps]
    assert q["entropy"][1:] == [s["entropy"] for s in steps]

    rec = client.get(f"/api/sessions/{sid}/log").json()
    assert rec["format"] == "nudge.recognition-record/1" and rec["ground_truth"] == truth
    assert len(rec["iterations"]) == 3 and rec["provenance"]["seed"] == 1


def test_recognition_stops_at_low_entropy_and_restarts(make_client, tmp_path) -> None:
    db = tmp_path / "r.sqlite3"
    client = make_client(db=db)
    sid = _new(client, seed=2)
    client.put(f"/api/sessions/{sid}/mode", json={"mode": "paused"}, headers=AUTH)
    for _ in range(15):
        r = client.post(f"/api/sessions/{sid}/step", headers=AUTH)
        if r.status_code == 409:
            break
        assert r.status_code == 200, r.text
    assert r.status_code == 409 and ("recognised" in r.json()["detail"] or "rotations" in r.json()["detail"])
    n = client.get(f"/api/sessions/{sid}").json()["n_steps"]
    steps = client.get(f"/api/sessions/{sid}/steps").json()
    last = steps[-1]["entropy"]
    assert last < 0.1 or n == 15
    client.__exit__(None, None, None)

    again = make_client(db=db)
    s = again.get(f"/api/sessions/{sid}").json()
    assert s["kind"] == "recognition" and s["n_steps"] == n and s["mode"] == "paused"
    assert again.get(f"/api/sessions/{sid}/steps").json() == steps
    # the filter came back with the scene: still recognised, nothing more to propose
    assert again.get(f"/api/sessions/{sid}/proposal").status_code == 409
    # an explicit rotation still works after the restart
    r = again.post(f"/api/sessions/{sid}/override", json={"viewpoint": [0, 45]}, headers=AUTH)
    assert r.status_code == 200 and r.json()["session"]["n_steps"] == n + 1


def test_view_sphere_particles_in_the_3d_view(make_client) -> None:
    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    client = make_client(viewer=True, viser_port=port)
    viewer = client.app.state.viewer
    sid = _new(client)
    client.put("/api/viewer", json={"session_id": sid})
    _proposal(client, sid)
    def drawn_points() -> int:
        # the drawing thread fills the list as it goes: read a copy
        return sum(len(h.points) for h in list(viewer._particle_clouds) if hasattr(h, "points"))

    end = time.monotonic() + 20
    while time.monotonic() < end and not (viewer._drawn is not None and viewer._drawn.particles is not None and drawn_points() == 400):
        time.sleep(0.05)
    assert viewer._drawn.particles is not None
    dirs, objs, w = viewer._drawn.particles
    assert dirs.shape == (400, 3) and abs(float(w.sum()) - 1.0) < 1e-9
    assert abs(float((dirs**2).sum(axis=1).max()) - 1.0) < 1e-9
    assert drawn_points() == 400
