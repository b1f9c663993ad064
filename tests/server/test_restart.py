"""`nudge serve` as a real uvicorn process: acknowledged steps survive `kill -9`."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

TOKEN = "restart-operator-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
NUDGE = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(db: Path, port: int, *extra: str, viewer: bool = False) -> subprocess.Popen:
    env = {**os.environ, "NUDGE_DEFAULT_SESSION": "false", "NUDGE_OPERATOR_TOKEN": TOKEN, "NUDGE_SAMPLES": "40"}
    env["NUDGE_VIEWER"] = "true" if viewer else "false"
    proc = subprocess.Popen(
        [*NUDGE, "serve", "--port", str(port), "--db", str(db), *extra],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # kill -9 the whole group: the robot child too
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"nudge serve exited: {proc.stderr.read()}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/config", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
    kill(proc)
    raise AssertionError("nudge serve did not answer within 60 s")


def kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)


@pytest.fixture()
def servers():
    procs: list[subprocess.Popen] = []
    yield procs
    for p in procs:
        kill(p)


def test_steps_survive_kill_9(tmp_path: Path, servers: list) -> None:
    db = tmp_path / "nudge.sqlite3"
    port = free_port()
    servers.append(start(db, port, "--robot", "synthetic", "--seed", "4"))
    base = f"http://127.0.0.1:{port}"
    with httpx.Client(base_url=base, timeout=60) as c:
        sid = c.post("/api/sessions", json={}, headers=AUTH).json()["id"]
        for _ in range(3):
            p = c.get(f"/api/sessions/{sid}/proposal").json()
            r = c.post(f"/api/sessions/{sid}/proposal/approve", json={"proposal_id": p["proposal_id"]}, headers=AUTH)
            assert r.status_code == 200
        c.put(f"/api/sessions/{sid}/ground-truth", json={"labels": {"0": 1, "1": 1}}, headers=AUTH)
        c.put(f"/api/sessions/{sid}/mode", json={"mode": "paused"}, headers=AUTH)
        log_before = c.get(f"/api/sessions/{sid}/log").json()
        steps_before = c.get(f"/api/sessions/{sid}/steps").json()
        parts_before = c.get(f"/api/sessions/{sid}/parts").json()
    kill(servers.pop())

    servers.append(start(db, port, "--robot", "synthetic", "--seed", "4"))
    with httpx.Client(base_url=base, timeout=60) as c:
        s = c.get(f"/api/sessions/{sid}").json()
        assert s["n_steps"] == 3 and s["mode"] == "paused" and s["labelled"] == 2 and s["seed"] == 4
        log_after = c.get(f"/api/sessions/{sid}/log").json()
        for key in ("n_parts", "positions", "steps", "ground_truth"):
            assert log_after[key] == log_before[key], key
        assert c.get(f"/api/sessions/{sid}/steps").json() == steps_before
        # the scene comes back as it was: the next push starts from the stored poses
        p = c.get(f"/api/sessions/{sid}/proposal").json()
        assert p["made_at_step"] == 3
        r = c.post(f"/api/sessions/{sid}/step", headers=AUTH)
        assert r.status_code == 200 and r.json()["session"]["n_steps"] == 4
        parts_after = c.get(f"/api/sessions/{sid}/parts").json()
        assert len(parts_after["parts"]) >= len(parts_before["parts"])


def test_serve_refuses_bad_flags_with_status_2(tmp_path: Path) -> None:
    out = subprocess.run(
        [*NUDGE, "serve", "--port", "99999", "--db", str(tmp_path / "x.db")],
        capture_output=True, text=True, timeout=60,
    )
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "port" in out.stderr
    assert not (tmp_path / "x.db").exists()


def test_serve_defaults_print_the_url_and_serve_the_page(tmp_path: Path, servers: list) -> None:
    """`nudge serve` with the default robot (sim) and the 3-D view: the page answers at once
    (the robot starts only when a session needs it)."""
    port, vport = free_port(), free_port()
    env = {**os.environ, "XDG_DATA_HOME": str(tmp_path / "data")}
    env.pop("NUDGE_OPERATOR_TOKEN", None)
    proc = subprocess.Popen(
        [*NUDGE, "serve", "--port", str(port), "--viser-port", str(vport)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    servers.append(proc)
    first = proc.stderr.readline()
    assert first.strip() == f"Nudge dashboard: http://127.0.0.1:{port}/"
    lines = [proc.stderr.readline() for _ in range(3)]
    assert lines[0].strip() == f"3-D view: http://127.0.0.1:{vport}/"
    assert str(tmp_path / "data" / "nudge" / "nudge.sqlite3") in lines[1]
    token = lines[2].split("operator token:")[1].strip()
    assert len(token) >= 16
    deadline = time.monotonic() + 60
    while True:
        try:
            r = httpx.get(f"http://127.0.0.1:{port}/", timeout=2)
            break
        except httpx.HTTPError:
            assert time.monotonic() < deadline
            time.sleep(0.2)
    assert r.status_code == 200 and "<title>Nudge</title>" in r.text
    assert httpx.get(f"http://127.0.0.1:{port}/static/app.js").status_code == 200
    cfg = httpx.get(f"http://127.0.0.1:{port}/api/config").json()
    assert cfg["robot"] == "sim" and cfg["viser_url"] == f"http://127.0.0.1:{vport}/"
    assert httpx.get(f"http://127.0.0.1:{vport}/", timeout=10).status_code == 200
    # a segmentation session on the default scene is open from the start, and the simulated
    # robot looks at it: its proposal comes with parts
    listed = httpx.get(f"http://127.0.0.1:{port}/api/sessions").json()
    assert [(s["kind"], s["mode"]) for s in listed] == [("segmentation", "manual")]
    sid = listed[0]["id"]
    p = httpx.get(f"http://127.0.0.1:{port}/api/sessions/{sid}/proposal", timeout=120)
    assert p.status_code == 200, p.text
    assert httpx.get(f"http://127.0.0.1:{port}/api/sessions/{sid}").json()["n_parts"] > 3
    # the generated token is the one that works
    r = httpx.post(f"http://127.0.0.1:{port}/api/sessions", json={}, headers={"Authorization": f"Bearer {token}"})
    assert r.status_code == 201
