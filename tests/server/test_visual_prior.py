"""The visual prior learned from operators' labels: the endpoint, who may call it, which
sessions use it, and that it survives a restart."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from fastapi.testclient import TestClient

from core.segmentation.interaction_log import InteractionLog
from core.segmentation.visual import learn_prior_from_logs

AUTH = {"Authorization": "Bearer test-operator-token"}


def _proposal(client: TestClient, sid: str) -> dict:
    r = client.get(f"/api/sessions/{sid}/proposal")
    assert r.status_code == 200, r.text
    return r.json()


def _new_session(client: TestClient, seed: int) -> str:
    r = client.post("/api/sessions", json={"kind": "segmentation", "seed": seed}, headers=AUTH)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    _proposal(client, sid)  # the robot has looked: the session has parts and positions
    return sid


def test_learn_from_labelled_sessions_and_new_sessions_use_it(
    make_client: Callable[..., TestClient],
) -> None:
    client = make_client()
    assert client.get("/api/visual-prior").json() == {"prior": None}
    assert client.post("/api/visual-prior/learn").status_code == 401
    old = _new_session(client, 3)
    # nothing labelled yet: nothing to learn from, and nothing changes
    r = client.post("/api/visual-prior/learn", headers=AUTH)
    assert r.status_code == 409 and "label" in r.json()["detail"]
    assert client.get("/api/visual-prior").json() == {"prior": None}

    other = _new_session(client, 4)
    for sid in (old, other):
        assert client.post(f"/api/sessions/{sid}/ground-truth/from-scene",
                           headers=AUTH).status_code == 200
    r = client.post("/api/visual-prior/learn", headers=AUTH)
    assert r.status_code == 200, r.text
    prior = r.json()["prior"]
    assert prior["scenes"] == 2 and set(prior["sessions"]) == {old, other}
    assert 0 < prior["sigma"] < prior["v"]

    # the same numbers as learning directly from the two exported logs
    logs = [InteractionLog.from_json(client.get(f"/api/sessions/{s}/log").json())
            for s in (old, other)]
    direct, used = learn_prior_from_logs(logs)
    assert used == 2
    assert np.isclose(direct.sigma, prior["sigma"]) and np.isclose(direct.v, prior["v"])
    assert client.get("/api/visual-prior").json()["prior"] == prior

    # sessions made before keep sampling blind; new ones use the prior
    assert client.get(f"/api/sessions/{old}").json()["visual_prior"] is None
    new = _new_session(client, 5)
    assert client.get(f"/api/sessions/{new}").json()["visual_prior"] == prior
    client.post(f"/api/sessions/{new}/ground-truth/from-scene", headers=AUTH)
    q = client.get(f"/api/sessions/{new}/quality").json()["fowlkes_mallows"]
    assert q[0] is not None and 0.0 <= q[0] <= 1.0

    # after a restart on the same database: the prior and each session's choice are kept
    client.__exit__(None, None, None)
    again = make_client()  # the same database file
    assert again.get("/api/visual-prior").json()["prior"] == prior
    assert again.get(f"/api/sessions/{new}").json()["visual_prior"] == prior
    assert again.get(f"/api/sessions/{old}").json()["visual_prior"] is None


def test_the_clue_raises_quality_before_any_push(make_client: Callable[..., TestClient]) -> None:
    client = make_client()
    train = [_new_session(client, seed) for seed in (11, 12, 13)]
    for sid in train:
        client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH)
    blind = _new_session(client, 21)
    assert client.post("/api/visual-prior/learn", headers=AUTH).status_code == 200
    seeing = _new_session(client, 21)  # the same scene, now with the clue
    fm = {}
    for name, sid in (("blind", blind), ("seeing", seeing)):
        client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH)
        fm[name] = client.get(f"/api/sessions/{sid}/quality").json()["fowlkes_mallows"][0]
    assert fm["seeing"] > fm["blind"]


def test_learn_the_shape_clue(make_client: Callable[..., TestClient]) -> None:
    client = make_client()
    train = [_new_session(client, seed) for seed in (11, 12)]
    for sid in train:
        client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH)
    for bad in ({"clue": "colour"}, {"clue": 3}, {"clue": "shape", "extra": 1}):
        r = client.post("/api/visual-prior/learn", json=bad, headers=AUTH)
        assert r.status_code == 422, (bad, r.text)
    assert client.get("/api/visual-prior").json() == {"prior": None}
    r = client.post("/api/visual-prior/learn", json={"clue": "shape"}, headers=AUTH)
    assert r.status_code == 200, r.text
    prior = r.json()["prior"]
    assert prior["clue"] == "shape" and prior["sigma"] is None
    assert prior["k0"] > 0 and prior["nu0"] > 1 and prior["psi"] > 0
    logs = [InteractionLog.from_json(client.get(f"/api/sessions/{s}/log").json()) for s in train]
    direct, _ = learn_prior_from_logs(logs, "shape")
    assert np.isclose(direct.psi, prior["psi"]) and np.isclose(direct.nu0, prior["nu0"])
    # a new session samples with it: its belief is computed and scored
    new = _new_session(client, 21)
    assert client.get(f"/api/sessions/{new}").json()["visual_prior"] == prior
    client.post(f"/api/sessions/{new}/ground-truth/from-scene", headers=AUTH)
    q = client.get(f"/api/sessions/{new}/quality").json()["fowlkes_mallows"]
    assert q[0] is not None and 0.0 <= q[0] <= 1.0
    # the paper's clue again, without a body
    r = client.post("/api/visual-prior/learn", headers=AUTH)
    assert r.status_code == 200 and r.json()["prior"]["clue"] == "compact"


def _approve(client: TestClient, sid: str) -> None:
    p = _proposal(client, sid)
    r = client.post(f"/api/sessions/{sid}/proposal/approve",
                    json={"proposal_id": p["proposal_id"]}, headers=AUTH)
    assert r.status_code == 200, r.text


def test_weigh_the_clue_on_labelled_pushes(make_client: Callable[..., TestClient]) -> None:
    from core.segmentation.visual import WEIGHTS

    client = make_client()
    train = [_new_session(client, seed) for seed in (11, 12)]
    for sid in train:
        client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH)
    # labelled, but no push yet: nothing to weigh the clue on, and nothing changes
    r = client.post("/api/visual-prior/learn", json={"weigh": True}, headers=AUTH)
    assert r.status_code == 409 and "push" in r.json()["detail"]
    assert client.get("/api/visual-prior").json() == {"prior": None}
    r = client.post("/api/visual-prior/learn", json={"weigh": "yes please"}, headers=AUTH)
    assert r.status_code == 422
    for sid in train:
        for _ in range(2):
            _approve(client, sid)
        client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH)
    r = client.post("/api/visual-prior/learn", json={"weigh": True}, headers=AUTH)
    assert r.status_code == 200, r.text
    prior = r.json()["prior"]
    scores = {float(w): v for w, v in prior["weight_scores"].items()}
    assert sorted(scores) == sorted(WEIGHTS)
    assert prior["weight"] == max(scores, key=lambda w: scores[w])
    # learned again on the same sessions: the same weight (the weighing is seeded)
    again = client.post("/api/visual-prior/learn", json={"weigh": True}, headers=AUTH).json()
    assert again["prior"]["weight_scores"] == prior["weight_scores"]
    # a new session samples with the weighted clue
    new = _new_session(client, 21)
    assert client.get(f"/api/sessions/{new}").json()["visual_prior"]["weight"] == prior["weight"]
    # without weigh: full weight, as the paper
    plain = client.post("/api/visual-prior/learn", headers=AUTH).json()["prior"]
    assert plain["weight"] == 1.0 and plain["weight_scores"] is None
