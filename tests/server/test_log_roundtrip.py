"""Property: any valid interaction log imported over REST exports back unchanged."""

from __future__ import annotations

from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

AUTH = {"Authorization": "Bearer test-operator-token"}


@st.composite
def logs(draw: st.DrawFn) -> dict:
    n = draw(st.integers(1, 7))
    t = draw(st.integers(0, 6))
    born = draw(st.lists(st.integers(0, t), min_size=n, max_size=n))
    if min(born) > 0:
        born[draw(st.integers(0, n - 1))] = 0  # someone exists from the start
    steps = []
    for k in range(t):
        alive = [j for j in range(n) if born[j] <= k]
        action = draw(st.sampled_from(alive))
        observed = [draw(st.sampled_from([0, 1, None])) if born[j] <= k else None for j in range(n)]
        steps.append({"action": action, "observed": observed})
    out = {"format": "nudge.interaction-log/1", "n_parts": n, "steps": steps}
    if any(born):
        out["born"] = born
    if draw(st.booleans()):
        coord = st.floats(-1, 1, allow_nan=False, width=32).map(float)
        out["positions"] = [[draw(coord), draw(coord), draw(coord)] for _ in range(n)]
    if draw(st.booleans()):
        out["ground_truth"] = [draw(st.sampled_from([None, 0, 1, 2])) for _ in range(n)]
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(log=logs())
def test_import_export_round_trip(client: TestClient, log: dict) -> None:
    r = client.post("/api/sessions/import", json=log, headers=AUTH)
    assert r.status_code == 201, (log, r.text)
    sid = r.json()["id"]
    try:
        assert r.json()["n_steps"] == len(log["steps"])
        back = client.get(f"/api/sessions/{sid}/log").json()
        for key in ("format", "n_parts", "steps", "born", "positions"):
            assert back.get(key) == log.get(key), key
        gt = log.get("ground_truth")
        if gt is not None and any(v is not None for v in gt):
            assert back["ground_truth"] == gt
        else:
            assert back.get("ground_truth") is None
    finally:
        client.delete(f"/api/sessions/{sid}", headers=AUTH)
