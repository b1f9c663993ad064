"""Schemathesis against the in-process app: whatever the schema allows (and much it does not),
the answer is never a 5xx. Bounded: a dozen examples per operation, a few hundred in all."""

from __future__ import annotations

import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings

from server.app import create_app
from server.settings import Settings

TOKEN = "fuzz-operator-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}

_DB = Path(tempfile.mkdtemp(prefix="nudge-fuzz-")) / "fuzz.sqlite3"
app = create_app(
    Settings(db=_DB, robot="synthetic", operator_token=TOKEN, viewer=False, samples=20, compute="thread", max_live_sessions=1000)
)
schema = schemathesis.openapi.from_asgi("/openapi.json", app)
_known: dict[str, str] = {}


def _session_id() -> str:
    """A live session, so that half the cases get past the 404 of a random id."""
    sid = _known.get("id")
    if sid is not None:
        r = schema["/api/sessions/{session_id}"]["GET"].Case(path_parameters={"session_id": sid}).call()
        if r.status_code == 200:
            return sid
    r = schema["/api/sessions"]["POST"].Case(body={"seed": 1}, media_type="application/json").call(headers=AUTH)
    if r.status_code == 201:
        _known["id"] = r.json()["id"]
    return _known.get("id", "0")


@schema.parametrize()
@settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    database=None,
)
def test_no_server_errors(case: schemathesis.Case) -> None:
    if "session_id" in (case.path_parameters or {}) and hash(repr(case.body)) % 2 == 0:
        case.path_parameters["session_id"] = _session_id()
    response = case.call(headers=AUTH)
    assert response.status_code < 500, (case.method, case.formatted_path, case.body, response.text)
    # and without the token: refused, never a 5xx
    bare = case.call()
    assert bare.status_code < 500, (case.method, case.formatted_path, bare.text)
