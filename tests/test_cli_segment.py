"""`nudge segment` in-process: the DESIGN.md output, baselines' rules, errors as exit status 2."""

import json

import numpy as np
import pytest

from server.cli import main

LOG = {
    "format": "nudge.interaction-log/1", "n_parts": 4,
    "positions": [[0.1, 0.0, 0.02], [0.12, 0.01, 0.02], [0.4, 0.1, 0.03], [0.42, 0.1, 0.03]],
    "steps": [{"action": 0, "observed": [1, 1, 0, None]},
              {"action": 2, "observed": [0, 0, 1, 1]},
              {"action": 1, "observed": [1, 1, 0, 0]}],
    "ground_truth": [0, 0, 1, 1],
}


def run(tmp_path, capsys, log, *flags):
    p = tmp_path / "log.json"
    p.write_text(log if isinstance(log, str) else json.dumps(log))
    code = main(["segment", str(p), *flags])
    out, err = capsys.readouterr()
    return code, out, err


def test_gibbs_output_shape_and_values(tmp_path, capsys):
    code, out, err = run(tmp_path, capsys, LOG, "--samples", "400", "--seed", "1")
    assert code == 0, err
    res = json.loads(out)
    assert set(res) == {"coassignment", "consensus", "mutual_information", "fowlkes_mallows"}
    co = np.array(res["coassignment"])
    assert co.shape == (4, 4) and np.allclose(co, co.T) and np.allclose(np.diag(co), 1)
    assert co[0, 1] > 0.5 and co[2, 3] > 0.5 and co[0, 2] < 0.5
    assert res["consensus"] == [0, 0, 1, 1]
    assert res["fowlkes_mallows"] == 1.0
    assert len(res["mutual_information"]) == 4
    assert all(x >= -0.05 for x in res["mutual_information"])


def test_same_seed_same_output(tmp_path, capsys):
    a = run(tmp_path, capsys, LOG, "--seed", "3")[1]
    b = run(tmp_path, capsys, LOG, "--seed", "3")[1]
    assert a == b


@pytest.mark.parametrize("method", ["pairwise", "rigid"])
def test_baselines(tmp_path, capsys, method):
    code, out, _ = run(tmp_path, capsys, LOG, "--method", method, "--samples", "7")
    assert code == 0
    res = json.loads(out)
    co = np.array(res["coassignment"])
    assert set(np.unique(co)) <= {0.0, 1.0}
    assert res["mutual_information"] is None
    assert res["consensus"] == [0, 0, 1, 1]


def test_without_ground_truth_quality_is_null(tmp_path, capsys):
    log = dict(LOG)
    del log["ground_truth"]
    res = json.loads(run(tmp_path, capsys, log, "--samples", "50")[1])
    assert res["fowlkes_mallows"] is None


def test_visual_with_builtin_and_saved_prior(tmp_path, capsys):
    code, out, err = run(tmp_path, capsys, LOG, "--visual", "--samples", "200")
    assert code == 0, err
    prior = tmp_path / "prior.json"
    prior.write_text(json.dumps({"format": "nudge.visual-prior/1", "sigma": 1e-3, "v": 0.04}))
    code, out, err = run(tmp_path, capsys, LOG, "--visual", "--prior", str(prior))
    assert code == 0, err
    assert json.loads(out)["consensus"] == [0, 0, 1, 1]


def test_visual_with_the_shape_clue(tmp_path, capsys):
    from core.segmentation.gibbs import ShapePrior
    from core.segmentation.visual import load_prior, save_prior

    code, out, err = run(tmp_path, capsys, LOG, "--visual", "--clue", "shape", "--samples", "200")
    assert code == 0, err
    prior = tmp_path / "shape.json"
    save_prior(ShapePrior(k0=0.2, nu0=4.0, psi=2e-4), prior)
    assert load_prior(prior) == ShapePrior(k0=0.2, nu0=4.0, psi=2e-4)
    code, out, err = run(tmp_path, capsys, LOG, "--visual", "--prior", str(prior))
    assert code == 0, err
    assert json.loads(out)["consensus"] == [0, 0, 1, 1]
    # a shape prior file with --clue compact is a contradiction
    code, out, err = run(tmp_path, capsys, LOG, "--visual", "--prior", str(prior), "--clue",
                         "compact")
    assert code == 2 and "shape clue" in err and out == ""


@pytest.mark.parametrize("log, flags, words", [
    ("{not json", [], "not valid JSON"),
    ({**LOG, "format": "other"}, [], "unknown log format"),
    ({**LOG, "n_parts": 5}, [], "list of 5 values"),
    ({**LOG, "steps": [{"action": 9, "observed": [1, 1, 0, 0]}]}, [], "action 9"),
    (LOG, ["--method", "pairwise", "--visual"], "--visual"),
    (LOG, ["--clue", "shape"], "--clue"),
    (LOG, ["--samples", "0"], "--samples"),
    (LOG, ["--method", "nope"], "invalid choice"),
    ({k: v for k, v in LOG.items() if k != "positions"}, ["--visual"], "positions"),
])
def test_errors_are_one_line_and_exit_2(tmp_path, capsys, log, flags, words):
    code, out, err = run(tmp_path, capsys, log, *flags)
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("nudge: error:") and words in err


def test_missing_file_is_exit_2(tmp_path, capsys):
    assert main(["segment", str(tmp_path / "nope.json")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_library_subcommand_reports_errors_as_one_line(tmp_path, capsys):
    assert main(["library", "list", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("nudge library: error:") and "not a recognition library" in err[-1]


def test_gains_follow_the_dashboards_ranking(tmp_path, capsys):
    """`nudge segment` reports the gains of `policy.rank_pushes` (the expected-observable rule
    the dashboard applies): a part lost at the last step is not counted on to report the next
    push's outcome, so its gains differ from plain mutual information."""
    from core.segmentation.gibbs import GibbsConfig, sample_posterior
    from core.segmentation.interaction_log import InteractionLog
    from core.segmentation.mutual_information import mutual_information
    from core.segmentation.policy import rank_pushes

    obj = {"format": "nudge.interaction-log/1", "n_parts": 4,
           "steps": [{"action": 0, "observed": [1, 1, 0, 0]},
                     {"action": 2, "observed": [0, 0, 1, None]}]}
    path = tmp_path / "lost.json"
    path.write_text(json.dumps(obj))
    assert main(["segment", str(path), "--samples", "300", "--seed", "3"]) == 0
    got = json.loads(capsys.readouterr().out)["mutual_information"]
    log = InteractionLog.from_json(obj)
    rng = np.random.default_rng(3)
    post = sample_posterior(log, GibbsConfig(n_samples=300), rng)
    state = rng.bit_generator.state
    ranked = {r.part: r.gain for r in rank_pushes(post, log, np.arange(4), rng)}
    assert got == pytest.approx([round(ranked[i], 6) for i in range(4)], abs=1e-6)
    rng.bit_generator.state = state
    plain = mutual_information(post, np.arange(4), rng)
    assert not np.allclose(plain, [ranked[i] for i in range(4)], atol=1e-3)
