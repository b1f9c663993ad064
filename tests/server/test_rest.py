"""The REST surface of DESIGN.md against the real app: SQLite store, robot process, sampler."""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ThreadPoolExecutor

from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from robots.episodes.synthetic import SyntheticEpisode

AUTH = {"Authorization": "Bearer test-operator-token"}


def _proposal(client: TestClient, sid: str) -> dict:
    r = client.get(f"/api/sessions/{sid}/proposal")
    assert r.status_code == 200, r.text
    return r.json()


def _approve(client: TestClient, sid: str) -> dict:
    p = _proposal(client, sid)
    r = client.post(
        f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH
    )
    assert r.status_code == 200, r.text
    return r.json()


# ------------------------------------------------------------------------------ sessions


def test_create_is_cheap_list_get_delete(client: TestClient) -> None:
    r = client.post("/api/sessions", json={"seed": 5}, headers=AUTH)
    assert r.status_code == 201
    s = r.json()
    assert s["mode"] == "manual" and s["n_steps"] == 0 and not s["stopped"]
    assert s["robot_started"] is False  # the robot starts on first use, not at creation
    assert s["seed"] == 5 and s["kind"] == "segmentation"
    assert [x["id"] for x in client.get("/api/sessions").json()] == [s["id"]]
    assert client.get(f"/api/sessions/{s['id']}").json()["id"] == s["id"]
    assert client.get("/api/sessions/nope").status_code == 404
    assert client.delete(f"/api/sessions/{s['id']}").status_code == 401
    assert client.delete(f"/api/sessions/{s['id']}", headers=AUTH).status_code == 204
    assert client.get(f"/api/sessions/{s['id']}").status_code == 404
    assert client.get("/api/sessions").json() == []


def test_too_many_live_sessions_is_429(make_client) -> None:
    client = make_client(max_live_sessions=2)
    for _ in range(2):
        assert client.post("/api/sessions", json={}, headers=AUTH).status_code == 201
    r = client.post("/api/sessions", json={}, headers=AUTH)
    assert r.status_code == 429 and "too many" in r.json()["detail"]
    assert len(client.get("/api/sessions").json()) == 2
    # deleting one makes room again
    sid = client.get("/api/sessions").json()[0]["id"]
    client.delete(f"/api/sessions/{sid}", headers=AUTH)
    assert client.post("/api/sessions", json={}, headers=AUTH).status_code == 201


def test_token_rules(client: TestClient, session_id: str) -> None:
    sid = session_id
    assert client.post("/api/sessions", json={}).status_code == 401
    wrong = {"Authorization": "Bearer not-the-token"}
    assert client.post("/api/sessions", json={}, headers=wrong).status_code == 403
    assert client.put(f"/api/sessions/{sid}/mode", json={"mode": "paused"}).status_code == 401
    assert client.put(f"/api/sessions/{sid}/mode", json={"mode": "paused"}, headers=wrong).status_code == 403
    assert client.put(f"/api/sessions/{sid}/ground-truth", json={"labels": {}}).status_code == 401
    assert client.post(f"/api/sessions/{sid}/override", json={"part": 0}).status_code == 401
    # reads and stop need no token
    assert client.get(f"/api/sessions/{sid}").status_code == 200
    assert client.post(f"/api/sessions/{sid}/stop").status_code == 200
    assert client.post(f"/api/sessions/{sid}/stop/reset").status_code == 401
    assert client.post(f"/api/sessions/{sid}/stop/reset", headers=wrong).status_code == 403
    assert client.get(f"/api/sessions/{sid}").json()["stopped"] is True


# ---------------------------------------------------------------------- proposals, acts


