"""A segmentation session on the pybullet robot, through the service: the robot process
renders, the tracker cuts parts, the sampler proposes, an approval pushes and is stored."""

from __future__ import annotations

AUTH = {"Authorization": "Bearer test-operator-token"}


def test_sim_session_proposes_and_pushes(make_client) -> None:
    client = make_client(robot="sim", samples=60)
    sid = client.post("/api/sessions", json={"seed": 0}, headers=AUTH).json()["id"]
    r = client.get(f"/api/sessions/{sid}/proposal")
    assert r.status_code == 200, r.text
    p = r.json()
    s = client.get(f"/api/sessions/{sid}").json()
    assert s["robot_started"] and s["n_parts"] > 3 and s["error"] is None
    parts = client.get(f"/api/sessions/{sid}/parts").json()["parts"]
    target = next(q for q in parts if q["id"] == p["target"]["part"])
    assert target["reachable"] and target["normal"] is not None
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert r.status_code == 200, r.text
    step = r.json()["step"]
    assert step["action"] == p["target"]["part"] and r.json()["session"]["n_steps"] == 1
    assert len(step["observed"]) == r.json()["session"]["n_parts"]
    log = client.get(f"/api/sessions/{sid}/log").json()
    assert log["steps"][0]["action"] == p["target"]["part"]
    # the simulator's labels make quality computable
    assert client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH).status_code == 200
    q = client.get(f"/api/sessions/{sid}/quality").json()
    assert q["steps"] == [0, 1] and all(v is not None for v in q["fowlkes_mallows"])


def test_sim_session_records_beside_the_database_for_reperceive(make_client, tmp_path, capsys) -> None:
    import json

    from server.cli import main

    client = make_client(robot="sim", samples=40, db=tmp_path / "db" / "nudge.sqlite3")
    sid = client.post("/api/sessions", json={"seed": 1}, headers=AUTH).json()["id"]
    p = client.get(f"/api/sessions/{sid}/proposal").json()
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]},
                    headers=AUTH)
    assert r.status_code == 200, r.text
    recording = tmp_path / "db" / "recordings" / sid
    assert any(recording.rglob("manifest.json")) and any(recording.rglob("*.npz"))
    # perception re-run on the recording with another part radius gives a log of one push
    assert main(["reperceive", str(recording), "--radius", "0.08"]) == 0
    log = json.loads(capsys.readouterr().out)
    assert log["format"] == "nudge.interaction-log/1" and len(log["steps"]) == 1
