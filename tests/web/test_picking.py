"""Picking in a real browser: a click on a part's handle in the 3-D view (viser, in the
page's iframe) selects that part on the page, and in label mode labels it; a shift-drag
rectangle labels every part it encloses."""

from __future__ import annotations

import time

import httpx
import numpy as np
from scipy.spatial.transform import Rotation

TOKEN = "pick-operator-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def project(camera, point: np.ndarray, width: float, height: float) -> tuple[float, float]:
    """Pixel of a robot-frame point in a viser client's view (OpenCV camera: x right,
    y down, z forward; fov is vertical)."""
    w, x, y, z = camera.wxyz
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    p = R.T @ (np.asarray(point, float) - np.asarray(camera.position, float))
    f = (height / 2) / np.tan(camera.fov / 2)
    return width / 2 + f * p[0] / p[2], height / 2 + f * p[1] / p[2]


def test_click_on_a_part_in_the_3d_view_selects_and_labels_it(live_dashboard, browser) -> None:
    app, base = live_dashboard(robot="synthetic", operator_token=TOKEN, samples=40,
                               compute="thread", viewer_cycle_s=5.0)
    sid = httpx.post(f"{base}/api/sessions", json={"seed": 5}, headers=AUTH).json()["id"]
    viewer = app.state.viewer
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(f"{base}/?token={TOKEN}&session={sid}")
    page.wait_for_selector("#proposal-part", timeout=60_000)
    page.frame_locator("#view3d").locator("canvas").first.wait_for(timeout=60_000)
    # wait until the browser's camera is known to the server and at rest
    box = page.locator("#view3d").bounding_box()
    assert box is not None
    client = None
    for _ in range(100):
        clients = list(viewer.server.get_clients().values())
        if clients and viewer._handles:
            client = clients[0]
            if time.time() - client.camera.update_timestamp > 1.0:
                break
        time.sleep(0.1)
    assert client is not None
    # pick the part whose handle is nearest the camera (not hidden behind others)
    centres = viewer._drawn.centres
    dist = np.linalg.norm(centres - np.asarray(client.camera.position), axis=1)
    part = int(np.argmin(dist))
    u, v = project(client.camera, centres[part], box["width"], box["height"])
    assert 0 < u < box["width"] and 0 < v < box["height"]
    page.mouse.click(box["x"] + u, box["y"] + v)
    page.wait_for_function(
        f"document.getElementById('selected-part').textContent === '{part}'", timeout=20_000
    )
    # in label mode a click labels the part with the current label
    page.click("#palette .swatch[data-label='3']")
    page.mouse.click(box["x"] + u, box["y"] + v)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        labels = httpx.get(f"{base}/api/sessions/{sid}/ground-truth").json()["labels"]
        if labels:
            break
        time.sleep(0.1)
    assert labels == {str(part): 3}

    # shift-drag a rectangle round a few parts: all the parts it encloses get label 5
    pix = np.array([project(client.camera, c, box["width"], box["height"]) for c in centres])
    order = np.argsort(np.linalg.norm(pix - pix[part], axis=1))[:3]
    lo, hi = pix[order].min(axis=0) - 6, pix[order].max(axis=0) + 6
    enclosed = {
        str(i) for i, (u_, v_) in enumerate(pix)
        if lo[0] <= u_ <= hi[0] and lo[1] <= v_ <= hi[1]
    }
    page.click("#palette .swatch[data-label='5']")
    page.keyboard.down("Shift")
    page.mouse.move(box["x"] + lo[0], box["y"] + lo[1])
    page.mouse.down()
    page.mouse.move(box["x"] + hi[0], box["y"] + hi[1], steps=8)
    page.mouse.up()
    page.keyboard.up("Shift")
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        labels = httpx.get(f"{base}/api/sessions/{sid}/ground-truth").json()["labels"]
        if any(v == 5 for v in labels.values()):
            break
        time.sleep(0.1)
    assert {k for k, v in labels.items() if v == 5} == enclosed
