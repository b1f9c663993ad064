"""View-estimate maps V_est: keyframe features interpolated on a view-sphere grid (Sec. V-A).

Every grid cell holds the weighted average of the features of its k nearest keyframes (by
great-circle angle, found with a KD-tree on unit gaze vectors). The paper says the weight is
"proportional to the angular distance"; a nearer keyframe must count more, so the weight here
is inversely proportional to it (1 / (angle + eps)) — the evident intent. Cells farther than
`learned_radius_deg` from every keyframe are outside the learned region: the filter gives
particles there a low, fixed likelihood instead of an interpolated one.

All objects of a library share one grid, so their maps stack into (K, n_el, n_az, D) and a
lookup for many particles of many objects is one gather.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from core.recognition.view_sphere import ViewRegion, normalize, to_unit


@dataclass(frozen=True)
class MapGrid:
    """A raster over a band of the view sphere: cell centres (el0 + i*step, j*step) degrees.

    The band covers the elevations of `region` grown by `margin_deg` and every azimuth, so
    particles that drift out of the reachable region still find a cell (which is marked
    unlearned when no keyframe is near).
    """

    region: ViewRegion = ViewRegion()
    step_deg: float = 3.0
    margin_deg: float = 12.0

    def __post_init__(self) -> None:
        if self.step_deg <= 0:
            raise ValueError("the map grid step must be positive")

    @property
    def el0(self) -> float:
        return max(0.0, self.region.el_min - self.margin_deg)

    @property
    def n_el(self) -> int:
        el1 = min(180.0, self.region.el_max + self.margin_deg)
        return int(np.floor((el1 - self.el0) / self.step_deg + 1e-9)) + 1

    @property
    def n_az(self) -> int:
        """The raster runs all around the azimuth circle: near the pole every azimuth is
        within a few degrees of the learned views, so a chart cut would misjudge them."""
        return int(round(360.0 / self.step_deg))

    def centres(self) -> np.ndarray:
        """Cell centres (n_el, n_az, 2) in degrees."""
        el = self.el0 + self.step_deg * np.arange(self.n_el)
        az = self.step_deg * np.arange(self.n_az)
        e, a = np.meshgrid(el, az, indexing="ij")
        return np.stack([e, a], axis=-1)

    def cell_index(self, viewpoints_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest cell (i_el, j_az) of each viewpoint (..., 2) and whether it is on the raster.

        Elevations beyond the raster get the clamped row and `on_grid` False.
        """
        v = normalize(viewpoints_deg)
        i = np.rint((v[..., 0] - self.el0) / self.step_deg).astype(np.int64)
        j = np.rint(v[..., 1] / self.step_deg).astype(np.int64) % self.n_az
        on = (i >= 0) & (i < self.n_el)
        return np.clip(i, 0, self.n_el - 1), j, on

    def to_dict(self) -> dict:
        return {"region": self.region.to_dict(), "step_deg": self.step_deg,
                "margin_deg": self.margin_deg}

    @staticmethod
    def from_dict(d: dict) -> MapGrid:
        return MapGrid(ViewRegion(**d["region"]), float(d["step_deg"]), float(d["margin_deg"]))


