"""Scene files (nudge.scene/1): the user's own models on the table, checked when given."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robots.episodes.segmentation import SimEpisode
from robots.scene import footprint_points
from robots.scene_file import SceneFileError, load_scene_file, parse_scene

NUDGE = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]

#: two boxes on a hinge: one object with two links
TWO_LINKS = """<?xml version="1.0"?>
<robot name="hinged">
  <link name="a">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><box size="0.08 0.06 0.05"/></geometry></visual>
    <collision><geometry><box size="0.08 0.06 0.05"/></geometry></collision>
  </link>
  <link name="b">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><box size="0.08 0.06 0.05"/></geometry></visual>
    <collision><geometry><box size="0.08 0.06 0.05"/></geometry></collision>
  </link>
  <joint name="hinge" type="revolute">
    <parent link="a"/><child link="b"/><origin xyz="0.09 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="0.5" effort="1" velocity="1"/>
  </joint>
</robot>
"""


def _write(folder: Path, doc: dict, name: str = "scene.json") -> Path:
    path = folder / name
    path.write_text(json.dumps(doc))
    return path


def test_a_scene_of_pybullet_data_models_loads_is_pushed_and_labelled_per_body(tmp_path: Path) -> None:
    (tmp_path / "hinged.urdf").write_text(TWO_LINKS)
    scene = _write(tmp_path, {
        "format": "nudge.scene/1", "name": "my-table",
        "objects": [
            {"catalogue": "mug", "x": 0.50, "y": 0.10, "yaw": 0.4},
            {"urdf": "duck_vhacd.urdf", "x": 0.58, "y": -0.05, "yaw": 1.1, "scale": 1.2},
            {"urdf": "jenga/jenga.urdf", "x": 0.64, "y": 0.12, "yaw": 0.3, "texture": "none"},
            {"urdf": "hinged.urdf", "x": 0.48, "y": -0.16, "yaw": 0.0},
        ]})
    spec = load_scene_file(scene)
    assert [p.model is None for p in spec.objects] == [True, False, False, False]
    ep = SimEpisode(str(scene), seed=1)
    first = ep.reset()
    gt = np.asarray(ep.ground_truth())
    # one label per body: the two-link URDF is one object
    assert sorted(set(gt.tolist())) == [0, 1, 2, 3]
    assert first.n_parts == len(gt) >= 4
    view = ep.parts()
    # push the jenga block (its own print: the tracker's key points hold on it)
    part = next(i for i, p in enumerate(view.plans) if p is not None and gt[i] == 2)
    before = np.asarray(ep.robot.link_poses())[ep.robot.link_object == 2][:, :3, 3]
    out = ep.push(view.plans[part])
    observed = np.asarray(out.observed)
    after = np.asarray(ep.robot.link_poses())[ep.robot.link_object == 2][:, :3, 3]
    assert np.linalg.norm(after - before, axis=1).max() > 0.01  # the push moved it
    assert np.any(observed[: len(gt)][gt == 2] == 1)  # and the tracker saw it move
    # the mug, 15 cm away, was not seen moving
    assert not np.any(observed[: len(gt)][gt == 0] == 1)
    # the scene is saved and restored with its models
    now = np.asarray(ep.ground_truth())
    assert sorted(set(now.tolist())) == [0, 1, 2, 3]  # parts found after the push, same bodies
    state = ep.save_scene()
    ep.restore_scene(state)
    assert np.array_equal(np.asarray(ep.ground_truth()), now)


def test_a_cluster_is_placed_touching_and_reproducibly(tmp_path: Path) -> None:
    doc = {"format": "nudge.scene/1", "name": "pile",
           "cluster": {"centre": [0.52, 0.0], "touching": True, "seed": 7,
                       "objects": [{"catalogue": "tea_tin"}, {"urdf": "duck_vhacd.urdf"},
                                   {"urdf": "jenga/jenga.urdf"}, {"catalogue": "book"}]}}
    a, b = parse_scene(doc), parse_scene(doc)
    assert a == b
    other = parse_scene({**doc, "cluster": {**doc["cluster"], "seed": 8}})
    assert [(p.x, p.y) for p in other.objects] != [(p.x, p.y) for p in a.objects]
    feet = [footprint_points(p.shape(), p.x, p.y, p.yaw) for p in a.objects]
    from scipy.spatial import cKDTree

    # every object touches another: its footprint is within a centimetre of one, not inside
    for k, f in enumerate(feet):
        gaps = [cKDTree(g).query(f)[0].min() for j, g in enumerate(feet) if j != k]
        assert 0.0 < min(gaps) < 0.01


@pytest.mark.parametrize(("doc", "field"), [
    ({"objects": [{"catalogue": "teapot", "x": 0.5, "y": 0.0}]}, "objects[0].catalogue"),
    ({"objects": [{"urdf": "no_such.urdf", "x": 0.5, "y": 0.0}]}, "objects[0].urdf"),
    ({"objects": [{"mesh": "duck.obj", "x": 0.5, "y": 0.0, "scale": "big"}]}, "objects[0].scale"),
    ({"objects": [{"catalogue": "mug", "x": 0.55, "y": 0.0},
                  {"catalogue": "tea_tin", "x": 0.57, "y": 0.01}]}, "objects[1] overlaps objects[0]"),
    ({"objects": [{"catalogue": "mug", "x": 1.05, "y": 0.0}]}, "out of the arm's reach"),
    ({"objects": [{"catalogue": "mug", "x": 0.5, "y": 0.0, "colour": "red"}]}, "unknown field"),
])
def test_bad_scene_files_get_one_clear_error(tmp_path: Path, doc: dict, field: str) -> None:
    doc = {"format": "nudge.scene/1", "name": "bad", **doc}
    with pytest.raises(SceneFileError, match=field.replace("[", r"\[").replace("]", r"\]")):
        parse_scene(doc, tmp_path)
    # on the command line: one line, exit status 2, nothing served
    path = _write(tmp_path, doc)
    r = subprocess.run([*NUDGE, "serve", "--scene", str(path), "--port", "1"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    lines = [line for line in r.stderr.splitlines() if not line.startswith("pybullet build time")]
    assert len(lines) == 1 and field.split(" ")[0] in lines[0], r.stderr


def test_an_operator_move_makes_an_object_out_of_reach_acceptable() -> None:
    doc = {"format": "nudge.scene/1", "name": "far",
           "objects": [{"catalogue": "mug", "x": 0.55, "y": 0.0},
                       {"catalogue": "book", "x": 1.0, "y": 0.3}],
           "operator_moves": [{"object": 1, "x": 0.55, "y": 0.2, "yaw": 0.0}]}
    spec = parse_scene(doc)
    assert spec.operator_moves[0].index == 1


def test_two_copies_of_one_model_get_prints_of_their_own() -> None:
    spec = parse_scene({"format": "nudge.scene/1", "name": "two",
                        "objects": [{"urdf": "jenga/jenga.urdf", "x": 0.50, "y": 0.10},
                                    {"urdf": "jenga/jenga.urdf", "x": 0.60, "y": -0.10}]})
    a, b = spec.objects
    assert a.model == b.model and a.name != b.name  # the seeded print is drawn from the name


def test_models_that_rock_are_at_rest_before_the_first_observation() -> None:
    """The duck rocks at about 0.8 rad/s half a second after it is placed: the scene settles
    until every object is at rest (a catalogue scene, at rest by then, takes no extra step)."""
    import pybullet as pb

    root = Path(__file__).resolve().parents[2] / "benchmarks" / "scenes" / "textured-report"
    duck = SimEpisode(str(root / "textured-report-1.json"), 0)
    plain = SimEpisode("cluster4", 0)
    try:
        robot = duck.robot
        for body in robot._bodies:
            v, w = pb.getBaseVelocity(body, physicsClientId=robot._cid)
            assert np.linalg.norm(v) < 0.01 and np.linalg.norm(w) < 0.1
        assert robot._time > 0.5 + 1e-9  # it needed more than the first half second
        assert abs(plain.robot._time - 0.5) < 1e-6
    finally:
        duck.close()
        plain.close()
