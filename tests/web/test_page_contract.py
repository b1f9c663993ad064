"""The page's code against the API it is written for: every REST path and method that
web/app.js calls is one the OpenAPI schema has (no browser needed)."""

from __future__ import annotations

import re
from pathlib import Path

from server.app import create_app
from server.settings import Settings

APP_JS = Path(__file__).resolve().parents[2] / "web" / "app.js"


def test_page_calls_only_documented_operations(tmp_path: Path) -> None:
    schema = create_app(Settings(db=tmp_path / "x.db", operator_token="contract-token", viewer=False)).openapi()
    documented = {
        (method.upper(), re.sub(r"\{[^}]+\}", "{}", path))
        for path, ops in schema["paths"].items()
        for method in ops
    }
    src = APP_JS.read_text()
    calls = re.findall(r'api\("(GET|POST|PUT|DELETE)",\s*[`"]([^`"]+)[`"]', src)
    assert len(calls) >= 15
    for method, path in calls:
        normalised = re.sub(r"\$\{[^}]+\}", "{}", path)
        assert (method, normalised) in documented, (method, path)
    # the live updates: the events WebSocket the page opens exists
    assert "/api/sessions/${sessionId}/events" in src
