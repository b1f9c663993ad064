"""`nudge bench selection|visual --scene-file`: tiny runs on the pybullet world from scene
files, the split between tuning and reported scenes, and one-line refusals of bad input."""

from __future__ import annotations

import hashlib
import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from benchmarks import scene_files
from benchmarks.worlds import SimWorld
from robots.scene_file import load_scene_file
from server.cli import main

FAR = Path(__file__).resolve().parent.parent / "benchmarks" / "scenes" / "far-report"
TEXTURED = FAR.parent / "textured-report"


def _write(path: Path, doc: dict) -> Path:
    path.write_text(json.dumps({"format": "nudge.scene/1", "name": path.stem, **doc}))
    return path


def _cluster(centre: list[float], names: list[str], seed: int = 3) -> dict:
    return {"centre": centre, "touching": True, "seed": seed,
            "objects": [{"catalogue": n} for n in names]}


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err
    return err


def test_far_report_files_load_and_their_operator_moves_bring_the_far_objects_in() -> None:
    files = scene_files.expand([FAR])
    assert len(files) >= 2
    for f in files:
        spec = load_scene_file(f)
        assert len(spec.objects) == 5 and len(spec.operator_moves) == 2
    path = files[0]
    moved = scene_files.moved_objects(path)
    world = SimWorld(str(path), seed=1)
    try:
        def candidate_objects() -> set[int]:
            gt = world.log().ground_truth
            return {gt[p] for p in world.candidates() if gt[p] is not None}

        assert not candidate_objects() & set(moved)  # out of reach before the move
        steps = world.log().n_steps
        world.operator_move()
        assert world.log().n_steps == steps  # not a push: no step is logged
        # every move of the file applied (one rescan each)
        assert world.episode.robot.save_state()["operator_moves_done"] == len(moved) == 2
        assert set(moved) <= candidate_objects()  # every moved object within reach now
    finally:
        world.close()


def test_selection_on_a_scene_file_names_the_file_and_its_new_objects(tmp_path, capsys) -> None:
    trial_file, cal_file = FAR / "far-report-1.json", FAR / "far-report-2.json"
    out = tmp_path / "sel"
    rc = main(["bench", "selection", "--scene-file", str(trial_file),
               "--calibration-scene-file", str(cal_file), "--random-pushes", "2",
               "--selected-pushes", "1", "--samples", "50", "--workers", "1",
               "--sweep-db", str(tmp_path / "s.db"), "--out", str(out)])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    cfg = res["config"]
    moved = sorted({m.index for m in load_scene_file(trial_file).operator_moves})
    assert cfg["trials"] == 1 and cfg["scene"] == "scene files"
    assert cfg["scene_files"] == [{"file": trial_file.name,
                                   "sha1": hashlib.sha1(trial_file.read_bytes()).hexdigest()[:12],
                                   "new_objects": moved}]
    assert moved != [3, 4]  # the file's own objects, not the built-in layout's
    assert cfg["trial_scene_files"] == [trial_file.name]
    assert [d["file"] for d in cfg["calibration_scene_files"]] == [cal_file.name]
    assert cfg["calibration_scenes"] == 1
    for p in ("mi", "random"):
        assert len(res["curves"][p]["mean"]) == 2 + 1 + 1
        assert 0.0 <= res["figures"][f"{p}/share_on_new"] <= 1.0
    assert res["sweep"]["trials"] == 1 and res["sweep"]["ran"] == 1
    # the new objects' parts at the move: a share of those seen before it, found again
    assert 0.0 <= res["figures"]["new_object_parts_found_again_at_move"] <= 1.0
    assert res["figures"]["new_object_parts_born_at_move"] >= 0


def test_selection_refuses_a_file_without_operator_moves_and_overlaps(tmp_path, capsys) -> None:
    no_moves = TEXTURED / "textured-report-1.json"
    assert not load_scene_file(no_moves).operator_moves
    out = tmp_path / "x"
    assert main(["bench", "selection", "--scene-file", str(no_moves), "--out", str(out)]) == 2
    assert "operator_moves" in _one_line_error(capsys)
    # the same file, or a copy of it, among the calibration scenes
    copy = shutil.copy(FAR / "far-report-1.json", tmp_path / "copy.json")
    for cal in (str(FAR), copy):
        assert main(["bench", "selection", "--scene-file", str(FAR / "far-report-1.json"),
                     "--calibration-scene-file", str(cal), "--out", str(out)]) == 2
        assert "--calibration-scene-file" in _one_line_error(capsys)
    # fewer trials than files; scene files in the synthetic world
    assert main(["bench", "selection", "--scene-file", str(FAR), "--trials", "1",
                 "--out", str(out)]) == 2
    assert "--trials" in _one_line_error(capsys)
    assert main(["bench", "selection", "--world", "synthetic", "--scene-file",
                 str(FAR / "far-report-1.json"), "--out", str(out)]) == 2
    assert "--world sim" in _one_line_error(capsys)
    assert not out.exists()


