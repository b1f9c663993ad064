"""The geometric fallback: plain surfaces registered by ICP, and plain parts tracked by it.

The scenes are ray-cast here (boxes on a table, pinhole cameras), so that each box's motion
is known exactly and the images have no texture at all: box and table are the same grey,
so SIFT finds no key point anywhere.
"""

from __future__ import annotations

import numpy as np
import pytest

from core.parts.cloud import View
from core.parts.keypoints import detect
from core.parts.surface_fit import SurfaceFitConfig, Target, fit_surface, yaw_starts
from core.parts.tracker import PartTracker, TrackerConfig
from robots.sim import look_at

GREY = (128, 128, 128)
K = np.array([[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]])


def _yaw(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _render(boxes: list[tuple[np.ndarray, np.ndarray, float]], T: np.ndarray,
            size: tuple[int, int] = (120, 160)) -> View:
    """One RGB-D view of boxes (centre (3,), half extents (3,), yaw radians) resting on the
    table z = 0, everything one grey (no texture), depth along the optical axis."""
    h, w = size
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d = d_cam.reshape(-1, 3) @ T[:3, :3].T
    o = T[:3, 3]
    best = np.where(d[:, 2] < 0, -o[2] / np.minimum(d[:, 2], -1e-12), np.inf)  # the table
    for c, half, yaw in boxes:
        R = _yaw(yaw)
        ol, dl = R.T @ (o - c), d @ R
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - ol) / dl, (half - ol) / dl
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (near <= far) & (near > 0)
        best = np.where(hit & (near < best), near, best)
    depth = np.where(np.isfinite(best), best, 0.0).reshape(h, w)  # d_cam has z = 1
    rgb = np.broadcast_to(np.array(GREY, np.uint8), (h, w, 3)).copy()
    return View(rgb, depth, K, T)


def _views(boxes: list[tuple[np.ndarray, np.ndarray, float]]) -> list[View]:
    at = np.array([0.5, 0.0, 0.03])
    eyes = [np.array([0.5, -0.35, 0.4]), np.array([0.2, 0.1, 0.4]), np.array([0.75, 0.2, 0.4])]
    return [_render(boxes, look_at(e, at)) for e in eyes]


