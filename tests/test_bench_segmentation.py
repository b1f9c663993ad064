"""The segmentation benchmark at smoke size: the DESIGN.md JSON shape, a plot, provenance."""

import json

from server.cli import main


def test_segmentation_bench_smoke(tmp_path, capsys):
    code = main(["bench", "segmentation", "--scenes", "2", "--pushes", "3", "--samples", "50",
                 "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    res = json.loads(out)
    assert res["experiment"] == "segmentation"
    assert set(res) >= {"config", "curves", "figures", "plots", "seconds", "provenance"}
    for m in ("gibbs", "pairwise", "rigid"):
        assert len(res["curves"][m]["mean"]) == 4 and len(res["curves"][m]["se"]) == 4
        assert all(0 <= x <= 1 for x in res["curves"][m]["mean"])
    assert (tmp_path / "quality.png").stat().st_size > 1000
    assert res["provenance"]["seed"] == 0 and res["provenance"]["code_version"]


def test_bench_bad_flag_is_exit_2(tmp_path, capsys):
    assert main(["bench", "segmentation", "--scenes", "x"]) == 2
    assert capsys.readouterr().err.startswith("nudge: error:")
