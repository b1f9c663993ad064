"""The dashboard in a real headless Chromium (SwiftShader WebGL) against `nudge serve`."""

from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--enable-unsafe-swiftshader", "--no-sandbox", "--headless=new", "--disable-background-networking"]
TOKEN = "web-operator-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def server(tmp_path: Path):
    port, vport = free_port(), free_port()
    env = {**os.environ, "NUDGE_DEFAULT_SESSION": "false", "NUDGE_OPERATOR_TOKEN": TOKEN, "NUDGE_SAMPLES": "60"}
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())",
         "serve", "--port", str(port), "--viser-port", str(vport), "--db", str(tmp_path / "web.db"),
         "--robot", "synthetic", "--seed", "2"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, proc.stderr.read()
            try:
                if httpx.get(f"{base}/api/config", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "nudge serve did not start"
            time.sleep(0.2)
        yield base
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def test_dashboard_end_to_end(server: str) -> None:
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), "Debian's chromium is needed: bash .ci/setup test installs it"
    sid = httpx.post(f"{server}/api/sessions", json={"seed": 2}, headers=AUTH).json()["id"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{server}/?token={TOKEN}&session={sid}")
            page.wait_for_selector("#proposal-part", timeout=60_000)

            # the embedded 3-D view: a WebGL2 context and a scene that is not blank
            frame = page.frame_locator("#view3d")
            frame.locator("canvas").first.wait_for(timeout=60_000)
            view = next(f for f in page.frames if f.url.startswith("http://127.0.0.1") and f != page.main_frame)
            has_webgl2 = view.evaluate(
                "() => [...document.querySelectorAll('canvas')].some(c => {"
                " const g = c.getContext('webgl2'); return g !== null && g instanceof WebGL2RenderingContext; })"
            )
            assert has_webgl2
            pixels = None
            for _ in range(40):  # the scene streams in over viser's websocket
                shot = np.asarray(Image.open(io.BytesIO(page.locator("#view3d").screenshot())).convert("RGB"))
                colours = len(np.unique(shot.reshape(-1, 3)[::7], axis=0))
                if shot.std() > 10 and colours > 50:
                    pixels = shot
                    break
                time.sleep(0.5)
            assert pixels is not None, "the 3-D view stayed blank"

            # approve the proposed push: the step count rises
            assert page.locator("#step-count").inner_text() == "0"
            page.click("#approve")
            page.wait_for_function("document.getElementById('step-count').textContent === '1'", timeout=60_000)
            page.wait_for_selector("#step-log li")

            # label two parts of one object: quality appears
            page.click("#palette .swatch[data-label='0']")
            page.click("#parts-list .part[data-part='0']")
            page.wait_for_selector("#parts-list .part[data-part='0']:has-text('0: 0')")
            page.click("#parts-list .part[data-part='1']")
            page.wait_for_function(
                "document.getElementById('quality-text').textContent.includes('Fowlkes-Mallows')", timeout=60_000
            )
            gt = httpx.get(f"{server}/api/sessions/{sid}/ground-truth").json()["labels"]
            assert gt == {"0": 0, "1": 0}
            q = httpx.get(f"{server}/api/sessions/{sid}/quality").json()
            assert q["steps"] == [0, 1] and all(v is not None for v in q["fowlkes_mallows"])

            # learn the visual prior from the labelled sessions: the page shows sigma, v, scenes
            assert page.text_content("#visual-prior") == "none learned"
            page.click("#learn-prior")
            page.wait_for_function(
                "document.getElementById('visual-prior').textContent.includes('from 1 scene')",
                timeout=30_000,
            )
            prior = httpx.get(f"{server}/api/visual-prior").json()["prior"]
            assert prior["scenes"] == 1 and prior["sessions"] == [sid]
            assert prior["clue"] == "compact"
            # and the shape clue, chosen on the page
            page.select_option("#prior-clue", "shape")
            page.click("#learn-prior")
            page.wait_for_function(
                "document.getElementById('visual-prior').textContent.startsWith('shape clue')",
                timeout=30_000,
            )
            assert httpx.get(f"{server}/api/visual-prior").json()["prior"]["clue"] == "shape"

            # the big Stop latches
            page.click("#stop")
            page.wait_for_function("document.body.classList.contains('stopped')", timeout=10_000)
            assert httpx.get(f"{server}/api/sessions/{sid}").json()["stopped"] is True

            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "dashboard.png"))
            assert not errors, errors
        finally:
            browser.close()


def test_dashboard_recognition_session(server: str) -> None:
    from playwright.sync_api import sync_playwright

    r = httpx.post(f"{server}/api/sessions", json={"kind": "recognition", "seed": 3}, headers=AUTH)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{server}/?token={TOKEN}&session={sid}")
            page.wait_for_selector("#proposal-part", timeout=60_000)
            assert "turn to" in page.locator("#proposal-body").inner_text()
            assert page.locator("#turn-form").is_visible() and not page.locator("#override").is_visible()
            page.click("#approve")
            page.wait_for_function("document.getElementById('step-count').textContent === '1'", timeout=60_000)
            page.fill("#turn-el", "30")
            page.fill("#turn-az", "90")
            page.click("#turn")
            page.wait_for_function("document.getElementById('step-count').textContent === '2'", timeout=60_000)
            page.click("#label-from-scene")
            page.wait_for_function(
                "document.getElementById('quality-text').textContent.includes('P(true object) after 2 rotations')",
                timeout=60_000,
            )
            steps = httpx.get(f"{server}/api/sessions/{sid}/steps").json()
            assert steps[-1]["viewpoint"] == [30.0, 90.0] and steps[-1]["source"] == "override"
            assert httpx.get(f"{server}/api/sessions/{sid}/ground-truth").json()["object"]
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "dashboard-recognition.png"))
            assert not errors, errors
        finally:
            browser.close()
