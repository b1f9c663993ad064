"""The viser 3-D view on its own port (127.0.0.1), and the robot that is not there."""

from __future__ import annotations

import socket
import threading
import time

import httpx

AUTH = {"Authorization": "Bearer test-operator-token"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout: float = 30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_view_draws_parts_proposal_and_passes_clicks(make_client) -> None:
    port = free_port()
    client = make_client(viewer=True, viser_port=port)
    viewer = client.app.state.viewer
    assert viewer.server.get_host() == "127.0.0.1"  # never viser's 0.0.0.0 default
    assert client.get("/api/config").json()["viser_url"] == f"http://127.0.0.1:{port}/"
    assert httpx.get(f"http://127.0.0.1:{port}/", timeout=10).status_code == 200

    sid = client.post("/api/sessions", json={}, headers=AUTH).json()["id"]
    assert client.put("/api/viewer", json={"session_id": sid, "colouring": "consensus"}).status_code == 200
    p = client.get(f"/api/sessions/{sid}/proposal").json()
    n = client.get(f"/api/sessions/{sid}").json()["n_parts"]
    assert wait_for(lambda: viewer._drawn is not None and viewer._drawn.arrows and len(viewer._handles) == n)
    snap = viewer._drawn
    assert snap.session_id == sid and snap.arrows[0][0] == p["target"]["part"]
    assert len(snap.arrows) == 1 + len(p["alternatives"])
    assert viewer._cloud is not None and len(viewer._cloud.points) == sum(len(c) for c in snap.clouds)

    # a click on a part's handle arrives from viser's thread pool; the page hears of it
    with client.websocket_connect(f"/api/sessions/{sid}/events") as ws:
        for _ in range(5):  # the snapshot
            ws.receive_json()
        handle = viewer._handles[3]
        threading.Thread(target=lambda: handle._impl.click_cb[0].callback(None)).start()
        for _ in range(50):
            msg = ws.receive_json()
            if msg["type"] == "selection":
                break
        assert msg == {"type": "selection", "part": 3}
    assert wait_for(lambda: viewer._drawn.selected == 3)
    # the view only watches: nothing moved
    assert client.get(f"/api/sessions/{sid}").json()["n_steps"] == 0
    # bad focus requests are 4xx
    assert client.put("/api/viewer", json={"session_id": "ffff"}).status_code == 404
    assert client.put("/api/viewer", json={"session_id": sid, "colouring": "x"}).status_code == 422


def test_sample_colouring_cycles(make_client) -> None:
    client = make_client(viewer=True, viser_port=free_port())
    viewer = client.app.state.viewer
    viewer.cycle_s = 0.1
    sid = client.post("/api/sessions", json={}, headers=AUTH).json()["id"]
    client.put("/api/viewer", json={"session_id": sid, "colouring": "samples"})
    client.get(f"/api/sessions/{sid}/proposal")
    assert wait_for(lambda: viewer._drawn is not None and len(viewer._drawn.samples) > 1)
    start = viewer._sample
    assert wait_for(lambda: viewer._sample >= start + 3)


def test_missing_robot_module_is_refused_at_creation_not_a_dead_server(make_client) -> None:
    client = make_client(robot="server.no_such_module:make_episode")
    assert client.get("/").status_code == 200
    r = client.post("/api/sessions", json={}, headers=AUTH)
    assert r.status_code == 422 and "no_such_module" in r.json()["detail"]
    assert client.get("/api/sessions").json() == []
    assert client.get("/api/config").status_code == 200


def test_parts_in_rect_projects_with_the_camera() -> None:
    import numpy as np

    from server.viewer import parts_in_rect

    # camera at z = -1 looking along +z (identity: OpenCV axes = robot axes), 90 deg fov, 2:1
    centres = np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0], [-1.5, 0, 0], [0, 0, -2]], float)
    cam = dict(position=np.array([0, 0, -1.0]), wxyz=np.array([1.0, 0, 0, 0]), fov=np.pi / 2, aspect=2.0)
    # u = 0.5 + 0.5 x / (2 z), v = 0.5 + 0.5 y / z: part 1 at u = 0.625, part 2 at v = 0.75,
    # part 3 at u = 0.125, part 4 behind the camera
    assert parts_in_rect(centres, **cam, screen_min=(0.0, 0.0), screen_max=(1.0, 1.0)) == [0, 1, 2, 3]
    assert parts_in_rect(centres, **cam, screen_min=(0.45, 0.45), screen_max=(0.55, 0.55)) == [0]
    assert parts_in_rect(centres, **cam, screen_min=(0.6, 0.4), screen_max=(0.65, 0.6)) == [1]
    assert parts_in_rect(centres, **cam, screen_min=(0.4, 0.7), screen_max=(0.6, 0.8)) == [2]
    assert parts_in_rect(centres, **cam, screen_min=(0.1, 0.4), screen_max=(0.2, 0.6)) == [3]
    # turned half a turn about y, the camera at z = +1 sees the same scene mirrored in x
    turned = dict(cam, position=np.array([0, 0, 1.0]), wxyz=np.array([0, 0, 1.0, 0]))
    assert parts_in_rect(centres[:2], **turned, screen_min=(0.3, 0.4), screen_max=(0.4, 0.6)) == [1]
