"""Background removal by a per-image Gaussian mixture in CIE L*a*b* (Sec. III-C, Eq. 5).

The object is held near the image centre. A mixture is trained on the ring between an outer
and an inner rectangle around the centre (background only), evaluated inside the inner
rectangle, scaled to [0, 1] (there is always an object, so the least background-like pixel
maps to 0), thresholded and cleaned by morphology. OpenCV 5 has no EM (cv2.ml), so the
mixture is scikit-learn's GaussianMixture.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture
from threadpoolctl import threadpool_limits


@dataclass(frozen=True)
class BackgroundConfig:
    """Settings of the background model.

    inner, outer: half sizes of the two rectangles as fractions of the image half size
    (0.5 = half the width/height around the centre). n_components: K of Eq. (5).
    threshold: pixels whose scaled background probability is below it are object.
    n_train: at most this many ring pixels train the mixture (the paper: "a low number").
    open_px, close_px: sizes of the morphological opening and closing kernels (pixels).
    """

    inner: float = 0.75
    outer: float = 0.95
    n_components: int = 3
    threshold: float = 0.05
    n_train: int = 600
    reg_covar: float = 1.0
    open_px: int = 3
    close_px: int = 5

    def __post_init__(self) -> None:
        if not (0.0 < self.inner < self.outer <= 1.0):
            raise ValueError("need 0 < inner < outer <= 1 for the background rectangles")
        if self.n_components < 1:
            raise ValueError("the background mixture needs at least one component")


def rectangles(shape: tuple[int, int], config: BackgroundConfig) -> tuple[tuple[int, int, int, int], tuple[int, int, int, int]]:
    """Pixel bounds (row0, row1, col0, col1) of the inner and outer rectangle (half-open)."""
    h, w = shape
    cy, cx = h / 2.0, w / 2.0

    def rect(f: float) -> tuple[int, int, int, int]:
        return (int(round(cy - f * cy)), int(round(cy + f * cy)),
                int(round(cx - f * cx)), int(round(cx + f * cx)))

    return rect(config.inner), rect(config.outer)


def to_lab(image_rgb: np.ndarray) -> np.ndarray:
    """CIE L*a*b* of an 8-bit RGB image, float32 (H, W, 3), L in [0, 100], a, b in ~[-127, 127]."""
    img = np.asarray(image_rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
    return cv2.cvtColor(img.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)


def remove_background(image_rgb: np.ndarray, rng: np.random.Generator,
                      config: BackgroundConfig = BackgroundConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Segment the held object: (crop (h, w, 3) uint8 of the inner rectangle, mask (h, w) bool).

    Eq. (5): P_BGR(I) = sum_k w_k N(I; mu_k, Sigma_k) on Lab pixels I (the printed exponent
    lacks its minus sign; the Gaussian density is meant). Scaled by its maximum over the
    inner rectangle (the min is ~0 wherever there is an object), pixels below
    `config.threshold` are object. If nothing survives, the mask is empty.
    """
    lab = to_lab(image_rgb)
    h, w = lab.shape[:2]
    (i0, i1, j0, j1), (o0, o1, p0, p1) = rectangles((h, w), config)
    ring = np.zeros((h, w), dtype=bool)
    ring[o0:o1, p0:p1] = True
    ring[i0:i1, j0:j1] = False
    samples = lab[ring]
    if samples.shape[0] < config.n_components:
        raise ValueError("the image is too small for the background ring")
    if samples.shape[0] > config.n_train:
        samples = samples[rng.choice(samples.shape[0], config.n_train, replace=False)]
    gmm = GaussianMixture(n_components=config.n_components, covariance_type="full",
                          reg_covar=config.reg_covar, max_iter=50, init_params="k-means++",
                          random_state=int(rng.integers(2**31 - 1)))
    inner = lab[i0:i1, j0:j1]
    # One thread: a mixture of a few hundred samples is far slower when its k-means and
    # linear algebra spread over threads that compete with the rest of the program.
    with threadpool_limits(1), warnings.catch_warnings():
        # A uniform background makes duplicate samples; the fit is still the right one.
        warnings.simplefilter("ignore", ConvergenceWarning)
        gmm.fit(samples.astype(np.float64))
        log_p = gmm.score_samples(inner.reshape(-1, 3).astype(np.float64)).reshape(inner.shape[:2])
    p = np.exp(log_p - log_p.max())  # scaled to [0, 1]
    mask = (p < config.threshold).astype(np.uint8)
    if config.open_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((config.open_px,) * 2, np.uint8))
    if config.close_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((config.close_px,) * 2, np.uint8))
    crop = np.ascontiguousarray(np.asarray(image_rgb)[i0:i1, j0:j1])
    return crop, mask.astype(bool)
