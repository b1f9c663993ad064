"""`nudge bench operator` at smoke size: a real `nudge serve` on the pybullet robot, driven over
HTTP (create, proposal, approve, label from the scene, quality, delete), next to `nudge bench
pipeline --policy mi` on the same scene and seed: one path, so the same pushes and the same
quality."""

import argparse
import json
import math

from benchmarks import operator as bench


def test_operator_bench_drives_a_real_server(tmp_path):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--scenes", "1", "--pushes", "3", "--samples", "50",
                              "--out", str(tmp_path)])
    res = bench.run(args)

    assert res["experiment"] == "operator"
    assert set(res) >= {"config", "curves", "figures", "plots", "seconds", "provenance"}
    assert res["config"]["scenes"] == 1 and res["config"]["pushes"] == 3
    f = res["figures"]
    assert f["approvals"] == 3 and f["stuck"] == 0
    assert f["robot_failures"] == 0
    mean = res["curves"]["operator"]["mean"]
    assert len(mean) == 4 and len(res["curves"]["operator"]["se"]) == 4
    assert all(0.0 <= v <= 1.0 for v in mean)
    # the benchmark took the operator's path: same plans, same pushes, same quality
    assert res["curves"]["pipeline"]["mean"] == mean
    assert f["max_abs_difference"] == 0.0
    assert f["final_operator"] == mean[-1]
    for key in ("approve_to_step_s", "step_to_proposal_s"):
        assert f[key]["p50"] > 0 and f[key]["p90"] >= f[key]["p50"]
    for p in res["plots"]:
        assert p.endswith(".png") and (tmp_path / p.rsplit("/", 1)[-1]).stat().st_size > 1000
    assert {p.rsplit("/", 1)[-1] for p in res["plots"]} == {"quality.png", "latency.png"}

    # the raw curve as the server answered it: labelled from the scene, so no nulls
    raw = json.loads((tmp_path / "operator-raw.json").read_text())
    (scene,) = raw["scenes"]
    assert scene["session_seed"] == 0 and scene["steps"] == 3 and scene["stuck"] is None
    fm = scene["fowlkes_mallows"]
    assert len(fm) == 4 and all(v is not None and 0.0 <= v <= 1.0 for v in fm)
    assert not any(math.isnan(v) for v in fm)
    assert len(scene["approve_to_step_s"]) == 3 and all(t > 0 for t in scene["approve_to_step_s"])
    assert len(scene["step_to_proposal_s"]) == 2 and all(t > 0 for t in scene["step_to_proposal_s"])
    # the session's interaction log was exported with the simulator's labels
    log = json.loads((tmp_path / "logs" / "operator_scene_00.json").read_text())
    assert log["format"] == "nudge.interaction-log/1" and len(log["steps"]) == 3
    assert any(v is not None for v in log["ground_truth"])
    assert (tmp_path / "operator.json").exists()
    piped = json.loads((tmp_path / "pipeline" / "logs" / "scene_00.json").read_text())
    assert [st["action"] for st in piped["steps"]] == [st["action"] for st in log["steps"]]
    assert [st["observed"] for st in piped["steps"]] == [st["observed"] for st in log["steps"]]