def test_proposal_ranked_and_approve_executes_once(client: TestClient, session_id: str) -> None:
    sid = session_id
    p = _proposal(client, sid)
    gains = [p["target"]["gain"]] + [a["gain"] for a in p["alternatives"]]
    assert gains == sorted(gains, reverse=True) and all(math.isfinite(g) for g in gains)
    assert p["made_at_step"] == 0 and p["status"] == "open"
    assert len(p["alternatives"]) == 5  # settings.alternatives
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["session"]["n_steps"] == 1
    assert body["step"]["action"] == p["target"]["part"] and body["step"]["source"] == "approve"
    assert body["step"]["observed"][p["target"]["part"]] == 1  # the pushed part is seen moving
    again = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert again.status_code == 409 and "already used" in again.json()["detail"]
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 1
    unknown = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": "0123"}, headers=AUTH)
    assert unknown.status_code == 409
    # the next proposal is for the new state
    assert _proposal(client, sid)["made_at_step"] == 1


def test_stale_proposal_is_409(client: TestClient, session_id: str) -> None:
    sid = session_id
    p = _proposal(client, sid)
    r = client.post(f"/api/sessions/{sid}/override", json={"part": 0}, headers=AUTH)
    assert r.status_code == 200 and r.json()["step"]["source"] == "override"
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert r.status_code == 409 and "before the last step" in r.json()["detail"]
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 1


def test_two_concurrent_approvals_push_once(client: TestClient, session_id: str) -> None:
    sid = session_id
    p = _proposal(client, sid)

    def approve() -> int:
        return client.post(
            f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH
        ).status_code

    with ThreadPoolExecutor(4) as pool:
        codes = sorted(pool.map(lambda _: approve(), range(4)))
    assert codes == [200, 409, 409, 409]
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 1
    assert len(client.get(f"/api/sessions/{sid}/steps").json()) == 1


