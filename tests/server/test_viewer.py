"""The viser 3-D view on its own port (127.0.0.1), and the robot that is not there."""

from __future__ import annotations

import socket
import threading
import time

import httpx
import numpy as np

from server.viewer import (
    NEUTRAL,
    SELECTED,
    TOP_ARROWS,
    Snapshot,
    arrow_geometry,
    colour_map,
    entropy_raster,
    part_colours,
)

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
    # the top five candidates at once, the proposal first
    assert len(snap.arrows) == min(TOP_ARROWS, 1 + len(p["alternatives"]))
    assert [a[0] for a in snap.arrows[1:]] == [q["part"] for q in p["alternatives"]][: TOP_ARROWS - 1]
    assert wait_for(lambda: sum(n.startswith("/proposal/arrow_") for n in viewer._nodes) == len(snap.arrows))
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


def _snap(n: int = 6, **kw) -> Snapshot:
    rng = np.random.default_rng(0)
    base = dict(session_id="s", kind="segmentation", version=1, clouds=[],
                centres=rng.uniform(0, 1, (n, 3)), samples=rng.integers(0, 3, (4, n)),
                consensus=np.array([0, 0, 1, 1, 2, 2][:n]), uncertainty=rng.uniform(0, 1, n),
                arrows=[], has_belief=True)
    base.update(kw)
    return Snapshot(**base)


def test_pair_colouring_is_the_coassignment_row_through_the_colour_map() -> None:
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 1, (6, 6))
    co = (a + a.T) / 2
    np.fill_diagonal(co, 1.0)
    for i in (0, 4):
        out = part_colours(_snap(coassignment=co, selected=i), "pair", 0)
        expected = colour_map(co[i])
        others = [j for j in range(6) if j != i]
        np.testing.assert_array_equal(out[others], expected[others])
        np.testing.assert_array_equal(out[i], SELECTED)
    # the ends of the map differ, so the colouring does show the row
    assert not np.array_equal(colour_map(np.array([0.0])), colour_map(np.array([1.0])))
    # no selection, or no belief for this step: neutral
    np.testing.assert_array_equal(part_colours(_snap(coassignment=co), "pair", 0), np.tile(NEUTRAL, (6, 1)))
    np.testing.assert_array_equal(part_colours(_snap(has_belief=False), "consensus", 0),
                                  np.tile(NEUTRAL, (6, 1)))
    # samples are stepped by index, consensus is the consensus
    snap = _snap()
    assert not np.array_equal(part_colours(snap, "samples", 0), part_colours(snap, "samples", 1))
    np.testing.assert_array_equal(part_colours(snap, "samples", 5), part_colours(snap, "samples", 1))


def test_top_arrows_start_at_the_plan_and_scale_with_gain() -> None:
    d = np.array([0.6, 0.8, 0.0])
    gains = [0.4, 0.3, 0.1, 0.05, 0.0]
    arrows = [(k, np.array([0.5, 0.1 * k, 0.03]), d, g) for k, g in enumerate(gains)]
    geo = arrow_geometry(arrows)
    assert len(geo) == 5
    lengths = [float(np.linalg.norm(seg[1] - seg[0])) for seg, _, _ in geo]
    radii = [r for _, _, r in geo]
    assert all(a > b for a, b in zip(lengths, lengths[1:], strict=False))
    assert all(a > b for a, b in zip(radii, radii[1:], strict=False))
    # the length grows linearly with the gain relative to the best one
    np.testing.assert_allclose(lengths, 0.04 + 0.08 * np.array(gains) / gains[0])
    for (seg, _colour, _), (_, start, _, _) in zip(geo, arrows, strict=True):
        np.testing.assert_allclose(seg[0], start)
        np.testing.assert_allclose((seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0]), d)
    assert not np.array_equal(geo[0][1], geo[-1][1])  # coloured by gain


def test_entropy_raster_is_the_episodes_else_entropy_minus_gain() -> None:
    cands = [{"viewpoint": [30.0, 0.0], "gain": 0.5}, {"viewpoint": [90.0, 45.0], "gain": 0.2}]
    vps, h = entropy_raster({"candidates": cands, "entropy": 1.2, "scene": None})
    np.testing.assert_allclose(vps, [[30, 0], [90, 45]])
    np.testing.assert_allclose(h, [0.7, 1.0])
    scene = {"raster": {"viewpoints": [[10.0, 5.0]], "expected_entropy": [0.3]}}
    vps, h = entropy_raster({"candidates": cands, "entropy": 1.2, "scene": scene})
    np.testing.assert_allclose(vps, [[10, 5]])
    np.testing.assert_allclose(h, [0.3])


