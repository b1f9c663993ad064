"""Fixtures for the service tests: an app on a temp SQLite file with the synthetic robot."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

TOKEN = "test-operator-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def make_settings(db: Path, **kw: Any) -> Settings:
    base: dict[str, Any] = {
        "db": db,
        "robot": "synthetic",
        "operator_token": TOKEN,
        "viewer": False,
        "samples": 40,
        "compute": "thread",
        "default_session": False,
    }
    base.update(kw)
    return Settings(**base)


@pytest.fixture()
def auth() -> dict[str, str]:
    return dict(AUTH)


@pytest.fixture()
def make_client(tmp_path: Path) -> Iterator[Callable[..., TestClient]]:
    """make_client(**settings) -> a started TestClient (lifespan run); closed at teardown."""
    opened: list[TestClient] = []

    def make(**kw: Any) -> TestClient:
        db = kw.pop("db", tmp_path / "nudge.sqlite3")
        client = TestClient(create_app(make_settings(db, **kw)), raise_server_exceptions=False)
        client.__enter__()
        opened.append(client)
        return client

    yield make
    for c in reversed(opened):
        c.__exit__(None, None, None)


@pytest.fixture()
def client(make_client: Callable[..., TestClient]) -> TestClient:
    return make_client()


@pytest.fixture()
def session_id(client: TestClient) -> str:
    r = client.post("/api/sessions", json={"kind": "segmentation", "seed": 3}, headers=AUTH)
    assert r.status_code == 201, r.text
    return r.json()["id"]
