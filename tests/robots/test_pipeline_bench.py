"""A smoke-size run of `nudge bench pipeline`: the DESIGN.md JSON shape, plots and logs."""

from __future__ import annotations

import json

from core.segmentation.interaction_log import InteractionLog
from server.cli import main


def test_pipeline_bench_smoke(tmp_path, capsys) -> None:
    out = tmp_path / "pipe"
    rc = main(["bench", "pipeline", "--scenes", "1", "--pushes", "2", "--samples", "50",
               "--out", str(out)])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["experiment"] == "pipeline"
    assert set(summary) >= {"config", "curves", "figures", "plots", "seconds"}
    for m in ("gibbs", "pairwise", "rigid", "oracle"):
        assert len(summary["curves"][m]["mean"]) == 3
        assert all(0.0 <= v <= 1.0 for v in summary["curves"][m]["mean"])
    assert summary["curves"]["pairwise"]["mean"][0] == 0.0  # no data: all apart
    f = summary["figures"]
    assert f["seconds_per_push"] > 0 and 0 <= f["false_movement"] <= 1
    for p in summary["plots"]:
        assert (tmp_path / "pipe" / p.split("/")[-1]).stat().st_size > 1000
    log = InteractionLog.load(out / "logs" / "scene_00.json")
    assert log.n_steps == 2 and log.ground_truth is not None
    assert log.provenance["settings"]["part_radius"] == 0.06
    assert main(["bench", "pipeline", "--scenes", "0"]) == 2
    # tracker overrides: recorded in the config; a bad one is refused before anything runs
    assert summary["config"]["tracker"]["segment_fit"] is True
    for bad in ("nope=1", "model_steps=two", "refind=maybe", "model_steps=0"):
        assert main(["bench", "pipeline", "--tracker", bad, "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
