"""Object sets from files (`nudge.object-set/1`): loading, one clear error per bad file (in
the loader, at session creation, on the command line), models held in the hand, cache keys by
content, and a set from a file learned and recognised."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from core.recognition.exploration import ExplorationConfig
from core.recognition.features import FeatureConfig
from robots.episodes.recognition import RecognitionEpisode
from robots.episodes.scenes import check_scene, parse_object_scene
from robots.inhand import InHandConfig, InHandRobot, set_fingerprint
from robots.object_set_file import ObjectSetError, load_object_set, parse_object_set
from robots.recognition_objects import cups, object_set
from server.cli import main

SETS = Path(__file__).resolve().parents[2] / "robots" / "object_sets"
FACTORY = "robots.episodes.recognition:RecognitionEpisode"


def _panel(rgb: list[float]) -> dict:
    return {"centre": [0, 0, 0], "half_extents": [0.03, 0.03, 0.04], "yaw": 0.0, "rgb": rgb}


def _write(folder: Path, doc: dict, name: str = "set.json") -> Path:
    p = folder / name
    p.write_text(json.dumps(doc))
    return p


def _doc(*objects: dict) -> dict:
    return {"format": "nudge.object-set/1", "name": "mine", "objects": list(objects)}


def test_a_set_of_panels_urdfs_and_meshes_loads(tmp_path) -> None:
    shutil.copy(Path(__import__("pybullet_data").getDataPath()) / "cube.obj", tmp_path / "part.obj")
    p = _write(tmp_path, _doc({"name": "red", "panels": [_panel([0.8, 0.1, 0.1])], "mark": "red"},
                              {"name": "duck", "urdf": "duck_vhacd.urdf", "texture": "none"},
                              {"name": "part", "mesh": "part.obj", "scale": 0.03}))
    s = load_object_set(p)
    assert s.name == "mine" and [o.name for o in s.objects] == ["red", "duck", "part"]
    red, duck, part = s.objects
    assert red.model is None and red.panels[0].rgb == (0.8, 0.1, 0.1) and red.mark == "red"
    assert duck.model.kind == "urdf" and duck.model.texture == "none"
    # the mesh beside the set file, not pybullet_data's cube.obj of the same contents
    assert part.model.kind == "mesh" and Path(part.model.path) == (tmp_path / "part.obj").resolve()
    assert part.model.texture == "auto" and 0.02 < max(part.model.box[:3]) < 0.04
    assert [o.name for o in object_set(str(p))] == ["red", "duck", "part"]


@pytest.mark.parametrize("objects, field", [
    ([{"name": "a", "panels": [_panel([1, 0, 0])], "colour": "red"}, {"name": "b", "urdf": "duck_vhacd.urdf"}],
     "objects[0]: unknown field(s) colour"),
    ([{"name": "a", "panels": [_panel([1, 0, 0])]}, {"name": "b", "urdf": "no_such_duck.urdf"}],
     "objects[1].urdf: no such file 'no_such_duck.urdf'"),
    ([{"name": "a", "panels": [_panel([1, 0, 0])]}, {"name": "a", "panels": [_panel([0, 1, 0])]}],
     "objects[1].name: 'a' is already objects[0]"),
    ([{"name": "a", "panels": [_panel([1, 0, 0])]}], "objects: a set needs 2..40 objects"),
    ([{"name": "a", "panels": [_panel([1, 0, 2])]}, {"name": "b", "panels": [_panel([0, 1, 0])]}],
     "objects[0].panels[0].rgb must lie in 0..1"),
    ([{"name": "a", "panels": [_panel([1, 0, 0])]}, {"name": "b", "urdf": "duck_vhacd.urdf", "scale": 5}],
     "objects[1].scale: duck_vhacd.urdf is"),
    ([{"name": "a", "panels": [_panel([1, 0, 0])]}, {"name": "b", "mesh": "duck_vhacd.urdf"}],
     "objects[1].mesh must be an OBJ or STL file"),
])
def test_a_bad_set_gets_one_error_naming_the_field(tmp_path, objects, field) -> None:
    p = _write(tmp_path, _doc(*objects))
    with pytest.raises(ObjectSetError) as exc:
        load_object_set(p)
    msg = str(exc.value)
    assert msg.startswith("set.json: " + field) and "\n" not in msg
    # the same one line where a recognition session is created
    with pytest.raises(ValueError, match="^set.json: " + field.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        check_scene(FACTORY, str(p))


def test_bad_documents(tmp_path) -> None:
    ok = {"name": "a", "panels": [_panel([1, 0, 0])]}, {"name": "b", "panels": [_panel([0, 1, 0])]}
    with pytest.raises(ObjectSetError, match="^format must be 'nudge.object-set/1'"):
        parse_object_set({"format": "nudge.scene/1", "name": "x", "objects": list(ok)})
    with pytest.raises(ObjectSetError, match=r"^unknown field\(s\) cluster"):
        parse_object_set({**_doc(*ok), "cluster": None})
    with pytest.raises(ObjectSetError, match="no such object-set file"):
        load_object_set(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ObjectSetError, match="not a JSON object-set file"):
        load_object_set(tmp_path / "broken.json")


def test_session_scenes_name_a_file_and_its_object(tmp_path) -> None:
    p = str(SETS / "tins.json")
    assert parse_object_scene(p) == (p, None)
    assert parse_object_scene(p + ":tin-plain") == (p, "tin-plain")
    with pytest.raises(ValueError, match="no object 'tin-teapot' in the .*tins.json set"):
        parse_object_scene(p + ":tin-teapot")
    with pytest.raises(ValueError, match="no such object-set file"):
        check_scene(FACTORY, str(tmp_path / "nothing.json"))
    assert parse_object_scene("cups:cup-plain") == ("cups", "cup-plain")


def test_bench_refuses_a_bad_set_file_with_one_line(tmp_path, capsys) -> None:
    p = _write(tmp_path, _doc({"name": "a", "panels": [_panel([1, 0, 0])]}))
    code = main(["bench", "recognition", "--objects", str(p), "--out", str(tmp_path / "out"),
                 "--cache", str(tmp_path / "cache")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "objects: a set needs 2..40 objects" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


def test_the_built_in_sets_files_load() -> None:
    tins = load_object_set(SETS / "tins.json")
    blocks = load_object_set(SETS / "blocks.json")
    assert len(tins.objects) == 6 and len(blocks.objects) == 8
    # ambiguous by design: every object of a set has the same body
    for s in (tins, blocks):
        assert len({o.panels[0] for o in s.objects}) == 1


def test_models_are_held_and_rendered(tmp_path) -> None:
    p = _write(tmp_path, _doc({"name": "plain", "urdf": "lego/lego.urdf", "texture": "none", "scale": 1.5},
                              {"name": "printed", "urdf": "lego/lego.urdf", "texture": "auto", "scale": 1.5}))
    plain, printed = load_object_set(p).objects
    robot = InHandRobot(InHandConfig(pixel_noise=0.0))
    try:
        robot.look(np.array([10.0, 200.0]))
        empty = robot.render().astype(float)
        images = []
        for spec in (plain, printed):
            robot.hold(spec, 0.0)
            images.append(robot.render().astype(float))
        # the held box's centre is at the hand's object position: at the image centre
        diff = np.abs(images[0] - empty).sum(axis=2) > 30
        rows, cols = np.nonzero(diff)
        assert diff.sum() > 300
        assert abs(rows.mean() - 64) < 12 and abs(cols.mean() - 64) < 12
        # the seeded print changes how it looks, "none" keeps the model's own colour
        assert np.abs(images[1] - images[0]).mean() > 2.0
    finally:
        robot.close()


def test_cache_keys_follow_the_contents(tmp_path) -> None:
    shutil.copy(Path(__import__("pybullet_data").getDataPath()) / "cube.obj", tmp_path / "part.obj")
    doc = _doc({"name": "a", "panels": [_panel([1, 0, 0])]}, {"name": "part", "mesh": "part.obj", "scale": 0.03})
    rc = InHandConfig()
    ex = ExplorationConfig(region=rc.region)

    def key(folder: Path) -> str:
        return set_fingerprint(list(load_object_set(_write(folder, doc)).objects), rc, ex, FeatureConfig(), 0)

    k0 = key(tmp_path)
    other = tmp_path / "elsewhere"
    other.mkdir()
    shutil.copy(tmp_path / "part.obj", other / "part.obj")
    assert key(other) == k0  # the same contents in another folder: the same library
    with open(other / "part.obj", "a") as fh:
        fh.write("\n# edited\n")
    assert key(other) != k0  # an edited model file: a new library
    # the built-in sets keep their keys
    assert set_fingerprint(cups(), rc, ExplorationConfig(max_frames=320, region=rc.region),
                           FeatureConfig(), 0) == "cfaf1f4fa6d5"


def test_a_set_from_a_file_is_learned_and_recognised(tmp_path) -> None:
    p = _write(tmp_path, _doc({"name": "duck", "urdf": "duck_vhacd.urdf", "texture": "none", "scale": 0.8},
                              {"name": "brick", "urdf": "lego/lego.urdf", "texture": "none", "scale": 1.5}))
    for held in ("duck", "brick"):
        ep = RecognitionEpisode(f"{p}:{held}", 0, cache=tmp_path / "cache", max_frames=30,
                                particles=30, calibration_views=4)
        try:
            belief = ep.reset()
            for _ in range(2):
                belief = ep.rotate(ep.candidates()[0].viewpoint)
            assert ep.ground_truth() == held
            assert belief.objects[int(np.argmax(belief.probabilities))] == held
            assert ep.library.folder.name.startswith("mine-")
            assert ep.display().panels  # shown as its bounding box
        finally:
            ep.close()
    # the second episode read the library the first one taught
    assert len([d for d in (tmp_path / "cache").iterdir() if d.is_dir()]) == 1
