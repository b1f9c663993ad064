"""`nudge bench server` at smoke size: the JSON shape, and that the measurements are real."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from benchmarks import server as bench


def test_bench_server_smoke(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--seconds", "2", "--readers", "3", "--samples", "40", "--out", str(tmp_path)])
    out = bench.run(args)
    assert out["experiment"] == "server" and set(out) >= {"config", "curves", "figures", "plots", "seconds", "provenance"}
    f = out["figures"]
    assert f["requests"] > 10 and 0 < f["p50_ms"] <= f["p99_ms"] <= f["max_ms"]
    raw = json.loads((tmp_path / "raw.json").read_text())
    assert raw["warmup_steps"] + f["steps"] >= 1  # the session was stepping
    assert f["stream_points"] == 20_000 and f["stream_updates_per_s"] > 0
    assert all(Path(p).exists() for p in out["plots"])
    assert out["provenance"]["seed"] == 0 and out["provenance"]["code_version"]
