"""The recognition episode (server protocol): reset, candidates, rotate, particles,
save/restore, stop, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robots.episodes.recognition import RecognitionEpisode, parse_scene


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("recognition-cache")


def _episode(cache, seed: int = 4, scene: str = "cups:cup-red-side") -> RecognitionEpisode:
    return RecognitionEpisode(scene, seed, cache=cache, max_frames=40, particles=40, calibration_views=4)


def test_parse_scene() -> None:
    assert parse_scene(None) == ("cups", None)
    assert parse_scene("boxes") == ("boxes", None)
    assert parse_scene("cups:cup-plain") == ("cups", "cup-plain")
    with pytest.raises(ValueError):
        parse_scene("spheres")


def test_episode_protocol(cache) -> None:
    ep = _episode(cache)
    try:
        # The calibrated per-cell likelihood scale is in use (never below 1).
        assert ep.maps.scale is not None and ep.maps.scale.shape == ep.maps.learned.shape
        assert ep.maps.scale.min() >= 1.0 and ep.pmaps.maps is ep.maps
        b = ep.reset()
        assert b["objects"] == ep.names and len(b["probabilities"]) == 6
        assert sum(b["probabilities"]) == pytest.approx(1.0)
        assert b["iteration"] == 0 and not b["done"]
        assert ep.ground_truth() == "cup-red-side"
        cands = ep.candidates()
        assert len(cands) >= 2
        assert all(ep.robot_config.region.contains(np.array(c["viewpoint"]), 1e-6) for c in cands)
        assert cands[0]["gain"] >= max(c["gain"] for c in cands[1:]) - 1e-9
        # Asking again gives the same proposal (planning does not consume the filter's stream).
        assert ep.candidates() == cands
        b1 = ep.rotate(cands[0]["viewpoint"])
        assert b1["iteration"] == 1
        assert np.linalg.norm(np.subtract(b1["viewpoint"], cands[0]["viewpoint"])) < 5.0
        parts = ep.particles()
        n = len(parts["weights"])
        assert len(parts["viewpoints"]) == n and len(parts["objects"]) == n
        assert sum(parts["weights"]) == pytest.approx(1.0)
        h = ep.history()
        assert len(h["iterations"]) == 2
        assert h["iterations"][1]["true_probability"] == pytest.approx(b1["probabilities"][1])
        json.dumps(ep.save_scene())
    finally:
        ep.close()


def test_episode_is_seeded_and_restores(cache) -> None:
    a, b = _episode(cache, seed=11), _episode(cache, seed=11)
    try:
        assert a.reset() == b.reset()
        saved = a.save_scene()
        r1 = a.rotate([40.0, 200.0])
        a.rotate([70.0, 150.0])
        a.restore_scene(json.loads(json.dumps(saved)))
        r2 = a.rotate([40.0, 200.0])
        assert r1 == r2
        assert b.rotate([40.0, 200.0]) == r1
    finally:
        a.close()
        b.close()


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
        ep.reset_stop()
        assert ep.rotate([40.0, 200.0])["iteration"] == 1
        with pytest.raises(ValueError, match="no object"):
            RecognitionEpisode("cups:cup-teapot", 0, cache=cache, max_frames=40)
    finally:
        ep.close()