def test_parts_view_keeps_the_display_fields_and_old_views_still_load() -> None:
    from robots.episodes.types import PartsView, PlannedPush

    plan = PlannedPush(0, np.zeros(3), np.array([1.0, 0, 0]), 0.1)
    base = np.eye(4)
    base[2, 3] = 0.01
    view = PartsView(np.ones((2, 3)), np.ones((2, 3)), np.array([True, False]), (plan, None),
                     joint_names=("a", "b"), joints=np.array([0.1, -0.2]), T_robot_base=base,
                     table=np.array([0.1, 1.0, -0.5, 0.5, 0.0]))
    back = PartsView.from_geometry_json(view.geometry_json())
    assert back.joint_names == ("a", "b")
    np.testing.assert_allclose(back.joints, [0.1, -0.2])
    np.testing.assert_allclose(back.T_robot_base, base)
    np.testing.assert_allclose(back.table, view.table)
    old = view.geometry_json()
    del old["arm"], old["table"]
    legacy = PartsView.from_geometry_json(old)
    assert legacy.joint_names == () and len(legacy.joints) == 0 and len(legacy.table) == 0
    np.testing.assert_allclose(legacy.T_robot_base, np.eye(4))


def test_parts_are_shown_neutral_while_the_sampler_thinks() -> None:
    from types import SimpleNamespace

    from server.viewer import snapshot_of, status_text

    positions = np.array([[0.5, 0.0, 0.02], [0.6, 0.1, 0.02], [0.7, -0.1, 0.03]])
    session = SimpleNamespace(
        id="x", kind="segmentation", version=0, n_parts=3, n_steps=0, view=None, clouds=(),
        log=SimpleNamespace(positions=positions, born=np.zeros(3, int)), belief=None,
        proposal=None, labels={}, status="thinking", steps=[])
    snap = snapshot_of(session)
    np.testing.assert_allclose(snap.centres, positions)
    assert not snap.has_belief and status_text(snap) == "sampler thinking..."
    np.testing.assert_array_equal(part_colours(snap, "samples", 0), np.tile(NEUTRAL, (3, 1)))
    # a belief of an earlier step is not this step's: still neutral, still thinking
    from core.segmentation.belief import Belief

    old = Belief(t=0, coassignment=np.eye(3), consensus=np.arange(3), uncertainty=np.zeros(3),
                 samples=np.zeros((2, 3), np.int64), gains=[], seconds=0.0)
    session.belief, session.n_steps, session.status = old, 1, "idle"
    snap = snapshot_of(session)
    assert not snap.has_belief and status_text(snap) == "sampler thinking..."
    session.n_steps = 0
    snap = snapshot_of(session)
    assert snap.has_belief and status_text(snap) == ""
    np.testing.assert_array_equal(part_colours(snap, "consensus", 0), _palette_rows(np.arange(3)))


def _palette_rows(labels: np.ndarray) -> np.ndarray:
    from server.viewer import PALETTE

    return PALETTE[labels % len(PALETTE)]


def test_samples_are_stepped_one_at_a_time(make_client) -> None:
    client = make_client(viewer=True, viser_port=free_port())
    viewer = client.app.state.viewer
    viewer.cycle_s = 0.1
    sid = client.post("/api/sessions", json={}, headers=AUTH).json()["id"]
    client.put("/api/viewer", json={"session_id": sid, "colouring": "samples"})
    client.get(f"/api/sessions/{sid}/proposal")
    assert wait_for(lambda: viewer._drawn is not None and viewer._drawn.has_belief
                    and len(viewer._drawn.samples) > 2 and len(viewer._handles) == len(viewer._drawn.centres))
    viewer.set_playing(False)
    time.sleep(0.3)
    start = viewer._sample

    def shows(k: int) -> bool:
        want = part_colours(viewer._drawn, "samples", k)
        return all(tuple(h.color) == tuple(int(x) for x in c) for h, c in zip(viewer._handles, want, strict=True))

    viewer.step_sample(1)
    assert wait_for(lambda: shows(start + 1))
    viewer.step_sample(-1)
    viewer.step_sample(-1)
    assert wait_for(lambda: shows(start - 1))
    time.sleep(0.4)  # paused: the colouring stays
    assert viewer._sample == start - 1
    viewer.set_playing(True)
    assert wait_for(lambda: viewer._sample >= start + 2)


