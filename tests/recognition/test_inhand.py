"""The pybullet in-hand set-up: object sets, viewpoint control (Eq. 3-4), rendering,
state round trips, teaching with a cached library, and the sets' designed ambiguity."""

from __future__ import annotations

import time

import numpy as np
import pytest

from core.recognition.background import remove_background
from core.recognition.exploration import ExplorationConfig
from core.recognition.features import FeatureConfig, view_features
from core.recognition.view_sphere import angle_between
from robots.inhand import InHandConfig, InHandRobot, forward, learned_library, viewpoint_errors
from robots.recognition_objects import BOX_COLOURS, GREY, PALETTE, boxes, cups, object_set


@pytest.fixture(scope="module")
def robot():
    r = InHandRobot(InHandConfig(), np.random.default_rng(0))
    yield r
    r.close()


def test_object_sets_are_built_as_specified() -> None:
    b = boxes()
    assert len(b) == 12 and len({x.name for x in b}) == 12
    assert len(set(BOX_COLOURS)) == 12
    for spec in b:
        coloured = [p.rgb for p in spec.panels if p.rgb != GREY]
        assert len(coloured) == 3 and all(c in PALETTE.values() for c in coloured)
    # Every lid colour on four boxes, every (lid, side) pair on two.
    lids = [c[0] for c in BOX_COLOURS]
    assert all(lids.count(x) == 4 for x in set(lids))
    for i in (1, 2):
        pairs = [(c[0], c[i]) for c in BOX_COLOURS]
        assert all(pairs.count(p) == 2 for p in pairs)
    c = cups()
    assert len(c) == 6
    body = len(c[0].panels)
    assert sorted(len(x.panels) - body for x in c) == [0, 1, 1, 1, 1, 1]
    with pytest.raises(ValueError):
        object_set("spheres")


def test_viewpoint_control_is_accurate(robot: InHandRobot) -> None:
    err = viewpoint_errors(robot, np.random.default_rng(1), 150)
    # The paper reports "usually less than 3 degrees".
    assert np.median(err) < 3.0 and np.quantile(err, 0.9) < 5.0
    # The reached viewpoint is what forward kinematics says.
    np.testing.assert_allclose(forward(robot.q, robot.config)[2], robot.viewpoint())


def test_render_is_seeded_and_state_round_trips(robot: InHandRobot) -> None:
    robot.hold(cups()[1], grasp_yaw_deg=7.0)
    robot.goto(np.array([40.0, 200.0]))
    saved = robot.save_state()
    a = robot.render()
    robot.goto(np.array([70.0, 150.0]))
    robot.render()
    robot.restore_state(saved)
    b = robot.render()
    assert a.shape == (128, 128, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    el, az = robot.viewpoint()
    np.testing.assert_allclose(robot.object_viewpoint(), [el, (az - 7.0) % 360])
    with pytest.raises(ValueError):
        robot.set_joints(np.array([1.0, 2.0]))


def test_the_held_object_is_segmented(robot: InHandRobot) -> None:
    robot.hold(boxes()[0])
    img, vp = robot.look(np.array([45.0, 200.0]))
    assert angle_between(vp, np.array([45.0, 200.0])) < 3.0
    _, mask = remove_background(img, np.random.default_rng(0))
    frac = mask.mean()
    assert 0.15 < frac < 0.7
    # The mask is centred: the object is in the middle of the crop.
    rows, cols = np.nonzero(mask)
    assert abs(rows.mean() - mask.shape[0] / 2) < 10 and abs(cols.mean() - mask.shape[1] / 2) < 10


def test_teaching_is_cached_on_disk(tmp_path) -> None:
    specs = cups()[:2]
    ex = ExplorationConfig(max_frames=30)
    t0 = time.perf_counter()
    lib = learned_library("cups", specs, tmp_path, seed=3, exploration=ex)
    t_teach = time.perf_counter() - t0
    assert lib.names == [s.name for s in specs]
    assert all(len(o.keyframe_viewpoints) >= 2 for o in lib.objects.values())
    t0 = time.perf_counter()
    again = learned_library("cups", specs, tmp_path, seed=3, exploration=ex)
    assert time.perf_counter() - t0 < t_teach / 2
    np.testing.assert_array_equal(again.maps().features, lib.maps().features)
    assert len(list(tmp_path.iterdir())) == 1


def test_cups_are_ambiguous_from_one_view(tmp_path) -> None:
    """Single-view kNN (k = 3) over random reachable views stays at or below 50%."""
    specs = cups()
    lib = learned_library("cups", specs, tmp_path, seed=0, exploration=ExplorationConfig(max_frames=120))
    knn = lib.knn()
    rng = np.random.default_rng(5)
    r = InHandRobot(InHandConfig(), np.random.default_rng(9))
    hits = []
    try:
        for i, s in enumerate(specs):
            r.hold(s)
            for vp in r.config.region.sample_uniform(rng, 15):
                img, _ = r.look(vp)
                hits.append(knn.classify(view_features(*remove_background(img, rng)), 3) == i)
    finally:
        r.close()
    acc = float(np.mean(hits))
    assert 1 / 6 < acc <= 0.5


def test_calibration_views_are_on_the_objects_sphere_and_cached(robot: InHandRobot, tmp_path) -> None:
    from robots.inhand import calibration_views, learned_calibration

    specs = object_set("cups")[:2]
    views = calibration_views(robot, specs, 3, np.random.default_rng(4), grasp_jitter_deg=10.0)
    assert len(views) == 2
    for vp, f in views:
        assert vp.shape == (3, 2) and f.shape == (3, FeatureConfig().size)
    # The last view: the object-frame viewpoint is the hand-frame one turned back by the grasp.
    el, az = robot.viewpoint()
    assert 0.0 < abs(robot.grasp_yaw_deg) <= 10.0
    np.testing.assert_allclose(views[1][0][-1], [el, (az - robot.grasp_yaw_deg) % 360.0])
    folder = tmp_path / "cups-lib"
    first = learned_calibration(folder, specs, 2, 10.0, seed=1)
    cached = next(tmp_path.glob("cups-lib.calibration-2-10-1.npz"))
    stamp = cached.stat().st_mtime_ns
    again = learned_calibration(folder, specs, 2, 10.0, seed=1)
    assert cached.stat().st_mtime_ns == stamp
    for (v1, f1), (v2, f2) in zip(first, again, strict=True):
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_array_equal(f1, f2)
