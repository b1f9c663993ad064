"""The segmentation and visual benchmarks at smoke size: the DESIGN.md JSON shape, a plot,
provenance (their trials through `benchmarks.runner`, stored in the test's own sweep store)."""

import json

from server.cli import main


def test_segmentation_bench_smoke(tmp_path, capsys):
    code = main(["bench", "segmentation", "--scenes", "2", "--pushes", "3", "--samples", "50",
                 "--out", str(tmp_path), "--sweep-db", str(tmp_path / "sweeps.db")])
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


def test_visual_bench_with_the_shape_clue_smoke(tmp_path, capsys):
    code = main(["bench", "visual", "--world", "synthetic", "--clue", "shape",
                 "--train-scenes", "3", "--random-scenes", "1", "--random-pushes", "2",
                 "--mi-trials", "1", "--mi-pushes", "1", "--calibration-scenes", "1",
                 "--samples", "30", "--out", str(tmp_path),
                 "--sweep-db", str(tmp_path / "sweeps.db")])
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and res["config"]["clue"] == "shape"
    f = res["figures"]
    assert f["shape_k0"] > 0 and f["shape_nu0"] > 1 and f["shape_psi_m2"] > 0
    assert len(res["curves"]["random/visual"]["mean"]) == 3


def test_visual_bench_weighs_the_clue_and_averages_posteriors(tmp_path, capsys):
    code = main(["bench", "visual", "--world", "synthetic", "--train-scenes", "3",
                 "--random-scenes", "1", "--random-pushes", "2", "--mi-trials", "1",
                 "--mi-pushes", "1", "--calibration-scenes", "1", "--samples", "30",
                 "--weigh-pushes", "3", "--sampler-runs", "2", "--out", str(tmp_path),
                 "--sweep-db", str(tmp_path / "sweeps.db")])
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and res["config"]["weigh_pushes"] == 3 and res["config"]["sampler_runs"] == 2
    f = res["figures"]
    scores = {float(w): v for w, v in f["weight_pair_log_score"].items()}
    assert len(scores) == 5 and f["clue_weight"] == max(scores, key=lambda w: scores[w])
    assert json.loads((tmp_path / "visual_prior.json").read_text())["weight"] == f["clue_weight"]
    for bad in (["--sampler-runs", "0"], ["--weigh-pushes", "-1"]):
        assert main(["bench", "visual", "--world", "synthetic", *bad]) == 2
    assert "must be >= " in capsys.readouterr().err
