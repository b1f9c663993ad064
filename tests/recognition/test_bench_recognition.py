"""A smoke-size `nudge bench recognition`: the DESIGN.md JSON shape, plots, bad flags."""

from __future__ import annotations

import json
from pathlib import Path

from server.cli import main


def test_bench_recognition_smoke(tmp_path, capsys) -> None:
    out = tmp_path / "out"
    code = main(["bench", "recognition", "--objects", "cups", "--trials", "1", "--iterations", "2",
                 "--methods", "planned,random", "--max-frames", "12", "--seed", "1", "--timing-reps", "10",
                 "--calibration", "cell", "--calibration-views", "3",
                 "--out", str(out), "--cache", str(tmp_path / "cache")])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["experiment"] == "recognition"
    assert {"config", "curves", "figures", "plots", "seconds", "provenance"} <= set(summary)
    for key in ("planned/accuracy", "planned/entropy", "random/accuracy", "random/entropy",
                "knn/accuracy", "knn1/accuracy", "knn5/entropy"):
        c = summary["curves"][key]
        assert len(c["mean"]) == 3 and len(c["se"]) == 3
        assert all(0.0 <= v <= 1.0 for v in c["mean"]) or key.endswith("entropy")
    f = summary["figures"]
    assert 0.0 <= f["knn/single_view_accuracy"] <= 1.0
    assert f["filter_step_ms_12x75"] > 0 and f["planning_pass_ms_variance"] > 0
    assert f["filter_step_reps"] == 10 and f["planning_pass_reps_variance"] == 1
    assert f["calibration"]["views"] == 18 and f["calibration"]["scale_median"] >= 1.0
    for m in ("planned", "random"):
        assert 0.0 <= f[f"{m}/stopped_share"] <= 1.0 and 0.0 <= f[f"{m}/calibration_error_final"] <= 1.0
        assert sum(b["runs"] for b in f[f"{m}/reliability_final"]) == 6
    assert set(f["keyframes_per_object"]) == {"cup-plain", "cup-red-side", "cup-blue-low",
                                               "cup-yellow-rim", "cup-green-bottom", "cup-magenta-inner"}
    assert summary["provenance"]["seed"] == 1
    assert all(Path(p).exists() for p in summary["plots"]) and len(summary["plots"]) == 4
    raw = json.loads((out / "results.json").read_text())
    assert len(raw["trials"]["planned"]) == 6
    # Every run starts from the same wrist joints: random's runs do not depend on which
    # methods ran before them (the controller's solution depends on where the wrist is).
    alone = tmp_path / "alone"
    assert main(["bench", "recognition", "--objects", "cups", "--trials", "1", "--iterations", "2",
                 "--methods", "random", "--max-frames", "12", "--seed", "1", "--timing-reps", "1",
                 "--calibration", "cell", "--calibration-views", "3",
                 "--out", str(alone), "--cache", str(tmp_path / "cache")]) == 0
    capsys.readouterr()
    solo = json.loads((alone / "results.json").read_text())["trials"]["random"]
    assert [r["viewpoints"] for r in solo] == [r["viewpoints"] for r in raw["trials"]["random"]]
    assert [r["p_true"] for r in solo] == [r["p_true"] for r in raw["trials"]["random"]]


def test_bench_recognition_bad_flags(tmp_path, capsys) -> None:
    assert main(["bench", "recognition", "--methods", "greedy", "--out", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main(["bench", "recognition", "--trials", "0", "--out", str(tmp_path)]) == 2
    assert main(["bench", "recognition", "--objects", "spheres"]) == 2
