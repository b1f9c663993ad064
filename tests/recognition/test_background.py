"""GMM background removal (Sec. III-C) on synthetic images with a known mask."""

from __future__ import annotations

import numpy as np
import pytest

from core.recognition.background import BackgroundConfig, rectangles, remove_background


def _image(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """96x96: a two-tone noisy background (blue-grey and dark purple stripes), an object of
    two colours (orange and green) in the centre. Returns the image and the object mask."""
    h = w = 96
    img = np.empty((h, w, 3), float)
    stripes = (np.arange(w) // 12) % 2 == 0
    img[:, stripes] = (70, 90, 120)
    img[:, ~stripes] = (60, 40, 80)
    img += rng.normal(0, 4, img.shape)
    mask = np.zeros((h, w), bool)
    mask[30:66, 34:62] = True
    img[30:50, 34:62] = (230, 140, 30)
    img[50:66, 34:62] = (40, 180, 60)
    img[mask] += rng.normal(0, 4, (mask.sum(), 3))
    return np.clip(img, 0, 255).astype(np.uint8), mask


def test_gmm_removes_a_synthetic_background() -> None:
    rng = np.random.default_rng(0)
    img, truth = _image(rng)
    cfg = BackgroundConfig()
    crop, mask = remove_background(img, rng, cfg)
    (i0, i1, j0, j1), _ = rectangles(img.shape[:2], cfg)
    assert crop.shape == (i1 - i0, j1 - j0, 3) and mask.shape == crop.shape[:2]
    t = truth[i0:i1, j0:j1]
    iou = np.sum(mask & t) / np.sum(mask | t)
    assert iou > 0.9


def test_background_is_deterministic_and_checks_input() -> None:
    img, _ = _image(np.random.default_rng(1))
    a = remove_background(img, np.random.default_rng(7))[1]
    b = remove_background(img, np.random.default_rng(7))[1]
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError):
        remove_background(img.astype(np.float32), np.random.default_rng(0))
    with pytest.raises(ValueError):
        BackgroundConfig(inner=0.9, outer=0.8)
