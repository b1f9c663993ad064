"""Shared by the browser tests: Debian's Chromium, and the dashboard served on ports of its
own while a test runs."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import uvicorn

from server.app import create_app
from server.settings import Settings

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--enable-unsafe-swiftshader", "--no-sandbox", "--headless=new",
                 "--disable-background-networking"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def live_dashboard(tmp_path: Path) -> Iterator[Callable[..., tuple[Any, str]]]:
    """`start(**settings) -> (app, base URL)`: the app (`Settings(**settings)`, its database
    in the test's folder and its 3-D view on a free port unless given) under uvicorn in a
    thread of its own, answering on a free port once `start` returns; stopped when the test
    ends."""
    running: list[tuple[uvicorn.Server, threading.Thread]] = []

    def start(**settings: Any) -> tuple[Any, str]:
        settings.setdefault("db", tmp_path / "dashboard.db")
        settings.setdefault("viser_port", _free_port())
        app = create_app(Settings(**settings))
        port = _free_port()
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port,
                                               log_level="warning"))
        thread = threading.Thread(target=lambda: asyncio.run(server.serve()), daemon=True)
        thread.start()
        running.append((server, thread))
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline, "the dashboard did not start"
            time.sleep(0.05)
        return app, f"http://127.0.0.1:{port}"

    yield start
    for server, thread in running:
        server.should_exit = True
        thread.join(30)


@pytest.fixture
def browser() -> Iterator[Any]:
    """A headless Chromium (Debian's, with software WebGL), closed when the test ends."""
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), "Debian's chromium is needed: bash .ci/setup test installs it"
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
