"""The trial runner (`benchmarks.runner`), its store (`benchmarks.sweeps`) and `nudge sweeps`:
the same aggregates on local processes and on Ray and on 1 or 2 workers, a killed sweep that
resumes with only its missing trials, a failing trial reported with its config and seed while
the others finish, stored sweeps listed and shown again, bad grids refused."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks import runner
from benchmarks.sweeps import SweepStore
from server.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _bench(capsys, *argv: str) -> dict:
    assert main(["bench", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def _stored(db: Path) -> int:
    if not db.exists():
        return 0
    try:
        with sqlite3.connect(db, timeout=1) as con:
            return con.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
    except sqlite3.OperationalError:  # not created yet
        return 0


def test_local_and_ray_and_worker_counts_give_identical_aggregates(tmp_path, capsys):
    small = ["segmentation", "--scenes", "2", "--pushes", "2", "--samples", "30",
             "--grid", "objects=3,4"]
    runs = {}
    for name, flags in (("local2", ["--workers", "2"]), ("local1", ["--workers", "1"]),
                        ("ray", ["--executor", "ray", "--workers", "2"])):
        runs[name] = _bench(capsys, *small, *flags, "--out", str(tmp_path / name),
                            "--sweep-db", str(tmp_path / f"{name}.db"))
        assert runs[name]["sweep"]["executor"] == name.rstrip("12")
        assert runs[name]["sweep"]["ran"] == 4 and runs[name]["sweep"]["reused"] == 0
    base = runs["local2"]
    assert set(base["curves"]) == {f"objects={k}/{m}" for k in (3, 4)
                                   for m in ("gibbs", "pairwise", "rigid")}
    # the points differ, so the equality below compares real results
    assert base["curves"]["objects=3/pairwise"] != base["curves"]["objects=4/pairwise"]
    for name in ("local1", "ray"):
        assert runs[name]["curves"] == base["curves"], name
        assert runs[name]["figures"] == base["figures"], name
    assert [p["point"] for p in base["grid"]] == [{"objects": 3}, {"objects": 4}]
    assert {Path(p).name for p in base["plots"]} == {"quality.png", "grid_objects.png"}
    assert (tmp_path / "local2" / "grid_objects.png").stat().st_size > 1000


def test_a_killed_sweep_resumes_with_only_the_missing_trials(tmp_path, capsys):
    db = tmp_path / "sweeps.db"
    argv = ["bench", "segmentation", "--scenes", "10", "--pushes", "8", "--samples", "300",
            "--workers", "1", "--out", str(tmp_path / "out"), "--sweep-db", str(db)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from server.cli import main; "
                             "sys.exit(main(sys.argv[1:]))", *argv], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while _stored(db) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep ended before it could be stopped"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker
        proc.wait(timeout=30)
    kept = _stored(db)
    assert 2 <= kept < 10
    assert main(argv) == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["sweep"]["reused"] == kept and resumed["sweep"]["ran"] == 10 - kept
    assert _stored(db) == 10
    # the same as one uninterrupted run
    whole = _bench(capsys, *argv[1:-2], "--sweep-db", str(tmp_path / "whole.db"))
    assert whole["curves"] == resumed["curves"] and whole["figures"] == resumed["figures"]
    assert whole["sweep"]["ran"] == 10


def test_a_failing_trial_is_reported_and_the_rest_finish(tmp_path, monkeypatch, capsys):
    (tmp_path / "flaky_trial.py").write_text(
        "def trial(config, seed):\n"
        "    if seed == 1:\n"
        "        raise RuntimeError('no scene for this seed')\n"
        "    return {'seed': seed, 'k': config['k']}\n")
    monkeypatch.syspath_prepend(str(tmp_path))  # the spawned workers get the parent's path
    trials = [runner.Trial("flaky", {"k": 7}, s) for s in range(4)]
    store = SweepStore(tmp_path / "s.db")
    try:
        rep = runner.run_trials(trials, "flaky_trial:trial", store=store, workers=2)
        assert [o.ok for o in rep.outcomes] == [True, False, True, True]
        assert [o.rows for o in rep.outcomes if o.ok] == [{"seed": s, "k": 7} for s in (0, 2, 3)]
        (failed,) = rep.failed
        assert failed["config"] == {"k": 7} and failed["seed"] == 1
        assert failed["error"].startswith("RuntimeError: no scene for this seed")
        err = capsys.readouterr().err
        assert 'trial failed: flaky config={"k":7} seed=1: RuntimeError' in err
        assert store.count_trials("flaky") == 3  # the failure is not stored: a rerun tries it
        again = runner.run_trials(trials, "flaky_trial:trial", store=store, workers=1)
        assert (again.ran, again.reused, len(again.failed)) == (1, 3, 1)
    finally:
        store.close()


def test_sweeps_lists_and_shows_what_was_stored(tmp_path, capsys):
    db = tmp_path / "s.db"
    res = _bench(capsys, "segmentation", "--scenes", "2", "--pushes", "1", "--samples", "20",
                 "--workers", "1", "--out", str(tmp_path / "a"), "--sweep-db", str(db))
    grid = _bench(capsys, "segmentation", "--scenes", "1", "--pushes", "1", "--samples", "20",
                  "--grid", "samples=20,40", "--workers", "1", "--out", str(tmp_path / "b"),
                  "--sweep-db", str(db))
    assert grid["sweep"]["reused"] == 1 and grid["sweep"]["ran"] == 1  # samples=20, scene 0
    assert main(["sweeps", "--sweep-db", str(db)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split("\t")[:4] == ["id", "experiment", "done/trials", "status"]
    rows = [line.split("\t") for line in lines[1:]]
    assert [r[:4] for r in rows] == [
        [str(res["sweep"]["id"]), "segmentation", "2/2", "complete"],
        [str(grid["sweep"]["id"]), "segmentation", "2/2", "complete"]]
    assert rows[0][5] == rows[1][5] == res["sweep"]["code"]
    assert rows[0][6] == "-" and rows[1][6] == "samples=20,40"
    assert main(["sweeps", "show", str(grid["sweep"]["id"]), "--sweep-db", str(db)]) == 0
    assert json.loads(capsys.readouterr().out) == grid
    for bad in (["sweeps", "show", "99", "--sweep-db", str(db)],
                ["sweeps", "show", "--sweep-db", str(db)],
                ["sweeps", "--sweep-db", str(tmp_path / "none.db")]):
        assert main(bad) == 2
        err = capsys.readouterr().err
        assert err.startswith("nudge: error:") and err.count("\n") == 1
    assert not (tmp_path / "none.db").exists()


@pytest.mark.parametrize("flags", [["--grid", "objects"], ["--grid", "nope=1,2"],
                                   ["--grid", "objects=3,x"], ["--grid", "objects="],
                                   ["--grid", "objects=3", "objects=4"],
                                   ["--grid", "objects=3,3"], ["--grid", "samples=0"],
                                   ["--workers", "0"], ["--executor", "dask"],
                                   ["--address", "127.0.0.1:1"],
                                   ["--executor", "ray", "--address", "127.0.0.1:1"],
                                   ["--executor", "ray", "--address", "nowhere"]])
def test_a_bad_grid_is_exit_2_with_one_line_and_runs_nothing(tmp_path, capsys, flags):
    db = tmp_path / "s.db"
    code = main(["bench", "segmentation", "--scenes", "1", *flags,
                 "--out", str(tmp_path / "out"), "--sweep-db", str(db)])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("nudge: error:") and err.count("\n") == 1
    assert not db.exists() and not (tmp_path / "out").exists()


def test_grid_points_cover_the_product_in_order():
    grid = runner.parse_grid(["radius=0.04,0.06", "move_rotation=0,10"],
                             {"radius": float, "move_rotation": float})
    assert runner.grid_points(grid) == [
        {"radius": 0.04, "move_rotation": 0.0}, {"radius": 0.04, "move_rotation": 10.0},
        {"radius": 0.06, "move_rotation": 0.0}, {"radius": 0.06, "move_rotation": 10.0}]
    assert runner.grid_points([]) == [{}]
    assert runner.point_label({"radius": 0.04, "policy": "mi"}) == 'radius=0.04,policy="mi"'


def test_pipeline_stops_below_the_gain_threshold(tmp_path, capsys):
    """A threshold no gain reaches stops every scene before its first push: all pushes are
    saved and the quality at the stop is the one before any push."""
    res = _bench(capsys, "pipeline", "--scenes", "1", "--pushes", "2", "--samples", "30",
                 "--policy", "mi", "--stop-below", "1e9", "--workers", "1",
                 "--out", str(tmp_path / "out"), "--sweep-db", str(tmp_path / "s.db"))
    f = res["figures"]
    assert f["stop_scenes_stopped"] == 1 and f["stop_pushes_saved_mean"] == 2.0
    assert f["stop_pushes_saved_share"] == 1.0 and f["stop_pushes_done_mean"] == 0.0
    gibbs = res["curves"]["gibbs"]["mean"]
    assert len(gibbs) == 3 and gibbs[1:] == gibbs[:1] * 2 and f["stop_quality_gibbs"] == gibbs[0]
    assert main(["bench", "pipeline", "--stop-below", "-1", "--out", str(tmp_path / "x")]) == 2
    assert "--stop-below" in capsys.readouterr().err


def test_the_store_keeps_trials_per_code(tmp_path):
    """What other code computed is never reused; the same code finds its trials again."""
    old = SweepStore(tmp_path / "s.db", code="aaaa")
    old.put("e", {"x": 1}, 3, {"v": 1}, 0.5, "w", "v1")
    old.close()
    new = SweepStore(tmp_path / "s.db", code="bbbb")
    assert new.finished("e", {"x": 1}, 3) is None and new.count_trials("e") == 0
    new.close()
    again = SweepStore(tmp_path / "s.db", code="aaaa")
    assert again.finished("e", {"x": 1}, 3)["rows"] == {"v": 1}
    assert again.finished("e", {"x": 2}, 3) is None and again.finished("e", {"x": 1}, 4) is None
    again.close()
