"""Scene files over REST: upload (checked in full when given), list, make a session on one."""

from __future__ import annotations

from fastapi.testclient import TestClient

AUTH = {"Authorization": "Bearer test-operator-token"}

SCENE = {"format": "nudge.scene/1", "name": "duck-and-mug",
         "objects": [{"catalogue": "mug", "x": 0.50, "y": 0.10, "yaw": 0.4},
                     {"urdf": "duck_vhacd.urdf", "x": 0.58, "y": -0.05, "yaw": 1.1},
                     {"urdf": "jenga/jenga.urdf", "x": 0.64, "y": 0.12, "yaw": 0.3}]}


def test_upload_list_and_run_a_session_on_an_uploaded_scene(make_client) -> None:
    client: TestClient = make_client(robot="sim")
    assert client.post("/api/scenes", json=SCENE).status_code == 401
    r = client.post("/api/scenes", json=SCENE, headers=AUTH)
    assert r.status_code == 201, r.text
    assert r.json() == {"name": "duck-and-mug", "source": "uploaded", "objects": 3, "uploaded_by": "admin"}
    names = {s["name"]: s["source"] for s in client.get("/api/scenes").json()}
    assert names["duck-and-mug"] == "uploaded" and names["cluster4"] == "built-in"
    assert client.post("/api/scenes", json=SCENE, headers=AUTH).status_code == 409

    before = client.get("/api/scenes").json()
    for doc, field in (({**SCENE, "name": "b1", "objects": [{"urdf": "nothing.urdf", "x": 0.5, "y": 0}]},
                        "objects[0].urdf"),
                       ({**SCENE, "name": "b2", "objects": [{"catalogue": "mug", "x": 0.5, "y": 0.0},
                                                            {"catalogue": "mug", "x": 0.51, "y": 0.0}]},
                        "objects[1] overlaps objects[0]"),
                       ({**SCENE, "name": "../etc"}, "name")):
        bad = client.post("/api/scenes", json=doc, headers=AUTH)
        assert bad.status_code == 422 and field in bad.json()["detail"], bad.text
    assert client.get("/api/scenes").json() == before  # nothing kept

    assert client.post("/api/sessions", json={"scene": "no-such-scene"}, headers=AUTH).status_code == 422
    s = client.post("/api/sessions", json={"scene": "duck-and-mug", "seed": 2}, headers=AUTH)
    assert s.status_code == 201, s.text
    sid = s.json()["id"]
    started = client.post(f"/api/sessions/{sid}/start", headers=AUTH)
    assert started.status_code == 200, started.text
    assert started.json()["scene"] == "duck-and-mug" and started.json()["n_parts"] > 3
    labels = client.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH).json()["labels"]
    assert sorted(set(labels.values())) == [0, 1, 2]  # one label per body


def test_uploaded_scenes_survive_a_restart(make_client, tmp_path) -> None:
    db = tmp_path / "scenes.sqlite3"
    first = make_client(db=db)
    assert first.post("/api/scenes", json=SCENE, headers=AUTH).status_code == 201
    first.__exit__(None, None, None)
    again = make_client(db=db)
    assert "duck-and-mug" in {s["name"] for s in again.get("/api/scenes").json()}


def _panel(rgb: list[float]) -> dict:
    return {"centre": [0.0, 0.0, 0.0], "half_extents": [0.03, 0.03, 0.05], "yaw": 0.0, "rgb": rgb,
            "shape": "box"}


SET = {"format": "nudge.object-set/1", "name": "two-boxes",
       "objects": [{"name": "red", "panels": [_panel([0.9, 0.1, 0.1])]},
                   {"name": "blue", "panels": [_panel([0.1, 0.1, 0.9])]}]}


def test_upload_an_object_set_and_make_a_recognition_session_on_it(client: TestClient) -> None:
    r = client.post("/api/object-sets", json=SET, headers=AUTH)
    assert r.status_code == 201, r.text
    assert r.json()["objects"] == 2 and r.json()["source"] == "uploaded"
    listed = {s["name"]: s["source"] for s in client.get("/api/object-sets").json()}
    assert listed["two-boxes"] == "uploaded" and listed["cups"] == "built-in"
    assert client.post("/api/object-sets", json=SET, headers=AUTH).status_code == 409
    one = {**SET, "name": "one", "objects": SET["objects"][:1]}
    bad = client.post("/api/object-sets", json=one, headers=AUTH)
    assert bad.status_code == 422 and "objects" in bad.json()["detail"]
    assert "one" not in {s["name"] for s in client.get("/api/object-sets").json()}

    s = client.post("/api/sessions", json={"kind": "recognition", "objects": "two-boxes"}, headers=AUTH)
    assert s.status_code == 201, s.text
    assert s.json()["scene"] == "two-boxes" and s.json()["kind"] == "recognition"
    manager = client.app.state.manager
    ref = manager.scene_ref("recognition", "two-boxes:red")
    assert ref.endswith("two-boxes.json:red")  # the episode is given the stored file
    mixed = client.post("/api/sessions", json={"kind": "segmentation", "objects": "two-boxes"}, headers=AUTH)
    assert mixed.status_code == 422