def _box(x: float, y: float, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    half = np.array([0.04, 0.03, 0.03])
    return np.array([x, y, half[2]]), half, yaw


def _parts_of(tracker: PartTracker, x_split: float) -> tuple[np.ndarray, np.ndarray]:
    """The parts left and right of x = x_split (the two boxes)."""
    left = tracker.centres[:, 0] < x_split
    return np.flatnonzero(left), np.flatnonzero(~left)


def test_the_scenes_have_no_key_points() -> None:
    """The premise of the tests below: SIFT finds nothing on these plain scenes."""
    views = _views([_box(0.42, 0.0), _box(0.6, 0.0, 0.3)])
    assert len(detect(views)) == 0
    assert all(np.mean(v.depth > 0) > 0.5 for v in views)


def test_a_plain_part_moved_is_found_moved_by_the_fallback_and_not_seen_without() -> None:
    """Two plain boxes; the right one slides 5 cm and turns by 10 degrees. With the fallback
    its parts are seen moving (and carried to where it went), the other box's parts still;
    without it the moved box's parts are not seen."""
    still, moving = _box(0.42, 0.0), _box(0.6, 0.0, 0.3)
    tracker = PartTracker()
    first = _views([still, moving])
    tracker.first(first)
    left, right = _parts_of(tracker, 0.51)
    assert len(left) >= 1 and len(right) >= 1  # parts are born without key points
    state = tracker.save()
    dt, dyaw = np.array([0.045, 0.02, 0.0]), np.radians(10.0)
    moved = (moving[0] + dt, moving[1], moving[2] + dyaw)
    views = _views([still, moved])
    on = PartTracker.load(state)
    off = PartTracker.load({**state, "config": {**state["config"], "surface_fit": False}})
    for t in (on, off):  # a restored tracker looks at the scene again before its next step
        t.look(first)
    r_on = on.step(views, np.random.default_rng(0))
    r_off = off.step(views, np.random.default_rng(0))
    assert np.all(r_off.observed[right] == -1)
    assert np.all(r_off.observed[left] == 0)  # a still plain part: seen still either way
    assert np.all(r_on.observed[right] == 1)
    assert np.all(r_on.observed[left] == 0)
    # the parts were carried with the box: centre c -> R (c - box) + box + dt
    R = _yaw(dyaw)
    for i in right:
        c0 = tracker.centres[i]
        truth = R @ (c0 - moving[0]) + moving[0] + dt
        assert np.linalg.norm(on.centres[i] - truth) < 0.012


def test_still_plain_parts_stay_still_with_the_fallback() -> None:
    """Nothing moved: every part is seen still, none moving, with the fallback on."""
    boxes = [_box(0.42, 0.0), _box(0.6, 0.0, 0.3)]
    tracker = PartTracker()
    tracker.first(_views(boxes))
    res = tracker.step(_views(boxes), np.random.default_rng(0))
    assert tracker.n_parts >= 2
    assert np.all(res.observed == 0)


def _cube_surface(rng: np.random.Generator, n: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on three faces of a 6 cm cube (the faces a camera sees)."""
    a = rng.uniform(-0.03, 0.03, (n, 2))
    face = rng.integers(0, 3, n)
    P = np.zeros((n, 3))
    N = np.zeros((n, 3))
    for f in range(3):
        m = face == f
        others = [k for k in range(3) if k != f]
        P[np.ix_(m, others)] = a[m]
        P[m, f] = 0.03
        N[m, f] = 1.0
    return P + np.array([0.5, 0.0, 0.03]), N


def test_fit_surface_recovers_a_known_transform() -> None:
    rng = np.random.default_rng(3)
    P, N = _cube_surface(rng)
    R, t = _yaw(np.radians(12.0)), np.array([0.04, -0.02, 0.0])
    c = P.mean(axis=0)
    Q = (P - c) @ R.T + c + t
    rgb = np.full((len(P), 3), 200, np.uint8)
    target = Target.of(Q, N @ R.T, rgb)
    kept = P[::5]
    starts = yaw_starts([np.zeros(3), np.array([0.035, -0.01, 0.0])], kept.mean(axis=0),
                        (0.0, 20.0, -20.0))
    fit = fit_surface(kept, rgb[::5], target, starts, SurfaceFitConfig())
    assert fit is not None
    assert fit.n_inliers >= 0.9 * len(kept)
    np.testing.assert_allclose(fit.apply(c), c + t, atol=3e-3)  # q = R (p - c) + c + t
    np.testing.assert_allclose(fit.R, R, atol=0.03)
    # of another colour the same shape is not there
    grey = np.full_like(rgb, 90)
    assert fit_surface(kept, grey[::5], target, starts, SurfaceFitConfig()) is None


def test_a_flat_patch_on_a_larger_plane_is_ambiguous() -> None:
    """A 4 cm square of a 30 cm plain plane fits wherever it lands on it: no fit."""
    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(0.35, 0.65, (8000, 2)), np.full(8000, 0.05)]
    normals = np.tile([0.0, 0.0, 1.0], (len(plane), 1))
    rgb = np.full((len(plane), 3), 150, np.uint8)
    target = Target.of(plane, normals, rgb)
    patch = np.c_[rng.uniform(0.48, 0.52, (200, 2)), np.full(200, 0.05)]
    starts = [(np.eye(3), np.zeros(3)), (np.eye(3), np.array([0.05, 0.0, 0.0]))]
    assert fit_surface(patch, rgb[:200], target, starts, SurfaceFitConfig()) is None
    # one start alone gives nothing to compare with: accepted
    assert fit_surface(patch, rgb[:200], target, starts[:1], SurfaceFitConfig()) is not None


def test_surface_fit_settings_are_checked() -> None:
    with pytest.raises(ValueError):
        TrackerConfig(surface_fit_fraction=0.0)
    with pytest.raises(ValueError):
        TrackerConfig(surface_fit_yaw=120.0)
    with pytest.raises(ValueError):
        SurfaceFitConfig(gates=())
    # settings saved before the fallback existed load as they tracked then
    old = TrackerConfig().to_dict()
    for k in ("surface_fit", "surface_fit_fraction", "surface_fit_yaw"):
        old.pop(k)
    assert TrackerConfig.from_dict(old).surface_fit is False


def test_a_pushed_duck_is_seen_moving_with_the_fallback_and_lost_without(tmp_path) -> None:
    """pybullet_data's duck with a seeded print, pushed at each of its parts in turn (from the
    same settled start): it turns much of its print away, so the key point rules lose most of
    its parts; its surface still shows where it went. A tea tin 20 cm away is seen still
    throughout."""
    import json

    from robots.episodes.segmentation import SimEpisode

    scene = tmp_path / "duck.json"
    scene.write_text(json.dumps({
        "format": "nudge.scene/1", "name": "duck",
        "objects": [{"urdf": "duck_vhacd.urdf", "x": 0.52, "y": 0.06, "yaw": 0.3,
                     "texture": "auto"},
                    {"catalogue": "tea_tin", "x": 0.55, "y": -0.16, "yaw": 0.0}]}))
    seen_moving: dict[bool, list[float]] = {True: [], False: []}
    for on in (True, False):
        k = 0
        while True:
            ep = SimEpisode(str(scene), seed=0, tracker=TrackerConfig(surface_fit=on))
            try:
                ep.reset()
                gt = np.asarray(ep.ground_truth())
                view = ep.parts()
                duck = [i for i in np.flatnonzero(gt == 0) if view.plans[i] is not None]
                if k >= len(duck):
                    break
                before = ep.robot.link_poses()[ep.robot.link_object == 0][:, :3, 3]
                out = ep.push(view.plans[duck[k]])
                after = ep.robot.link_poses()[ep.robot.link_object == 0][:, :3, 3]
                assert np.linalg.norm(after - before, axis=1).max() > 0.03  # the duck moved
                o = np.asarray(out.observed)[: len(gt)]
                assert not np.any(o[gt == 1] == 1) and np.any(o[gt == 1] == 0)  # the tin stood
                seen_moving[on].append(float(np.mean(o[gt == 0] == 1)))
            finally:
                ep.close()
            k += 1
    assert len(seen_moving[True]) >= 3, seen_moving
    with_fit, without = np.mean(seen_moving[True]), np.mean(seen_moving[False])
    assert with_fit >= 0.5 and with_fit > without + 0.3, seen_moving  # it finds what they lose
