"""The 3-D view's camera in a real browser: a page opens framed on the scene it shows, also
when it draws viser's replay of the scene window by window, and a page's turned view stays
turned across redraws of the same session."""

from __future__ import annotations

import asyncio
import time

import httpx
import numpy as np
import pytest

TOKEN = "camera-operator-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def replay_first_window_alone(monkeypatch: pytest.MonkeyPatch, *, size: int = 16,
                              pause_s: float = 0.5) -> None:
    """viser replays the scene to a new page in windows of messages; on a busy server the page
    draws the first window before the next arrives. Make that happen every time: the first
    window of the replay is `size` messages, and the rest follows `pause_s` later."""
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    window_loop = AsyncMessageBuffer._window_loop

    async def first_window_alone(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        first = self.persistent_messages  # the broadcast buffer, which holds the scene
        if first:
            full, self.max_window_size = self.max_window_size, size
        async for window in window_loop(self, *args, **kwargs):
            yield window
            if first:
                first = False
                self.max_window_size = full
                await asyncio.sleep(pause_s)

    monkeypatch.setattr(AsyncMessageBuffer, "_window_loop", first_window_alone)


def camera_at_rest(viewer, known: set[int], timeout_s: float = 60.0):  # type: ignore[no-untyped-def]
    """The camera of the page that connected last (a client id not in `known`), once it has
    reported no change for a second and a half."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        new = [c for i, c in viewer.server.get_clients().items() if i not in known]
        if new and time.time() - new[0].camera.update_timestamp > 1.5:
            known.add(new[0].client_id)
            return new[0].camera
        time.sleep(0.1)
    raise AssertionError("no page reported its camera")


def test_a_page_opens_framed_on_its_session_and_keeps_a_turned_view(
    monkeypatch: pytest.MonkeyPatch, live_dashboard, browser
) -> None:
    replay_first_window_alone(monkeypatch)
    app, base = live_dashboard(robot="synthetic", operator_token=TOKEN, samples=40,
                               compute="thread", viewer_cycle_s=5.0, default_session=False)
    seg = httpx.post(f"{base}/api/sessions", json={"seed": 5}, headers=AUTH).json()["id"]
    rec = httpx.post(f"{base}/api/sessions", json={"kind": "recognition", "seed": 1},
                     headers=AUTH).json()["id"]
    for sid in (seg, rec):
        assert httpx.get(f"{base}/api/sessions/{sid}/proposal", timeout=120).status_code == 200
    viewer = app.state.viewer
    known: set[int] = set()

    def open_page(sid: str):  # type: ignore[no-untyped-def]
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"{base}/?token={TOKEN}&session={sid}")
        page.frame_locator("#view3d").locator("canvas").first.wait_for(timeout=60_000)
        camera = camera_at_rest(viewer, known)
        assert viewer._drawn is not None and viewer._drawn.session_id == sid
        # aimed where the view frames this session (the camera of pages opened
        # from now on), from less than a metre (viser's own default camera is
        # 5.2 m from the origin)
        framing = viewer.server.initial_camera
        distance = np.linalg.norm(camera.position - camera.look_at)
        assert distance < 1.0, f"the page opened {distance:.2f} m from what it looks at"
        np.testing.assert_allclose(camera.look_at, framing.look_at, atol=1e-3)
        np.testing.assert_allclose(camera.position, framing.position, atol=1e-3)
        return page, camera

    _, camera = open_page(seg)
    centres = viewer._drawn.centres  # the target is the middle of the parts
    assert np.all(centres.min(axis=0)[:2] <= camera.look_at[:2])
    assert np.all(camera.look_at[:2] <= centres.max(axis=0)[:2])

    # the operator turns the view; a redraw of the same session leaves it turned
    turned = camera.position + np.array([0.1, 0.3, 0.05])
    camera.position = turned
    camera.look_at = viewer.server.initial_camera.look_at
    time.sleep(1.0)
    drawn = viewer.updates
    assert httpx.put(f"{base}/api/viewer", json={"session_id": seg, "colouring": "consensus"},
                     headers=AUTH).status_code == 200
    deadline = time.monotonic() + 20
    while viewer.updates == drawn:
        assert time.monotonic() < deadline, "the view was not redrawn"
        time.sleep(0.1)
    time.sleep(1.5)
    np.testing.assert_allclose(camera.position, turned, atol=1e-3)

    # a page on another session: the view switches to it and it opens framed
    open_page(rec)
