"""`nudge bench pipeline --prior FILE`: the gibbs column samples with the spatial clue, as a
session made with that prior does, on the real pybullet episode; a bad prior file is refused
before anything runs."""

from __future__ import annotations

import json

from core.segmentation import belief as beliefs
from core.segmentation.gibbs import VisualPrior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.visual import load_prior, save_prior
from server.cli import main


def test_pipeline_scores_gibbs_with_the_clue(tmp_path, capsys):
    prior_file = tmp_path / "prior.json"
    save_prior(VisualPrior(sigma=1.9e-3, v=6.4e-3), prior_file)
    out = tmp_path / "out"
    assert main(["bench", "pipeline", "--scenes", "1", "--pushes", "1", "--samples", "40",
                 "--policy", "mi", "--prior", str(prior_file), "--workers", "1",
                 "--out", str(out), "--sweep-db", str(tmp_path / "s.db")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["config"]["visual_prior"]["sigma"] == 1.9e-3
    log = InteractionLog.load(out / "logs" / "scene_00.json")
    labels = {i: v for i, v in enumerate(log.ground_truth) if v is not None}
    seed = 0  # scene 0 of seed 0
    for t, reported in enumerate(res["curves"]["gibbs"]["mean"]):
        with_clue, _ = beliefs.prefix_coassignment(log, seed, 40, t, visual=load_prior(prior_file))
        blind, _ = beliefs.prefix_coassignment(log, seed, 40, t)
        assert reported == round(beliefs.fowlkes_mallows_at(with_clue, labels, log.born_by(t)), 4)
        if t == 0:  # before any push only the clue can group parts
            assert beliefs.fowlkes_mallows_at(blind, labels, log.born_by(0)) != reported


def test_a_bad_prior_file_is_refused(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "nudge.visual-prior/1", "sigma": -1, "v": 1}))
    out = tmp_path / "out"
    assert main(["bench", "pipeline", "--prior", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.json" in err[0] and "sigma" in err[0]
    assert not out.exists()
    assert main(["bench", "pipeline", "--prior", str(tmp_path / "missing.json"),
                 "--out", str(out)]) == 2
    assert "missing.json" in capsys.readouterr().err
