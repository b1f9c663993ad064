"""The vision-only kNN baseline and the object library (teach, save, load, delete)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.recognition.features import FeatureConfig
from core.recognition.knn import KnnRecogniser
from core.recognition.library import Library
from core.recognition.view_map import MapGrid


def test_knn_votes_and_sequences() -> None:
    feats = np.array([[0.0, 0.0], [0.1, 0.0], [1.0, 1.0], [1.1, 1.0], [0.05, 0.1]])
    labels = np.array([0, 0, 1, 1, 1])
    knn = KnnRecogniser(feats, labels, 2)
    np.testing.assert_array_equal(knn.votes(np.array([0.0, 0.05]), 3), [2, 1])
    assert knn.classify(np.array([1.0, 0.9]), 1) == 1
    # A 1-1 tie (k=2) goes to the nearest keyframe's object.
    assert knn.classify(np.array([0.06, 0.09]), 2) == 1
    p = knn.sequence_probabilities(np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]]), 1)
    assert p.shape == (3, 2) and np.allclose(p.sum(axis=1), 1)
    assert p[0, 0] > 0.5 and p[1, 0] == pytest.approx(0.5) and p[2, 1] > 0.5
    with pytest.raises(ValueError):
        KnnRecogniser(feats, labels, 1)


def _teach(lib: Library, name: str, rng: np.random.Generator) -> None:
    vp = lib.grid.region.sample_uniform(rng, 30)
    f = rng.random((30, lib.features.size)).astype(np.float32)
    lib.add(name, vp, f, vp[:5] + 1.0, f[:5], provenance={"seed": 1})


def test_library_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(0)
    lib = Library(MapGrid(step_deg=6.0), FeatureConfig(), folder=tmp_path / "lib")
    for name in ("cup-red", "cup_plain", "box.1"):
        _teach(lib, name, rng)
    lib.delete("box.1")
    lib.rename("cup_plain", "cup-plain")
    assert lib.names == ["cup-red", "cup-plain"]
    back = Library.load(tmp_path / "lib")
    assert back.names == lib.names
    np.testing.assert_array_equal(back.maps().features, lib.maps().features)
    np.testing.assert_array_equal(back.maps().learned, lib.maps().learned)
    assert back.objects["cup-red"].provenance == {"seed": 1}
    assert not (tmp_path / "lib" / "box.1.npz").exists()
    assert json.loads((tmp_path / "lib" / "index.json").read_text())["objects"] == lib.names
    assert back.calibrated_sigma() > 0
    assert back.knn().n_objects == 2


def test_library_rejects_bad_input(tmp_path) -> None:
    lib = Library()
    with pytest.raises(ValueError, match="empty"):
        lib.maps()
    with pytest.raises(ValueError, match="name"):
        lib.add("../evil", np.zeros((1, 2)), np.zeros((1, lib.features.size)))
    with pytest.raises(ValueError, match="features"):
        lib.add("ok", np.zeros((1, 2)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="no object"):
        lib.delete("missing")
    with pytest.raises(ValueError, match="not a recognition library"):
        Library.load(tmp_path)


def test_sigma_falls_back_on_keyframe_leave_one_out_distances() -> None:
    d = FeatureConfig().size
    rng = np.random.default_rng(0)
    lib = Library(MapGrid(step_deg=6.0), FeatureConfig(), map_k=2)
    # Keyframes along the equator every 10 degrees whose features alternate between two
    # vectors a, b: leaving out an inner keyframe, its two nearest others (10 degrees either
    # side) are of the other kind, so the prediction is the other vector: distance |a - b|.
    a = np.zeros(d, np.float32)
    b = np.zeros(d, np.float32)
    a[0], b[1] = 0.3, 0.3
    vp = np.stack([np.full(12, 60.0), 145.0 + 10.0 * np.arange(12)], axis=1)
    feats = np.stack([a if i % 2 else b for i in range(12)])
    lib.add("alt", vp, feats)
    loo = lib.keyframe_loo_distances()
    assert loo.shape == (12,)
    np.testing.assert_allclose(loo[1:-1], np.linalg.norm(a - b), rtol=1e-6)
    # No held-out views: the sigma comes from the leave-one-out distances, not the default.
    assert lib.calibrated_sigma(scale=2.0) == pytest.approx(2.0 * np.median(loo))
    # Enough held-out views: they alone decide.
    ho_vp = np.stack([np.full(30, 60.0), rng.uniform(150, 250, 30)], axis=1)
    exp, _ = lib.maps().lookup(np.zeros(30, int), ho_vp)
    ho = exp + 0.05 * np.eye(d, dtype=np.float32)[2]
    lib.add("alt", vp, feats, ho_vp, ho)
    assert lib.calibrated_sigma(scale=2.0) == pytest.approx(2.0 * 0.05, rel=1e-4)
    # the default scale is the one chosen on the training set (tins): 1.5
    assert lib.calibrated_sigma() == pytest.approx(1.5 * 0.05, rel=1e-4)
    assert lib.calibrated_sigma(scale=2.0, min_heldout=31) == pytest.approx(
        2.0 * np.median(np.r_[np.full(30, 0.05), loo]), rel=1e-4)