def test_replay_focus_is_not_overwritten_by_live_events(make_client) -> None:
    client = make_client(viewer=True, viser_port=free_port())
    viewer = client.app.state.viewer
    sid = client.post("/api/sessions", json={"seed": 2}, headers=AUTH).json()["id"]
    client.put("/api/viewer", json={"session_id": sid, "colouring": "consensus"})
    for _ in range(2):
        p = client.get(f"/api/sessions/{sid}/proposal").json()
        r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]},
                        headers=AUTH)
        assert r.status_code == 200, r.text
    assert client.put("/api/viewer", json={"session_id": sid, "at": 0}).status_code == 200
    # the drawing thread sets what it draws first, then its layers and the status line
    assert wait_for(lambda: viewer._drawn is not None and viewer._drawn.at == 0
                    and "step 0 of 2 (replay)" in (viewer._keys.get("status") or ""))
    replay = viewer._drawn
    assert replay.has_belief
    # the push made from step 0 is drawn from its stored plan
    steps = client.get(f"/api/sessions/{sid}/log").json()["steps"]
    assert replay.made is not None and replay.made[0] == steps[0]["action"]
    # live events (a third push, its belief and proposal) do not replace the replayed step
    p = client.get(f"/api/sessions/{sid}/proposal").json()
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]},
                    headers=AUTH)
    assert r.status_code == 200, r.text
    client.get(f"/api/sessions/{sid}/proposal")
    time.sleep(0.5)
    assert viewer._drawn is replay or viewer._drawn.at == 0
    with viewer._lock:
        assert viewer._latest.at == 0
    # live again
    assert client.put("/api/viewer", json={"session_id": sid}).status_code == 200
    assert wait_for(lambda: viewer._drawn.at is None and viewer._drawn.n_steps == 3
                    and "replay" not in (viewer._keys.get("status") or ""))


def test_recognition_view_draws_a_sphere_per_object_and_the_entropy_raster(make_client) -> None:
    client = make_client(viewer=True, viser_port=free_port())
    viewer = client.app.state.viewer
    sid = client.post("/api/sessions", json={"kind": "recognition", "seed": 1}, headers=AUTH).json()["id"]
    client.put("/api/viewer", json={"session_id": sid})
    assert client.get(f"/api/sessions/{sid}/proposal").status_code == 200
    assert wait_for(lambda: viewer._drawn is not None and viewer._drawn.recognition is not None
                    and "/recognition/raster" in viewer._nodes)
    rec = viewer._drawn.recognition
    session = client.app.state.manager.sessions[sid]
    cands = session.stored_view["candidates"]
    h_now = session.iterations()[-1]["entropy"]
    vps, h = entropy_raster(rec)
    np.testing.assert_allclose(h, [h_now - c["gain"] for c in cands])
    # drawn: one point per candidate, yellow where the least entropy is expected
    raster = viewer._nodes["/recognition/raster"]
    assert len(raster.points) == len(cands)
    best = int(np.argmin(h))
    np.testing.assert_array_equal(raster.colors[best], colour_map(np.array([1.0]))[0])
    # one wire sphere per candidate object, labelled with its probability
    objects = rec["objects"]
    assert sum(n.startswith("/recognition/sphere_label_") for n in viewer._nodes) == len(objects) > 1
    spheres = [h for h in viewer._particle_clouds if not hasattr(h, "points")]
    assert len(spheres) == len(objects)
    assert len({tuple(np.round(s.position, 6)) for s in spheres}) == len(objects)


def test_sim_arm_follows_the_robot_after_a_push(make_client) -> None:
    client = make_client(robot="sim", samples=40, viewer=True, viser_port=free_port())
    viewer = client.app.state.viewer
    sid = client.post("/api/sessions", json={"seed": 0}, headers=AUTH).json()["id"]
    client.put("/api/viewer", json={"session_id": sid})
    p = client.get(f"/api/sessions/{sid}/proposal").json()
    assert wait_for(lambda: viewer._drawn is not None and viewer._drawn.arm is not None
                    and viewer.arm_joints() is not None, 60)
    names, before, base = viewer._drawn.arm
    assert len(names) == 7 and names[0] == "lbr_iiwa_joint_1"
    np.testing.assert_allclose([viewer.arm_joints()[n] for n in names], before)
    assert viewer._drawn.table is not None and wait_for(lambda: "/table" in viewer._nodes)
    assert viewer._drawn.cameras is not None and len(viewer._drawn.cameras) >= 3
    r = client.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]},
                    headers=AUTH)
    assert r.status_code == 200, r.text
    assert wait_for(lambda: viewer._drawn.n_steps == 1, 60)
    names2, after, _ = viewer._drawn.arm
    assert names2 == names and np.abs(after - before).max() > 0.05
    # the drawn arm follows: its joints are the snapshot's after the push
    assert wait_for(lambda: np.allclose([viewer.arm_joints()[n] for n in names], after))
    # the arm is drawn where the push ended: by forward kinematics of the drawn model (robot
    # frame) the rod's tip is at the end of the planned stroke
    urdf = viewer._arm._urdf
    T_rod = base @ urdf.get_transform("rod", urdf.base_link)  # the rod's centre, z along it
    plan = p["target"]["plan"]
    end = np.asarray(plan["start"]) + plan["distance"] * np.asarray(plan["direction"])
    tip = T_rod[:3, 3] + T_rod[:3, 2] * 0.09  # rod 18 cm
    assert np.linalg.norm(tip - end) < 0.02
