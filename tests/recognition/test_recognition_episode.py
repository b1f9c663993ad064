"""The recognition episode (server protocol): reset, candidates, rotate, particles,
save/restore, stop, bad input."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from robots.episodes.protocol import RecognitionEpisode as RecognitionProtocol
from robots.episodes.recognition import RecognitionEpisode, parse_scene
from robots.episodes.types import Particles, RecognitionBelief, ViewCandidate


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("recognition-cache")


def _episode(cache, seed: int = 4, scene: str = "cups:cup-red-side") -> RecognitionEpisode:
    return RecognitionEpisode(scene, seed, cache=cache, max_frames=40, particles=40, calibration_views=4)


def _same(a, b) -> bool:
    """Field by field equality of two result dataclasses (they compare by identity)."""
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def _on_the_canonical_chart(vp: np.ndarray) -> bool:
    """[polar elevation 0..180, azimuth 0..360) degrees, as `core.recognition.view_sphere`."""
    vp = np.asarray(vp, float)
    return bool(vp.shape[-1] == 2 and np.all((vp[..., 0] >= 0) & (vp[..., 0] <= 180))
                and np.all((vp[..., 1] >= 0) & (vp[..., 1] < 360)))


def _iteration(ep: RecognitionEpisode) -> int:
    """Observations after the first (the belief no longer carries it)."""
    return len(ep.history()["iterations"]) - 1


def test_parse_scene() -> None:
    assert parse_scene(None) == ("cups", None)
    assert parse_scene("boxes") == ("boxes", None)
    assert parse_scene("cups:cup-plain") == ("cups", "cup-plain")
    with pytest.raises(ValueError):
        parse_scene("spheres")


def test_episode_protocol(cache) -> None:
    ep = _episode(cache)
    try:
        assert isinstance(ep, RecognitionProtocol)
        # The calibrated per-cell likelihood scale is in use (never below 1).
        assert ep.maps.scale is not None and ep.maps.scale.shape == ep.maps.learned.shape
        assert ep.maps.scale.min() >= 1.0 and ep.pmaps.maps is ep.maps
        b = ep.reset()
        assert isinstance(b, RecognitionBelief)
        assert list(b.objects) == ep.names and len(b.probabilities) == 6
        assert sum(b.probabilities) == pytest.approx(1.0)
        assert np.isfinite(b.entropy) and b.entropy >= 0.0
        assert b.viewpoint.shape == (2,) and _on_the_canonical_chart(b.viewpoint)
        assert _iteration(ep) == 0 and not ep.rec.done
        assert ep.ground_truth() == "cup-red-side"
        cands = ep.candidates()
        assert len(cands) >= 2
        assert all(isinstance(c, ViewCandidate) and c.viewpoint.shape == (2,) for c in cands)
        assert all(_on_the_canonical_chart(c.viewpoint) for c in cands)
        assert all(ep.robot_config.region.contains(np.array(c.viewpoint), 1e-6) for c in cands)
        assert cands[0].gain >= max(c.gain for c in cands[1:]) - 1e-9
        # Asking again gives the same proposal (planning does not consume the filter's stream).
        stream = ep.save_scene()["rng"]
        again = ep.candidates()
        assert ep.save_scene()["rng"] == stream
        assert len(again) == len(cands) and all(_same(x, y) for x, y in zip(again, cands, strict=True))
        b1 = ep.rotate(cands[0].viewpoint)
        assert _iteration(ep) == 1
        assert _on_the_canonical_chart(b1.viewpoint)
        assert np.linalg.norm(np.subtract(b1.viewpoint, cands[0].viewpoint)) < 5.0
        parts = ep.particles()
        assert isinstance(parts, Particles)
        n = len(parts.weights)
        assert len(parts.viewpoints) == n and len(parts.objects) == n
        assert parts.viewpoints.shape == (n, 2) and _on_the_canonical_chart(parts.viewpoints)
        assert set(parts.objects.tolist()) <= set(range(len(ep.names)))
        assert sum(parts.weights) == pytest.approx(1.0)
        h = ep.history()
        assert len(h["iterations"]) == 2
        truth = ep.names.index("cup-red-side")
        assert h["iterations"][1]["true_probability"] == pytest.approx(b1.probabilities[truth])
        json.dumps(ep.save_scene())
        json.dumps(b1.to_json())
    finally:
        ep.close()


def test_episode_is_seeded_and_restores(cache) -> None:
    a, b = _episode(cache, seed=11), _episode(cache, seed=11)
    try:
        assert _same(a.reset(), b.reset())
        saved = a.save_scene()
        r1 = a.rotate([40.0, 200.0])
        r_other = a.rotate([70.0, 150.0])
        assert not _same(r_other, r1)  # the comparison below can fail
        a.restore_scene(json.loads(json.dumps(saved)))
        r2 = a.rotate([40.0, 200.0])
        assert _same(r1, r2)
        assert _same(b.rotate([40.0, 200.0]), r1)
    finally:
        a.close()
        b.close()


def test_random_planner_does_not_consume_the_filter_stream(cache) -> None:
    # The random criterion is the one planner that draws: from its own stream, per iteration.
    ep = RecognitionEpisode("cups:cup-red-side", 3, cache=cache, max_frames=40, particles=40,
                            calibration_views=4, criterion="random")
    try:
        ep.reset()
        stream = ep.save_scene()["rng"]
        first = ep.candidates()
        assert ep.save_scene()["rng"] == stream
        again = ep.candidates()
        assert len(again) == len(first) and all(_same(x, y) for x, y in zip(again, first, strict=True))
        assert all(ep.robot_config.region.contains(c.viewpoint, 1e-6) for c in first)
        ep.rotate(first[0].viewpoint)
        later = ep.candidates()  # the next iteration draws anew
        assert not np.array_equal(later[0].viewpoint, first[0].viewpoint)
    finally:
        ep.close()


def test_episode_refuses_bad_input_and_honours_stop(cache) -> None:
    ep = _episode(cache, seed=2, scene="cups")
    try:
        with pytest.raises(ValueError, match="reset"):
            ep.rotate([40.0, 200.0])
        ep.reset()
        before = ep.history()
        for bad in ([40.0], [np.nan, 200.0], [40.0, 100.0], [120.0, 200.0]):
            with pytest.raises(ValueError):
                ep.rotate(bad)
        assert ep.history() == before
        ep.stop()
        with pytest.raises(RuntimeError):
            ep.rotate([40.0, 200.0])
        assert ep.history() == before
        ep.reset_stop()
        assert isinstance(ep.rotate([40.0, 200.0]), RecognitionBelief)
        assert _iteration(ep) == 1
        with pytest.raises(ValueError, match="no object"):
            RecognitionEpisode("cups:cup-teapot", 0, cache=cache, max_frames=40)
    finally:
        ep.close()
