"""The workbench's REST surface as sequences: label undo/redo kept in the store, labelling
from the consensus, belief at a step (as it was then, also after a restart), branches,
methods side by side, named operators and the audit trail, the labelled PLY."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from fastapi.testclient import TestClient

AUTH = {"Authorization": "Bearer test-operator-token"}


def _proposal(client: TestClient, sid: str) -> dict:
    r = client.get(f"/api/sessions/{sid}/proposal")
    assert r.status_code == 200, r.text
    return r.json()


def _approve(client: TestClient, sid: str, headers: dict | None = None) -> dict:
    p = _proposal(client, sid)
    r = client.post(f"/api/sessions/{sid}/proposal/approve",
                    json={"proposal_id": p["proposal_id"]}, headers=headers or AUTH)
    assert r.status_code == 200, r.text
    return r.json()


def _label(client: TestClient, sid: str, labels: dict) -> dict:
    r = client.put(f"/api/sessions/{sid}/ground-truth", json={"labels": labels}, headers=AUTH)
    assert r.status_code == 200, r.text
    return r.json()


def _post(client: TestClient, path: str, **kw) -> object:
    return client.post(path, headers=AUTH, **kw)


# ------------------------------------------------------------------------- labels


def test_label_undo_redo_sequence_survives_a_restart(make_client, tmp_path: Path) -> None:
    db = tmp_path / "wb.sqlite3"
    client = make_client(db=db)
    sid = client.post("/api/sessions", json={"seed": 3}, headers=AUTH).json()["id"]
    _approve(client, sid)
    gt = f"/api/sessions/{sid}/ground-truth"
    assert client.get(gt).json() == {"labels": {}, "object": None, "undo": 0, "redo": 0}
    a = _label(client, sid, {"0": 1, "1": 1, "2": 2})
    assert (a["undo"], a["redo"]) == (1, 0)
    b = _label(client, sid, {"2": None, "3": 2})
    assert b["labels"] == {"0": 1, "1": 1, "3": 2} and b["undo"] == 2
    # a refused act is not an act: nothing to undo for it
    assert client.put(gt, json={"labels": {"4": "mug"}}, headers=AUTH).status_code == 422
    assert client.get(gt).json()["undo"] == 2

    u = _post(client, f"{gt}/undo").json()
    assert u["labels"] == a["labels"] and (u["undo"], u["redo"]) == (1, 1)
    u = _post(client, f"{gt}/undo").json()
    assert u["labels"] == {} and (u["undo"], u["redo"]) == (0, 2)
    nothing = _post(client, f"{gt}/undo")
    assert nothing.status_code == 409 and "nothing to undo" in nothing.json()["detail"]
    r = _post(client, f"{gt}/redo").json()
    assert r["labels"] == a["labels"] and (r["undo"], r["redo"]) == (1, 1)
    # the quality follows the labels as they are now
    assert client.get(f"/api/sessions/{sid}/quality").json()["labelled"] == 3
    assert client.post(f"{gt}/undo").status_code == 401  # an act: the token is needed

    # reload: a new server on the same store keeps labels and history
    client.__exit__(None, None, None)
    again = make_client(db=db)
    kept = again.get(gt).json()
    assert kept["labels"] == a["labels"] and (kept["undo"], kept["redo"]) == (1, 1)
    r = _post(again, f"{gt}/redo").json()
    assert r["labels"] == b["labels"] and (r["undo"], r["redo"]) == (2, 0)
    assert _post(again, f"{gt}/redo").status_code == 409
    # a new act after an undo ends the redo list
    _post(again, f"{gt}/undo")
    c = _label(again, sid, {"5": 3})
    assert c["labels"] == {**a["labels"], "5": 3} and c["redo"] == 0
    assert _post(again, f"{gt}/redo").status_code == 409


def test_start_from_consensus_then_correct_one_part(client: TestClient, session_id: str) -> None:
    sid = session_id
    _approve(client, sid)
    _approve(client, sid)
    _proposal(client, sid)  # the belief of this step is ready
    belief = client.get(f"/api/sessions/{sid}/belief").json()
    r = _post(client, f"/api/sessions/{sid}/ground-truth/from-consensus")
    assert r.status_code == 200, r.text
    labels = r.json()["labels"]
    assert labels == {str(i): c for i, c in enumerate(belief["consensus"])}
    other = (labels["0"] + 1) if isinstance(labels["0"], int) else 0
    fixed = _label(client, sid, {"0": max(belief["consensus"]) + 1 + other})
    assert fixed["labels"]["0"] != labels["0"] and fixed["undo"] == 2
    back = _post(client, f"/api/sessions/{sid}/ground-truth/undo").json()
    assert back["labels"] == labels


# --------------------------------------------------------------------- timeline


def test_belief_at_a_step_is_the_one_shown_then(make_client, tmp_path: Path) -> None:
    db = tmp_path / "t.sqlite3"
    client = make_client(db=db)
    sid = client.post("/api/sessions", json={"seed": 5}, headers=AUTH).json()["id"]
    _approve(client, sid)
    _proposal(client, sid)
    then = client.get(f"/api/sessions/{sid}/parts").json()["parts"]  # the live belief at step 1
    proposal_then = _proposal(client, sid)
    _approve(client, sid)
    _approve(client, sid)
    at1 = client.get(f"/api/sessions/{sid}/belief", params={"at": 1, "part": 0}).json()
    assert at1["t"] == 1 and not at1["current"]
    assert at1["consensus"] == [p["consensus"] for p in then]
    assert at1["uncertainty"] == [p["uncertainty"] for p in then]
    assert at1["proposal"]["proposal_id"] == proposal_then["proposal_id"]
    assert at1["proposal"]["part"] == proposal_then["target"]["part"]
    assert at1["step"]["proposal_id"] == proposal_then["proposal_id"]  # it was approved
    assert at1["pair"][0] == 1.0 and all(0.0 <= x <= 1.0 for x in at1["pair"])
    at1_j = client.get(f"/api/sessions/{sid}/belief", params={"at": 1, "part": 3}).json()
    assert at1_j["pair"][0] == at1["pair"][3]  # one matrix: P(0 with 3) = P(3 with 0)
    at0 = client.get(f"/api/sessions/{sid}/belief", params={"at": 0}).json()
    assert at0["pair"] is None and at0["step"]["action"] is not None
    assert client.get(f"/api/sessions/{sid}/belief", params={"at": 4}).status_code == 422
    assert client.get(f"/api/sessions/{sid}/belief", params={"at": 1, "part": 999}).status_code == 422
    assert client.get(f"/api/sessions/{sid}/belief", params={"at": "x"}).status_code == 422
    # deterministic: the same log and seed, the same answer, also after a restart
    assert client.get(f"/api/sessions/{sid}/belief", params={"at": 1, "part": 0}).json() == at1
    client.__exit__(None, None, None)
    again = make_client(db=db)
    assert again.get(f"/api/sessions/{sid}/belief", params={"at": 1, "part": 0}).json() == at1


# ------------------------------------------------------------------- comparison


def test_compare_gives_the_three_methods_per_step(client: TestClient, session_id: str) -> None:
    sid = session_id
    for _ in range(3):
        _approve(client, sid)
    empty = client.get(f"/api/sessions/{sid}/compare").json()
    assert empty["labelled"] == 0 and empty["methods"]["gibbs"] == [None] * 4
    _post(client, f"/api/sessions/{sid}/ground-truth/from-scene")
    c = client.get(f"/api/sessions/{sid}/compare").json()
    q = client.get(f"/api/sessions/{sid}/quality").json()
    assert c["steps"] == [0, 1, 2, 3]
    assert c["methods"]["gibbs"] == q["fowlkes_mallows"]
    for name in ("pairwise", "rigid"):
        assert len(c["methods"][name]) == 4 and all(0.0 <= v <= 1.0 for v in c["methods"][name])
    # with no push, pairwise keeps every part apart and rigid all together: they differ
    assert c["methods"]["pairwise"][0] != c["methods"]["rigid"][0]


# ---------------------------------------------------------------------- branches


def test_branch_replays_the_first_steps_then_acts_on_its_own(client: TestClient, session_id: str) -> None:
    sid = session_id
    for _ in range(3):
        _approve(client, sid)
    _label(client, sid, {"0": 1, "1": 2})
    assert client.post(f"/api/sessions/{sid}/branch", json={"at": 2}).status_code == 401
    assert _post(client, f"/api/sessions/{sid}/branch", json={"at": 9}).status_code == 422
    r = _post(client, f"/api/sessions/{sid}/branch", json={"at": 2})
    assert r.status_code == 201, r.text
    new = r.json()
    assert new["branched_from"] == {"session": sid, "at": 2} and new["n_steps"] == 2
    bid = new["id"]
    orig = client.get(f"/api/sessions/{sid}/log").json()
    br = client.get(f"/api/sessions/{bid}/log").json()
    assert br["steps"][:2] == orig["steps"][:2]
    assert client.get(f"/api/sessions/{bid}/ground-truth").json()["labels"] == {"0": 1, "1": 2}
    # the branch's belief at 2 is the original's at 2 (same log prefix, same seed)
    assert (client.get(f"/api/sessions/{bid}/belief", params={"at": 2}).json()["consensus"]
            == client.get(f"/api/sessions/{sid}/belief", params={"at": 2}).json()["consensus"])
    step = _approve(client, bid)["step"]  # it acts on its own, from the restored scene
    assert client.get(f"/api/sessions/{bid}").json()["n_steps"] == 3
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 3  # the original is untouched
    assert step["t"] == 2
    acts = [e["act"] for e in client.get(f"/api/sessions/{sid}/audit").json()]
    assert acts[-1] == "branch"


# ------------------------------------------------------------------ operators, audit


def test_named_operators_and_the_audit_trail(client: TestClient, session_id: str, tmp_path: Path) -> None:
    sid = session_id
    db = client.app.state.settings.db_path()
    run = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]
    out = subprocess.run([*run, "operators", "add", "ada", "--db", str(db)],
                         capture_output=True, text=True, check=True)
    token = out.stdout.strip()
    assert len(token) >= 24
    dup = subprocess.run([*run, "operators", "add", "ada", "--db", str(db)], capture_output=True, text=True)
    assert dup.returncode == 2 and dup.stderr.count("\n") == 1
    ada = {"Authorization": f"Bearer {token}"}
    assert client.get("/api/whoami", headers=ada).json() == {"operator": "ada"}
    assert client.get("/api/whoami", headers=AUTH).json() == {"operator": "admin"}

    p = _proposal(client, sid)
    ok = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=ada)
    assert ok.status_code == 200 and ok.json()["step"]["operator"] == "ada"
    late = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert late.status_code == 409
    q = _proposal(client, sid)
    client.post(f"/api/sessions/{sid}/proposal/reject", json={"proposal_id": q["proposal_id"]}, headers=AUTH)
    client.put(f"/api/sessions/{sid}/mode", json={"mode": "paused"}, headers=ada)
    client.post(f"/api/sessions/{sid}/stop")
    client.post(f"/api/sessions/{sid}/stop/reset", headers=ada)
    _label(client, sid, {"0": 1})

    trail = client.get(f"/api/sessions/{sid}/audit").json()
    seen = [(e["operator"], e["act"]) for e in trail]
    assert seen == [("admin", "create"), ("ada", "approve"), ("admin", "approve"), ("admin", "reject"),
                    ("ada", "mode"), ("anonymous", "stop"), ("ada", "reset-stop"), ("admin", "label")]
    assert trail[1]["proposal_id"] == p["proposal_id"] and trail[1]["detail"] is None
    assert trail[2]["detail"]["refused"] == 409  # the second approval lost, and the trail says so
    assert client.get(f"/api/sessions/{sid}/log").json()["provenance"]["audit"] == trail

    subprocess.run([*run, "operators", "revoke", "ada", "--db", str(db)], check=True, capture_output=True)
    assert client.get("/api/whoami", headers=ada).status_code == 403
    assert client.put(f"/api/sessions/{sid}/mode", json={"mode": "manual"}, headers=ada).status_code == 403


def test_the_page_socket_hears_audit_and_label_events(client: TestClient, session_id: str) -> None:
    sid = session_id
    _approve(client, sid)
    with client.websocket_connect(f"/api/sessions/{sid}/events") as ws:
        first = [ws.receive_json() for _ in range(5)]
        labels = next(m for m in first if m["type"] == "labels")
        assert labels["undo"] == 0
        _label(client, sid, {"0": 1})
        got = []
        while not ({"labels", "audit"} <= {m["type"] for m in got}):
            got.append(ws.receive_json())
        lab = next(m for m in got if m["type"] == "labels")
        assert lab["labels"] == {"0": 1} and lab["undo"] == 1 and lab["operator"] == "admin"
        aud = next(m for m in got if m["type"] == "audit")
        assert aud["entry"]["act"] == "label" and aud["entry"]["operator"] == "admin"


# --------------------------------------------------------------------------- PLY


def test_labelled_part_cloud_as_ply(client: TestClient, session_id: str) -> None:
    sid = session_id
    _approve(client, sid)
    _label(client, sid, {"0": 4, "2": 7})
    r = client.get(f"/api/sessions/{sid}/parts.ply")
    assert r.status_code == 200
    head, body = r.text.split("end_header\n")
    n = int(next(line.split()[-1] for line in head.splitlines() if line.startswith("element vertex")))
    rows = [line.split() for line in body.strip().splitlines()]
    assert len(rows) == n > 0 and all(len(row) == 5 for row in rows)
    by_part: dict[int, set[int]] = {}
    for row in rows:
        by_part.setdefault(int(row[3]), set()).add(int(row[4]))
    assert by_part[0] == {4} and by_part[2] == {7} and by_part[1] == {-1}
    n_parts = client.get(f"/api/sessions/{sid}").json()["n_parts"]
    assert set(by_part) == set(range(n_parts))


# ------------------------------------------------------------ recognition records


def test_recognition_belief_at_and_record_round_trip(client: TestClient) -> None:
    sid = client.post("/api/sessions", json={"kind": "recognition", "seed": 2}, headers=AUTH).json()["id"]
    _approve(client, sid)
    # the operator's own rotation (the planner may already be done)
    turned = client.post(f"/api/sessions/{sid}/override", json={"viewpoint": [60, 30]}, headers=AUTH)
    assert turned.status_code == 200, turned.text
    b1 = client.get(f"/api/sessions/{sid}/belief", params={"at": 1}).json()
    steps = client.get(f"/api/sessions/{sid}/steps").json()
    assert b1["probabilities"] == steps[0]["probabilities"] and b1["t"] == 1
    assert len(b1["objects"]) == len(b1["probabilities"]) and b1["step"] == steps[1]
    assert client.get(f"/api/sessions/{sid}/belief", params={"part": 0}).status_code == 422
    objects = b1["objects"]
    client.put(f"/api/sessions/{sid}/ground-truth", json={"object": objects[1]}, headers=AUTH)
    rec = client.get(f"/api/sessions/{sid}/log").json()
    assert rec["format"] == "nudge.recognition-record/1" and len(rec["iterations"]) == 3

    r = client.post("/api/sessions/import", json=rec, headers=AUTH)
    assert r.status_code == 201, r.text
    imp = r.json()
    assert imp["kind"] == "recognition" and imp["source"] == "import" and imp["n_steps"] == 2
    again = client.get(f"/api/sessions/{imp['id']}/log").json()
    assert again["iterations"] == rec["iterations"] and again["ground_truth"] == objects[1]
    assert (client.get(f"/api/sessions/{imp['id']}/quality").json()["true_probability"]
            == client.get(f"/api/sessions/{sid}/quality").json()["true_probability"])
    # undo of the object label: one act, kept per session
    assert _post(client, f"/api/sessions/{sid}/ground-truth/undo").json()["object"] is None

    before = len(client.get("/api/sessions").json())
    for broken, field in (({**rec, "objects": []}, "objects"),
                          ({**rec, "iterations": [{**rec["iterations"][0], "probabilities": [1.0]}]},
                           "iterations[0].probabilities"),
                          ({**rec, "ground_truth": "nothing"}, "ground_truth")):
        bad = client.post("/api/sessions/import", json=broken, headers=AUTH)
        assert bad.status_code == 422 and field in bad.json()["detail"], bad.text
    assert len(client.get("/api/sessions").json()) == before


# ------------------------------------------------------------------ stopping rule


def test_proposal_says_done_below_the_threshold_and_auto_pauses(make_client) -> None:
    low = make_client(stop_below=0.0)
    sid = low.post("/api/sessions", json={"seed": 3}, headers=AUTH).json()["id"]
    p = _proposal(low, sid)
    assert p["done"]["done"] is False and p["done"]["part"] == p["target"]["part"]
    assert p["target"]["gain_se"] > 0 and p["done"]["bound"] >= p["target"]["gain"] + 2 * p["target"]["gain_se"] - 1e-9
    low.__exit__(None, None, None)

    high = make_client(stop_below=50.0, db=low.app.state.settings.db_path().with_name("hi.sqlite3"))
    sid = high.post("/api/sessions", json={"seed": 3}, headers=AUTH).json()["id"]
    p = _proposal(high, sid)
    assert p["done"]["done"] is True and p["done"]["threshold"] == 50.0
    assert high.put(f"/api/sessions/{sid}/mode", json={"mode": "auto"}, headers=AUTH).status_code == 200
    with high.websocket_connect(f"/api/sessions/{sid}/events?token=test-operator-token") as ws:
        for _ in range(200):
            m = ws.receive_json()
            if m["type"] == "session" and m["session"]["mode"] == "paused":
                break
        else:
            raise AssertionError("auto mode did not pause at the stopping rule")
    s = high.get(f"/api/sessions/{sid}").json()
    assert s["mode"] == "paused" and s["n_steps"] == 0  # it stopped instead of pushing
    trail = high.get(f"/api/sessions/{sid}/audit").json()
    assert trail[-1]["act"] == "mode" and trail[-1]["operator"] == "auto"
    assert trail[-1]["detail"]["reason"] == "done"