def test_trials_go_round_the_files() -> None:
    a, b = Path("a.json"), Path("b.json")
    assert scene_files.cycle([a, b], None, "--scene-file", "--trials") == [a, b]
    assert scene_files.cycle([a, b], 5, "--scene-file", "--trials") == [a, b, a, b, a]
    assert scene_files.cycle([], 4, "--scene-file", "--trials") == []
    with pytest.raises(ValueError, match="--trials 1 is fewer than the 2 files"):
        scene_files.cycle([a, b], 1, "--scene-file", "--trials")


def test_visual_on_a_scene_file_trains_apart_and_hashes_the_file(tmp_path, capsys) -> None:
    # one object standing apart (object 0) and a cluster of two; training on another file
    report = _write(tmp_path / "apart.json", {
        "objects": [{"catalogue": "sponge", "x": 0.56, "y": -0.2, "yaw": 0.3}],
        "cluster": _cluster([0.56, 0.05], ["tea_tin", "butter_tub"])})
    train = _write(tmp_path / "train.json",
                   {"cluster": _cluster([0.58, 0.0], ["mug", "book", "soup_can"], seed=5)})
    out, db = tmp_path / "vis", tmp_path / "sweeps.db"
    rc = main(["bench", "visual", "--scene-file", str(report), "--train-scene-file", str(train),
               "--random-pushes", "1", "--mi-pushes", "1", "--samples", "30",
               "--out", str(out), "--sweep-db", str(db)])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    cfg = res["config"]
    sha = hashlib.sha1(report.read_bytes()).hexdigest()[:12]
    assert cfg["scene_files"] == [{"file": "apart.json", "sha1": sha, "isolated_objects": [0]}]
    assert [d["file"] for d in cfg["train_scene_files"]] == ["train.json"]
    assert cfg["random_scenes"] == 1 and cfg["mi_trials"] == 1 and cfg["train_scenes"] == 1
    for key in ("random/blind", "random/visual", "mi/blind", "mi/visual"):
        assert len(res["curves"][key]["mean"]) == 2
        assert all(0.0 <= v <= 1.0 for v in res["curves"][key]["mean"])
    assert res["figures"]["sigma_m2"] > 0
    with sqlite3.connect(db) as con:
        configs = [json.loads(c) for (c,) in
                   con.execute("SELECT config FROM trials WHERE experiment='visual'")]
    assert sorted(c["part"] for c in configs) == ["mi", "random"]
    assert all(c["scene"] == str(report.resolve()) and c["scene_sha1"] == sha for c in configs)
    assert [c["isolated"] for c in configs if c["part"] == "mi"] == [[0]]
    iso = np.asarray(res["curves"]["mi/visual/on_isolated"]["mean"])
    assert iso.shape == (1,) and 0.0 <= iso[0] <= 1.0


def test_visual_refuses_overlap_and_the_synthetic_world(tmp_path, capsys) -> None:
    f = str(FAR / "far-report-1.json")
    out = tmp_path / "x"
    assert main(["bench", "visual", "--scene-file", f, "--train-scene-file", str(FAR),
                 "--out", str(out), "--sweep-db", str(tmp_path / "s.db")]) == 2
    assert "--train-scene-file" in _one_line_error(capsys)
    assert main(["bench", "visual", "--world", "synthetic", "--scene-file", f,
                 "--out", str(out), "--sweep-db", str(tmp_path / "s.db")]) == 2
    assert "--world sim" in _one_line_error(capsys)
    assert main(["bench", "visual", "--scene-file", str(FAR), "--mi-trials", "2",
                 "--out", str(out), "--sweep-db", str(tmp_path / "s.db")]) == 2
    assert "--mi-trials" in _one_line_error(capsys)
    assert not out.exists()