def build_view_map(keyframe_viewpoints: np.ndarray, keyframe_features: np.ndarray, grid: MapGrid,
                   k: int = 4, learned_radius_deg: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate keyframes onto the grid: (features (n_el, n_az, D) float32, learned (n_el, n_az) bool).

    keyframe_viewpoints: (F, 2) degrees; keyframe_features: (F, D). Each cell averages its
    min(k, F) nearest keyframes with weights 1 / (angle + 0.5 degrees).
    """
    vp = np.asarray(keyframe_viewpoints, dtype=float)
    feats = np.asarray(keyframe_features, dtype=np.float32)
    if vp.ndim != 2 or vp.shape[1] != 2 or feats.ndim != 2 or feats.shape[0] != vp.shape[0]:
        raise ValueError(f"keyframes need (F, 2) viewpoints and (F, D) features, got {vp.shape}, {feats.shape}")
    if vp.shape[0] == 0:
        raise ValueError("an object needs at least one keyframe")
    kk = min(k, vp.shape[0])
    tree = cKDTree(to_unit(vp))
    centres = grid.centres().reshape(-1, 2)
    chord, idx = tree.query(to_unit(centres), k=kk)
    chord = np.asarray(chord).reshape(len(centres), kk)
    idx = np.asarray(idx).reshape(len(centres), kk)
    angle = np.degrees(2.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0)))
    w = 1.0 / (angle + 0.5)
    w /= w.sum(axis=1, keepdims=True)
    out = np.einsum("ck,ckd->cd", w, feats[idx]).astype(np.float32)
    learned = angle[:, 0] <= learned_radius_deg
    return out.reshape(grid.n_el, grid.n_az, -1), learned.reshape(grid.n_el, grid.n_az)


@dataclass
class ViewMaps:
    """The stacked view-estimate maps of K objects on one grid.

    features: (K, n_el, n_az, D) float32; learned: (K, n_el, n_az) bool; scale: optional
    (K, n_el, n_az) float32 per-cell likelihood scale (a multiplier of the filter's sigma,
    see `core.recognition.calibration`; None means 1 everywhere). The arrays must not be
    changed after construction: flat views and squared norms are cached for fast lookups.
    """

    grid: MapGrid
    features: np.ndarray
    learned: np.ndarray
    scale: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.features.ndim != 4 or self.learned.shape != self.features.shape[:3]:
            raise ValueError("maps need features (K, n_el, n_az, D) and learned (K, n_el, n_az)")
        if self.features.shape[1:3] != (self.grid.n_el, self.grid.n_az):
            raise ValueError("map arrays do not match the grid")
        if self.scale is not None:
            self.scale = np.asarray(self.scale, np.float32)
            if self.scale.shape != self.learned.shape or not np.all(self.scale > 0):
                raise ValueError("a likelihood scale map must be positive and (K, n_el, n_az)")
        self._flat: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def n_objects(self) -> int:
        return int(self.features.shape[0])

    @property
    def dim(self) -> int:
        return int(self.features.shape[3])

    def flat(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cached flat views: features (K n_el n_az, D), learned (K n_el n_az,), and the squared
        feature norms (K n_el n_az,) float64 (for distances as ||e||^2 - 2 e.z + ||z||^2)."""
        if self._flat is None:
            f = np.ascontiguousarray(self.features, dtype=np.float32).reshape(-1, self.dim)
            sq = np.einsum("ij,ij->i", f.astype(np.float64), f.astype(np.float64))
            self._flat = (f, np.ascontiguousarray(self.learned).reshape(-1), sq)
        return self._flat

    def flat_index(self, objects: np.ndarray, viewpoints_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row of each particle's cell in the flat maps (N,) int64, and whether the cell is on
        the raster (N,) bool. objects (N,) int; viewpoints_deg (N, 2) degrees, any chart."""
        i, j, on = self.grid.cell_index(viewpoints_deg)
        obj = np.asarray(objects, dtype=np.int64)
        return (obj * self.grid.n_el + i) * self.grid.n_az + j, on

    def lookup(self, objects: np.ndarray, viewpoints_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Expected features (N, D) and inside-learned-region flags (N,) for particles.

        objects: (N,) int object indices; viewpoints_deg: (N, 2).
        """
        rows, on = self.flat_index(objects, viewpoints_deg)
        f, learned, _ = self.flat()
        # One gather of whole rows (np.take) rather than a 3-index fancy index.
        return np.take(f, rows, axis=0), on & learned[rows]

    def scale_at(self, rows: np.ndarray) -> np.ndarray | None:
        """The per-cell likelihood scale at flat rows (N,) float64, or None without a scale map."""
        if self.scale is None:
            return None
        return self.scale.reshape(-1)[rows].astype(np.float64)
