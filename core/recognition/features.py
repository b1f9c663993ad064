"""View descriptors: PHOG (shape), a*b* histogram (appearance), and the Lab/Fourier keyframe
feature (Sec. III-C and IV).

Recognition features are probability histograms; they are stored as their square roots so
that the Euclidean distance between two stored vectors is the Hellinger distance (times
sqrt 2) between the histograms: a bounded metric that interpolates sensibly (the view maps
average stored vectors).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.recognition.background import to_lab


@dataclass(frozen=True)
class FeatureConfig:
    """Sizes of the descriptors.

    phog_levels: pyramid levels (2 = the whole box and its 2 x 2 cells, 5 cells; 3 = Bosch et
        al.'s L = 2, 1 + 4 + 16 cells);
    phog_bins: orientation bins over [0, 180) degrees (unsigned gradients);
    phog_edges: which pixels vote: "canny" (Bosch et al.: the Canny edge pixels, each its
        gradient magnitude) or "sobel" (every pixel of the object, its gradient magnitude);
    ab_bins: bins per axis of the a*b* histogram over [-ab_range, ab_range];
    phog_weight, ab_weight: scale of each block in the joint vector (distance weights). The
        paper does not give them; PHOG is weighted 0.5 because from view to view its
        Hellinger distance varies about twice as much as the colour histogram's (measured on
        held-out views of the simulated cups), and it carries no mark.
    """

    phog_levels: int = 2
    phog_bins: int = 20
    phog_edges: str = "sobel"
    ab_bins: int = 15
    ab_range: float = 100.0
    phog_weight: float = 0.5
    ab_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.phog_edges not in ("canny", "sobel"):
            raise ValueError(f"phog_edges must be canny or sobel, got {self.phog_edges!r}")
        if self.phog_levels < 1 or self.phog_bins < 1:
            raise ValueError("PHOG needs at least one level and one bin")

    @property
    def phog_size(self) -> int:
        """Length of the PHOG block: bins * sum over levels l of 4**l cells."""
        return self.phog_bins * sum(4**level for level in range(self.phog_levels))

    @property
    def size(self) -> int:
        """Length of the joint feature vector."""
        return self.phog_size + self.ab_bins**2


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return 0, mask.shape[0], 0, mask.shape[1]
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


#: Canny hysteresis thresholds on the L* channel (0..100), in gradient-magnitude units of
#: OpenCV's 3x3 Sobel on L* scaled to 0..255
CANNY_LOW, CANNY_HIGH = 30.0, 80.0


def phog(gray: np.ndarray, mask: np.ndarray, levels: int = 2, bins: int = 20,
         edges: str = "sobel") -> np.ndarray:
    """Pyramid of histograms of oriented gradients (Bosch et al.), normalised to sum 1.

    gray: (H, W) float image (L*, 0..100); mask: (H, W) bool object pixels. Gradients come
    from 3x3 Sobel filters; the pixels of the (slightly dilated) mask vote their gradient
    magnitude into the bin of their unsigned orientation: with edges="canny" (Bosch et al.)
    only the Canny edge pixels among them, with "sobel" all of them. The pyramid is laid over the mask's bounding box, so the
    descriptor does not change when the object shifts in the image. Returns
    (bins * sum_l 4**l,); all zeros + uniform fallback when there is no gradient at all.
    """
    g = np.asarray(gray, dtype=np.float32)
    m = np.asarray(mask, dtype=bool)
    if g.shape != m.shape or g.ndim != 2:
        raise ValueError(f"gray image {g.shape} and mask {m.shape} must be one (H, W)")
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    ang = np.mod(np.degrees(np.arctan2(gy, gx)), 180.0)
    b = np.minimum((ang / 180.0 * bins).astype(np.int64), bins - 1)
    # Dilate so that the object's outline (gradients on the border) is part of its shape.
    voting = cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    if edges == "canny":
        g8 = np.clip(g * 2.55, 0, 255).astype(np.uint8)
        voting &= cv2.Canny(g8, CANNY_LOW, CANNY_HIGH, L2gradient=True) > 0
    r0, r1, c0, c1 = _bbox(voting)
    out = []
    for level in range(levels):
        n = 2**level
        re = np.linspace(r0, r1, n + 1).round().astype(int)
        ce = np.linspace(c0, c1, n + 1).round().astype(int)
        for i in range(n):
            for j in range(n):
                sl = (slice(re[i], re[i + 1]), slice(ce[j], ce[j + 1]))
                sel = voting[sl]
                out.append(np.bincount(b[sl][sel], weights=mag[sl][sel], minlength=bins))
    h = np.concatenate(out).astype(np.float64)
    total = h.sum()
    if total <= 0:
        return np.full(h.shape, 1.0 / h.size)
    return h / total


def ab_histogram(lab: np.ndarray, mask: np.ndarray, bins: int = 15, ab_range: float = 100.0) -> np.ndarray:
    """Joint histogram of a* and b* over the object pixels, (bins * bins,), sums to 1.

    lab: (H, W, 3) CIE L*a*b*; mask: (H, W) bool. Values outside [-ab_range, ab_range] go to
    the edge bins. An empty mask uses every pixel (there is always an object in the hand).
    """
    lab = np.asarray(lab, dtype=np.float32)
    m = np.asarray(mask, dtype=bool)
    if lab.shape[:2] != m.shape:
        raise ValueError(f"Lab image {lab.shape} and mask {m.shape} differ in size")
    if not m.any():
        m = np.ones_like(m)
    a = lab[..., 1][m]
    bb = lab[..., 2][m]
    ia = np.clip(((a + ab_range) / (2 * ab_range) * bins).astype(np.int64), 0, bins - 1)
    ib = np.clip(((bb + ab_range) / (2 * ab_range) * bins).astype(np.int64), 0, bins - 1)
    h = np.bincount(ia * bins + ib, minlength=bins * bins).astype(np.float64)
    return h / h.sum()


def view_features(crop_rgb: np.ndarray, mask: np.ndarray, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """The recognition feature of one segmented view, (config.size,) float32.

    [phog_weight * sqrt(PHOG), ab_weight * sqrt(a*b* histogram)]: Euclidean distances
    between such vectors are (weighted) Hellinger distances of the histograms.
    """
    lab = to_lab(crop_rgb)
    gray = lab[..., 0]
    p = phog(gray, mask, config.phog_levels, config.phog_bins, config.phog_edges)
    h = ab_histogram(lab, mask, config.ab_bins, config.ab_range)
    return np.concatenate([config.phog_weight * np.sqrt(p),
                           config.ab_weight * np.sqrt(h)]).astype(np.float32)


def keyframe_feature(crop_rgb: np.ndarray, size: int = 32, n_freq: int = 3) -> np.ndarray:
    """Low-dimensional Lab/Fourier descriptor for keyframe selection (Sec. IV), float64.

    The crop is resized to size x size, converted to L*a*b*, and of each channel's 2-D FFT
    the magnitudes of the lowest n_freq x n_freq frequencies (the high-energy ones of a
    natural image, DC included) are kept, divided by the pixel count:
    (3 * n_freq * n_freq,). Low frequencies ignore the pixel clutter that segmentation leaves.
    """
    small = cv2.resize(np.asarray(crop_rgb), (size, size), interpolation=cv2.INTER_AREA)
    lab = to_lab(small)
    out = []
    for c in range(3):
        f = np.abs(np.fft.fft2(lab[..., c])) / (size * size)
        out.append(f[:n_freq, :n_freq].ravel())
    return np.concatenate(out)
