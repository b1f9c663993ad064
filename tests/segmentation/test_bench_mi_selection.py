"""`nudge bench mi` and `nudge bench selection` (synthetic world) at smoke size: the DESIGN.md
JSON shape and the figures the README quotes."""

import json

from server.cli import main


def test_mi_bench_smoke(tmp_path, capsys):
    argv = ["bench", "mi", "--seeds", "2", "--reference-samples", "0", "--parts", "20",
            "--repeats", "1", "--workers", "1", "--sweep-db", str(tmp_path / "s.db"),
            "--out", str(tmp_path)]
    code = main(argv)
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and res["experiment"] == "mi"
    assert set(res) >= {"config", "curves", "figures", "plots", "seconds", "provenance"}
    f = res["figures"]
    for est in ("rao-blackwell", "nested"):
        for key in ("bias", "rel_error/mean", "spread", "regret/mean", "se_over_spread"):
            assert f"{est}/S200/{key}" in f
        assert f[f"{est}/seconds_per_ranking"] > 0
        assert 0 <= f[f"{est}/S200/regret/mean"] <= 1
    assert f["exact/min"] < 0.02 < 1.0 < f["exact/max"]
    assert (tmp_path / "mi_vs_exact.png").stat().st_size > 1000
    # 16 exact values and 16 cases x 2 seeds of scores, kept as they finish: the same run
    # again reuses every one and gives the same figures
    assert res["sweep"]["ran"] == 48
    assert main(argv) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["sweep"]["reused"] == 48 and again["sweep"]["ran"] == 0
    assert {k: v for k, v in again["figures"].items() if "seconds" not in k} == {
        k: v for k, v in f.items() if "seconds" not in k}


def test_mi_bench_sweeps_the_sample_count(tmp_path, capsys):
    """--grid samples=...: each point's figures under its own label and setting."""
    code = main(["bench", "mi", "--seeds", "2", "--reference-samples", "0", "--parts", "20",
                 "--repeats", "1", "--workers", "1", "--grid", "samples=60,200",
                 "--sweep-db", str(tmp_path / "s.db"), "--out", str(tmp_path)])
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and [p["label"] for p in res["grid"]] == ["samples=60", "samples=200"]
    f = res["figures"]
    for n in (60, 200):
        assert 0 <= f[f"samples={n}/rao-blackwell/S{n}/regret/mean"] <= 1
    assert main(["bench", "mi", "--grid", "seeds=2,3"]) == 2


def test_mi_bench_bad_input_is_exit_2(capsys):
    assert main(["bench", "mi", "--seeds", "1"]) == 2
    assert capsys.readouterr().err.startswith("nudge: error:")


def test_selection_bench_policies_smoke(tmp_path, capsys):
    argv = ["bench", "selection", "--world", "synthetic", "--trials", "2",
                 "--calibration-scenes", "1", "--random-pushes", "4", "--selected-pushes", "3",
                 "--samples", "60", "--policies", "mi,random,mi-born-before,mi-all-seen",
                 "--workers", "1", "--sweep-db", str(tmp_path / "s.db"), "--out", str(tmp_path)]
    code = main(argv)
    res = json.loads(capsys.readouterr().out)
    assert code == 0
    f = res["figures"]
    for p in ("mi", "mi-born-before", "mi-all-seen"):
        assert len(res["curves"][f"{p}-random"]["mean"]) == 8
        assert f"{p}-random/pushes_11_13_se" in f
        shares = [f[f"{p}/share_on_new"], f[f"{p}/share_on_old_new_parts"],
                  f[f"{p}/share_on_old_parts"]]
        assert abs(sum(shares) - 1) < 1e-6
    assert res["sweep"]["ran"] == 2
    assert f["new_object_parts_found_again_at_move"] is None  # the synthetic world's log says
    # the trials are kept as they finish: the same run again reuses them and agrees
    assert main(argv) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["sweep"]["reused"] == 2 and again["sweep"]["ran"] == 0
    assert again["curves"] == res["curves"]
    assert main(["bench", "selection", "--policies", "mi,bogus"]) == 2