def test_reject_moves_to_next_best(client: TestClient, session_id: str) -> None:
    sid = session_id
    p = _proposal(client, sid)
    r = client.post(f"/api/sessions/{sid}/proposal/reject", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert r.status_code == 200
    q = r.json()
    assert q["proposal_id"] != p["proposal_id"]
    assert q["target"] == p["alternatives"][0]
    assert _proposal(client, sid)["proposal_id"] == q["proposal_id"]
    # the rejected one can be neither rejected nor approved again
    for verb in ("reject", "approve"):
        r = client.post(f"/api/sessions/{sid}/proposal/{verb}", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
        assert r.status_code == 409
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": q["proposal_id"]}, headers=AUTH)
    assert r.status_code == 200 and r.json()["step"]["action"] == p["alternatives"][0]["part"]


def test_override_direction_and_bad_parts(client: TestClient, session_id: str) -> None:
    sid = session_id
    r = client.post(f"/api/sessions/{sid}/override", json={"part": 2, "direction": [0, 2.0, 0]}, headers=AUTH)
    assert r.status_code == 200
    assert r.json()["step"]["direction"] == [0.0, 1.0, 0.0]  # normalised
    n = r.json()["session"]["n_parts"]
    for bad in ({"part": n}, {"part": 999}, {"part": -1}, {"part": 1, "direction": [0, 0, 0]}, {}, {"viewpoint": [0, 0]}):
        r = client.post(f"/api/sessions/{sid}/override", json=bad, headers=AUTH)
        assert 400 <= r.status_code < 500, (bad, r.status_code, r.text)
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 1


def test_push_outside_workspace_is_refused(make_client) -> None:
    client = make_client(robot="robots.episodes.synthetic:narrow_episode")
    sid = client.post("/api/sessions", json={}, headers=AUTH).json()["id"]
    _proposal(client, sid)  # starts the robot
    parts = client.get(f"/api/sessions/{sid}/parts").json()["parts"]
    out = [p["id"] for p in parts if not p["reachable"]]
    inside = [p["id"] for p in parts if p["reachable"]]
    assert out and inside
    r = client.post(f"/api/sessions/{sid}/override", json={"part": out[0]}, headers=AUTH)
    assert r.status_code == 422 and "workspace" in r.json()["detail"]
    p = _proposal(client, sid)
    proposed = {p["target"]["part"]} | {a["part"] for a in p["alternatives"]}
    assert proposed <= set(inside)  # the policy proposes reachable parts only
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 0


def test_push_of_a_lost_part_is_refused(make_client) -> None:
    # A part the tracker did not find in the latest observation: shown as not found, not
    # proposed, and an override at it is refused without a step.
    client = make_client(robot="robots.episodes.synthetic:lossy_episode")
    sid = client.post("/api/sessions", json={}, headers=AUTH).json()["id"]
    lost: list[int] = []
    for _ in range(6):
        _approve(client, sid)
        parts = client.get(f"/api/sessions/{sid}/parts").json()["parts"]
        lost = [q["id"] for q in parts if not q["found"]]
        if lost:
            break
    assert lost, "p_miss = 0.35 loses some part within six pushes"
    assert all(not q["reachable"] for q in parts if not q["found"])
    n = client.get(f"/api/sessions/{sid}").json()["n_steps"]
    r = client.post(f"/api/sessions/{sid}/override", json={"part": lost[0]}, headers=AUTH)
    assert r.status_code == 422 and "not found in the latest observation" in r.json()["detail"]
    p = _proposal(client, sid)
    assert p["target"]["part"] not in lost
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == n


def test_step_modes(client: TestClient, session_id: str) -> None:
    sid = session_id
    r = client.post(f"/api/sessions/{sid}/step", headers=AUTH)
    assert r.status_code == 409 and "manual" in r.json()["detail"]
    assert client.put(f"/api/sessions/{sid}/mode", json={"mode": "fast"}, headers=AUTH).status_code == 422
    r = client.put(f"/api/sessions/{sid}/mode", json={"mode": "paused"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["mode"] == "paused"
    p = _proposal(client, sid)
    r = client.post(f"/api/sessions/{sid}/step", headers=AUTH)
    assert r.status_code == 200
    assert r.json()["step"]["source"] == "policy" and r.json()["step"]["action"] == p["target"]["part"]
    assert r.json()["session"]["n_steps"] == 1
    # auto without a connected operator page: nothing happens on its own
    client.put(f"/api/sessions/{sid}/mode", json={"mode": "auto"}, headers=AUTH)
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 1


def test_auto_mode_acts_only_while_a_page_is_connected(client: TestClient, session_id: str) -> None:
    sid = session_id
    _proposal(client, sid)
    client.put(f"/api/sessions/{sid}/mode", json={"mode": "auto"}, headers=AUTH)
    # a watcher without the token is not an operator: nothing moves
    with client.websocket_connect(f"/api/sessions/{sid}/events") as ws:
        assert ws.receive_json()["type"] == "session"
        assert client.get(f"/api/sessions/{sid}").json()["operator_pages"] == 0
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 0
    try:
        with client.websocket_connect(f"/api/sessions/{sid}/events?token=wrong-token") as ws:
            ws.receive_json()
        raise AssertionError("a wrong token was accepted")
    except WebSocketDisconnect as exc:
        assert exc.code == 4403
    with client.websocket_connect(f"/api/sessions/{sid}/events?token=test-operator-token") as ws:
        steps = 0
        for _ in range(400):
            msg = ws.receive_json()
            if msg["type"] == "step":
                steps += 1
                if steps == 2:
                    break
        assert steps == 2
    # the page went: the session pauses (a push already under way may still finish)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        s = client.get(f"/api/sessions/{sid}").json()
        if s["mode"] == "paused" and s["status"] != "acting":
            break
        time.sleep(0.05)
    assert s["mode"] == "paused" and s["operator_pages"] == 0
    n = s["n_steps"]
    assert n >= 2
    time.sleep(0.5)
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == n


def test_rescan_logs_no_push(client: TestClient, session_id: str) -> None:
    sid = session_id
    _approve(client, sid)
    r = client.post(f"/api/sessions/{sid}/rescan", headers=AUTH)
    assert r.status_code == 200
    assert r.json()["step"]["source"] == "rescan" and r.json()["step"]["action"] is None
    assert r.json()["session"]["n_steps"] == 1  # rescans are not actions
    assert len(client.get(f"/api/sessions/{sid}/steps").json()) == 2
    assert len(client.get(f"/api/sessions/{sid}/log").json()["steps"]) == 1


def test_stop_is_latched_until_reset(client: TestClient, session_id: str) -> None:
    sid = session_id
    p = _proposal(client, sid)
    assert client.post(f"/api/sessions/{sid}/stop").json()["stopped"] is True
    for path, body in (("proposal/approve", {"proposal_id": p["proposal_id"]}), ("override", {"part": 0}), ("rescan", None)):
        r = client.post(f"/api/sessions/{sid}/{path}", json=body, headers=AUTH)
        assert r.status_code == 409 and "stop" in r.json()["detail"], path
    assert client.get(f"/api/sessions/{sid}").json()["stopped"] is True
    r = client.post(f"/api/sessions/{sid}/stop/reset", headers=AUTH)
    assert r.status_code == 200 and r.json()["stopped"] is False
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert r.status_code == 200


def test_stop_halts_the_push_under_way(make_client) -> None:
    client = make_client(robot="robots.episodes.synthetic:slow_episode")
    sid = client.post("/api/sessions", json={}, headers=AUTH).json()["id"]
    p = _proposal(client, sid)
    with ThreadPoolExecutor(1) as pool:
        fut = pool.submit(
            client.post, f"/api/sessions/{sid}/proposal/approve",
            json={"proposal_id": p["proposal_id"]}, headers=AUTH,
        )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if client.get(f"/api/sessions/{sid}").json()["status"] == "acting":
                break
            time.sleep(0.01)
        assert client.post(f"/api/sessions/{sid}/stop").status_code == 200
        r = fut.result(timeout=30)
    assert r.status_code == 409 and "stop" in r.json()["detail"]
    s = client.get(f"/api/sessions/{sid}").json()
    assert s["stopped"] is True and s["n_steps"] == 0


# ------------------------------------------------------------------ labels and quality


def test_ground_truth_merge_and_quality(client: TestClient, session_id: str) -> None:
    sid = session_id
    _approve(client, sid)
    _approve(client, sid)
    gt = client.put(f"/api/sessions/{sid}/ground-truth", json={"labels": {"0": 0, "1": 0, "3": 1}}, headers=AUTH)
    assert gt.status_code == 200 and gt.json()["labels"] == {"0": 0, "1": 0, "3": 1}
    gt = client.put(f"/api/sessions/{sid}/ground-truth", json={"labels": {"3": None, "4": 1, "5": 1}}, headers=AUTH)
    assert gt.json()["labels"] == {"0": 0, "1": 0, "4": 1, "5": 1}
    assert client.get(f"/api/sessions/{sid}/ground-truth").json()["labels"] == gt.json()["labels"]
    bad = client.put(f"/api/sessions/{sid}/ground-truth", json={"labels": {"999": 1}}, headers=AUTH)
    assert bad.status_code == 422
    mixed = client.put(f"/api/sessions/{sid}/ground-truth", json={"labels": {"2": "mug"}}, headers=AUTH)
    assert mixed.status_code == 422
    assert client.get(f"/api/sessions/{sid}/ground-truth").json()["labels"] == gt.json()["labels"]

    q = client.get(f"/api/sessions/{sid}/quality").json()
    assert q["steps"] == [0, 1, 2] and q["labelled"] == 4
    fm = q["fowlkes_mallows"]
    assert len(fm) == 3 and all(v is None or 0.0 <= v <= 1.0 for v in fm)
    assert all(v is not None for v in fm)  # two same-object pairs are labelled from the start
    # recomputed from the prefix with the session's seed: the same again
    assert client.get(f"/api/sessions/{sid}/quality").json()["fowlkes_mallows"] == fm
    parts = client.get(f"/api/sessions/{sid}/parts").json()
    assert parts["unlabelled"] == len(parts["parts"]) - 4


def test_ground_truth_from_scene_gives_full_quality(client: TestClient, session_id: str) -> None:
    sid = session_id
    for _ in range(3):
        _approve(client, sid)
    r = client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH)
    assert r.status_code == 200
    labels = r.json()["labels"]
    truth = SyntheticEpisode(seed=3).labels
    assert all(labels[k] == int(truth[int(k)]) for k in labels)
    q = client.get(f"/api/sessions/{sid}/quality").json()
    fm = q["fowlkes_mallows"]
    assert len(fm) == 4 and all(v is not None and 0.0 <= v <= 1.0 for v in fm)


# ----------------------------------------------------------------- log export / import


def test_log_export_import_round_trip(client: TestClient, session_id: str) -> None:
    sid = session_id
    for _ in range(2):
        _approve(client, sid)
    client.put(f"/api/sessions/{sid}/ground-truth", json={"labels": {"0": 0, "1": 0, "4": 1}}, headers=AUTH)
    log = client.get(f"/api/sessions/{sid}/log").json()
    assert log["format"] == "nudge.interaction-log/1" and len(log["steps"]) == 2
    assert log["ground_truth"][0] == 0 and log["ground_truth"][2] is None
    assert log["provenance"]["seed"] == 3 and "code_version" in log["provenance"]
    r = client.post("/api/sessions/import", json=log, headers=AUTH)
    assert r.status_code == 201, r.text
    imp = r.json()
    assert imp["source"] == "import" and imp["n_steps"] == 2 and imp["seed"] == 3
    again = client.get(f"/api/sessions/{imp['id']}/log").json()
    for key in ("format", "n_parts", "positions", "steps", "ground_truth"):
        assert again[key] == log[key], key
    # the same seed and log: the same quality
    q1 = client.get(f"/api/sessions/{sid}/quality").json()["fowlkes_mallows"]
    q2 = client.get(f"/api/sessions/{imp['id']}/quality").json()["fowlkes_mallows"]
    assert q1 == q2
    # an imported session cannot act
    r = client.post(f"/api/sessions/{imp['id']}/override", json={"part": 0}, headers=AUTH)
    assert r.status_code == 409


def test_import_refuses_bad_logs(client: TestClient) -> None:
    good = {"format": "nudge.interaction-log/1", "n_parts": 2, "steps": [{"action": 0, "observed": [1, 1]}]}
    assert client.post("/api/sessions/import", json=good, headers=AUTH).status_code == 201
    assert client.post("/api/sessions/import", json=good).status_code == 401
    bad = [
        {"format": "nudge.interaction-log/1", "n_parts": 2, "steps": [{"action": 5, "observed": [1, 1]}]},
        {"format": "other", "n_parts": 2, "steps": []},
        {"format": "nudge.interaction-log/1", "n_parts": 10**6, "steps": []},
        {"format": "nudge.interaction-log/1", "n_parts": 2, "positions": [[0, 0, float("nan")], [0, 0, 0]], "steps": []},
        {"n_parts": "two"},
    ]
    for b in bad:
        r = client.post("/api/sessions/import", content=json.dumps(b), headers={**AUTH, "content-type": "application/json"})
        assert r.status_code == 422, (b, r.text)
    assert len(client.get("/api/sessions").json()) == 1


# ---------------------------------------------------------------------------- bad input


def test_nan_inf_and_extra_fields_refused(client: TestClient, session_id: str) -> None:
    sid = session_id
    h = {**AUTH, "content-type": "application/json"}
    bodies = [
        ("post", "/api/sessions", '{"kind": "segmentation", "colour": "red"}'),
        ("post", "/api/sessions", '{"seed": -1}'),
        ("post", "/api/sessions", '{"kind": "dance"}'),
        ("post", f"/api/sessions/{sid}/override", '{"part": 0, "direction": [NaN, 0, 0]}'),
        ("post", f"/api/sessions/{sid}/override", '{"part": 0, "direction": [Infinity, 0, 0]}'),
        ("post", f"/api/sessions/{sid}/override", '{"part": 0, "speed": 3}'),
        ("put", f"/api/sessions/{sid}/mode", '{"mode": "auto", "x": 1}'),
        ("put", f"/api/sessions/{sid}/ground-truth", '{"labels": {"0": NaN}}'),
        ("put", f"/api/sessions/{sid}/ground-truth", '{"labels": {"zero": 1}}'),
        ("post", f"/api/sessions/{sid}/proposal/approve", '{"proposal_id": "x", "force": true}'),
        ("post", f"/api/sessions/{sid}/proposal/approve", "not json"),
    ]
    for method, path, body in bodies:
        r = client.request(method, path, content=body, headers=h)
        assert r.status_code == 422, (path, body, r.status_code, r.text)
    s = client.get(f"/api/sessions/{sid}").json()
    assert s["n_steps"] == 0 and s["mode"] == "manual" and s["labelled"] == 0
    assert len(client.get("/api/sessions").json()) == 1


def test_recognition_kind_is_a_clear_error_until_wired(client: TestClient) -> None:
    r = client.post("/api/sessions", json={"kind": "recognition"}, headers=AUTH)
    assert r.status_code in (201, 422)
    if r.status_code == 422:
        assert "recognition" in r.json()["detail"]
        assert client.get("/api/sessions").json() == []


def test_config_and_page(client: TestClient) -> None:
    cfg = client.get("/api/config").json()
    assert cfg["robot"] == "synthetic" and "segmentation" in cfg["kinds"]
    assert cfg["viser_url"] is None  # the 3-D view is off in these tests
    assert client.get("/openapi.json").status_code == 200


def test_health_reports_loop_lag(client: TestClient) -> None:
    h = client.get("/api/health").json()
    assert h["ok"] is True and h["sessions"] == 0
    assert set(h["loop_lag"]) == {"samples", "p50_ms", "p99_ms", "max_ms"}


def test_same_seed_same_proposal_in_a_worker_process(make_client, tmp_path) -> None:
    """The sampler in a worker process (the service's default) and in a thread agree exactly."""
    ranked = []
    for compute in ("thread", "process"):
        c = make_client(compute=compute, db=tmp_path / f"{compute}.sqlite3")
        sid = c.post("/api/sessions", json={"seed": 11}, headers=AUTH).json()["id"]
        p = _proposal(c, sid)
        ranked.append([(p["target"]["part"], p["target"]["gain"])] + [(a["part"], a["gain"]) for a in p["alternatives"]])
    assert ranked[0] == ranked[1]


def test_stop_on_any_session_halts_the_robot(make_client) -> None:
    client = make_client(robot="robots.episodes.synthetic:slow_episode")
    busy = client.post("/api/sessions", json={}, headers=AUTH).json()["id"]
    other = client.post("/api/sessions", json={}, headers=AUTH).json()["id"]
    p = _proposal(client, busy)
    with ThreadPoolExecutor(1) as pool:
        fut = pool.submit(
            client.post, f"/api/sessions/{busy}/proposal/approve",
            json={"proposal_id": p["proposal_id"]}, headers=AUTH,
        )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if client.get(f"/api/sessions/{busy}").json()["status"] == "acting":
                break
            time.sleep(0.01)
        assert client.post(f"/api/sessions/{other}/stop").status_code == 200
        r = fut.result(timeout=30)
    assert r.status_code == 409
    s = client.get(f"/api/sessions/{busy}").json()
    assert s["stopped"] is True and s["n_steps"] == 0 and s["stop_reason"]
    assert client.get(f"/api/sessions/{other}").json()["stopped"] is True


def test_rescan_is_refused_while_the_stop_is_latched(client: TestClient, session_id: str) -> None:
    sid = session_id
    _proposal(client, sid)  # the robot has looked
    assert client.post(f"/api/sessions/{sid}/stop").status_code == 200
    r = client.post(f"/api/sessions/{sid}/rescan", headers=AUTH)
    assert r.status_code == 409 and "stop" in r.json()["detail"]
    assert client.get(f"/api/sessions/{sid}").json()["n_parts"] == len(
        client.get(f"/api/sessions/{sid}/parts").json()["parts"])
    assert client.post(f"/api/sessions/{sid}/stop/reset", headers=AUTH).status_code == 200
    assert client.post(f"/api/sessions/{sid}/rescan", headers=AUTH).status_code == 200
