"""PHOG, the a*b* histogram and the keyframe feature: shapes and invariances."""

from __future__ import annotations

import numpy as np
import pytest

from core.recognition.background import to_lab
from core.recognition.features import (
    FeatureConfig,
    ab_histogram,
    keyframe_feature,
    phog,
    view_features,
)


def _scene(shift: tuple[int, int] = (0, 0)) -> tuple[np.ndarray, np.ndarray]:
    """A 64x64 RGB image: grey background, a red square with a blue bar, and its mask."""
    img = np.full((64, 64, 3), 90, np.uint8)
    mask = np.zeros((64, 64), bool)
    r, c = 16 + shift[0], 20 + shift[1]
    img[r:r + 24, c:c + 20] = (200, 30, 30)
    img[r + 4:r + 8, c + 2:c + 18] = (30, 30, 200)
    mask[r:r + 24, c:c + 20] = True
    return img, mask


def test_phog_shape_and_normalisation() -> None:
    img, mask = _scene()
    h = phog(to_lab(img)[..., 0], mask, levels=2, bins=20)
    assert h.shape == (20 * (1 + 4),)
    assert h.sum() == pytest.approx(1.0) and np.all(h >= 0)
    h3 = phog(to_lab(img)[..., 0], mask, levels=3, bins=8)
    assert h3.shape == (8 * (1 + 4 + 16),)


def test_phog_invariant_to_shift_and_contrast() -> None:
    img, mask = _scene()
    img2, mask2 = _scene((9, -7))
    g = to_lab(img)[..., 0]
    np.testing.assert_allclose(phog(g, mask), phog(to_lab(img2)[..., 0], mask2), atol=1e-9)
    np.testing.assert_allclose(phog(g, mask), phog(3.0 * g, mask), atol=1e-9)


def test_phog_sees_orientation() -> None:
    # Vertical stripes: horizontal gradients, orientation 0 -> the first bin of level 0.
    g = np.tile(np.r_[np.zeros(4), np.ones(4)] * 50.0, (32, 4))
    h = phog(g, np.ones_like(g, bool), levels=1, bins=20)
    assert np.argmax(h) == 0 and h[0] > 0.9
    h_t = phog(g.T.copy(), np.ones_like(g, bool), levels=1, bins=20)
    assert np.argmax(h_t) == 10  # 90 degrees


def test_phog_of_flat_image_is_uniform() -> None:
    h = phog(np.zeros((16, 16)), np.ones((16, 16), bool))
    np.testing.assert_allclose(h, np.full(100, 0.01))


def test_ab_histogram_shape_and_invariance() -> None:
    img, mask = _scene()
    lab = to_lab(img)
    h = ab_histogram(lab, mask, bins=15)
    assert h.shape == (225,) and h.sum() == pytest.approx(1.0)
    # Only the object's two colours count, whatever the background and position.
    img2, mask2 = _scene((5, 10))
    img2[~mask2] = (10, 200, 10)
    np.testing.assert_allclose(h, ab_histogram(to_lab(img2), mask2, bins=15))
    assert np.count_nonzero(h) == 2
    # Red: a* large positive -> a high a* bin.
    ia = np.argmax(h) // 15
    assert ia >= 10


def test_view_features_is_a_sqrt_histogram_pair() -> None:
    img, mask = _scene()
    cfg = FeatureConfig()
    f = view_features(img, mask, cfg)
    assert f.shape == (cfg.size,) == (100 + 225,) and f.dtype == np.float32
    # Square roots of two distributions: squared norm = phog_w^2 + ab_w^2.
    expected = cfg.phog_weight**2 + cfg.ab_weight**2
    assert float(np.sum(f.astype(float) ** 2)) == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError):
        phog(np.zeros((4, 4)), np.ones((5, 5), bool))


def test_keyframe_feature_is_small_and_changes_with_the_view() -> None:
    img, _ = _scene()
    img2, _ = _scene((10, 10))
    k1 = keyframe_feature(img)
    assert k1.shape == (27,)
    np.testing.assert_allclose(k1, keyframe_feature(img.copy()))
    other = img.copy()
    other[16:40, 20:40] = (30, 200, 30)
    assert np.linalg.norm(keyframe_feature(other) - k1) > np.linalg.norm(keyframe_feature(img2) - k1)


def test_bosch_phog_votes_with_canny_edge_pixels_over_21_cells() -> None:
    # A square, plain or under gentle horizontal shading (a ramp too weak for Canny): edge
    # votes see the same outline either way, every-pixel votes see the shading too.
    mask = np.zeros((96, 96), bool)
    mask[24:72, 24:72] = True
    plain = np.where(mask, 60.0, 30.0).astype(np.float32)
    shaded = plain + np.linspace(-20.0, 20.0, 96, dtype=np.float32)[None, :] * 1.2
    cfg = FeatureConfig(phog_levels=3, phog_edges="canny")
    assert cfg.phog_size == 20 * 21
    c0, c1 = (phog(g, mask, 3, 20, "canny") for g in (plain, shaded))
    s0, s1 = (phog(g, mask, 3, 20, "sobel") for g in (plain, shaded))
    assert c0.shape == s0.shape == (420,)
    np.testing.assert_allclose([c0.sum(), s1.sum()], 1.0)

    def coarse(h: np.ndarray) -> np.ndarray:
        # pairs of bins centred on 0, 18, ..., 162 degrees: the outline's 0 and 90 degrees sit
        # on bin edges, where the shading's slight tilt moves votes to the neighbouring bin
        return np.roll(h.reshape(-1, 20), 1, axis=1).reshape(-1, 10, 2).sum(axis=2)

    d_canny = np.abs(coarse(c1) - coarse(c0)).sum()
    d_sobel = np.abs(coarse(s1) - coarse(s0)).sum()
    assert d_sobel > 0.1 and d_sobel > 4 * d_canny
    with pytest.raises(ValueError, match="phog_edges"):
        FeatureConfig(phog_edges="prewitt")
