"""The view sphere: viewpoints (elevation, azimuth) in the hand frame, Eq. (1)-(2).

A viewpoint is the direction from the held object (the hand) to the eye, expressed in the
hand frame N: elevation theta = acos(G . N_z) in [0, 180] degrees (0 looks down the hand's z
axis, e.g. into a cup held upright) and azimuth phi, the angle of G projected on the N_x N_y
plane measured from N_x towards N_y, in [0, 360) degrees. The paper's Eq. (2) writes the
azimuth as acos(G . N'_x), which only spans [0, 180]; its own reachable range [140, 270]
needs the full circle, so the azimuth here is atan2 (a deviation from the printed equation).

Arrays of viewpoints have shape (..., 2) in degrees, columns (elevation, azimuth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def to_unit(viewpoints_deg: np.ndarray) -> np.ndarray:
    """Unit gaze vectors in the hand frame, (..., 3), from viewpoints (..., 2) in degrees."""
    v = np.asarray(viewpoints_deg, dtype=float)
    el = np.radians(v[..., 0])
    az = np.radians(v[..., 1])
    s = np.sin(el)
    return np.stack([s * np.cos(az), s * np.sin(az), np.cos(el)], axis=-1)


def from_unit(g: np.ndarray) -> np.ndarray:
    """Viewpoints (..., 2) in degrees from gaze vectors (..., 3) (need not be unit length)."""
    g = np.asarray(g, dtype=float)
    n = np.linalg.norm(g, axis=-1)
    if np.any(n == 0):
        raise ValueError("a gaze vector of zero length has no viewpoint")
    z = np.clip(g[..., 2] / n, -1.0, 1.0)
    el = np.degrees(np.arccos(z))
    az = np.degrees(np.arctan2(g[..., 1], g[..., 0])) % 360.0
    return np.stack([el, az], axis=-1)


def normalize(viewpoints_deg: np.ndarray) -> np.ndarray:
    """Bring (elevation, azimuth) pairs onto the canonical chart: el in [0, 180], az in [0, 360).

    An elevation below 0 or above 180 crosses a pole: the point is the same as the mirrored
    elevation on the opposite azimuth. Shape (..., 2), degrees.
    """
    v = np.array(viewpoints_deg, dtype=float, copy=True)
    el = np.mod(v[..., 0], 360.0)
    az = v[..., 1]
    over = el > 180.0
    el = np.where(over, 360.0 - el, el)
    az = np.where(over, az + 180.0, az)
    v[..., 0] = el
    v[..., 1] = np.mod(az, 360.0)
    return v


def angle_between(a_deg: np.ndarray, b_deg: np.ndarray) -> np.ndarray:
    """Great-circle angle Phi<a, b> in degrees between viewpoints; broadcasts over (..., 2)."""
    ua = to_unit(a_deg)
    ub = to_unit(b_deg)
    dot = np.clip(np.sum(ua * ub, axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(dot))


def azimuth_offset(az_deg: np.ndarray, az0_deg: float) -> np.ndarray:
    """Azimuth measured from az0 going up, in [0, 360): lets a range cross 360 -> 0."""
    return np.mod(np.asarray(az_deg, dtype=float) - az0_deg, 360.0)


@dataclass(frozen=True)
class ViewRegion:
    """A rectangle of the view sphere in (elevation, azimuth), degrees.

    The reachable part of the sphere; the paper uses elevation [0, 90] and azimuth
    [140, 270] (Sec. VI). The azimuth range runs from az_min upwards by `az_span` so that it
    may cross 360 -> 0.
    """

    el_min: float = 0.0
    el_max: float = 90.0
    az_min: float = 140.0
    az_max: float = 270.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.el_min < self.el_max <= 180.0):
            raise ValueError(f"elevation range must satisfy 0 <= min < max <= 180, got "
                             f"[{self.el_min}, {self.el_max}]")
        if not (0.0 < self.az_span <= 360.0):
            raise ValueError(f"azimuth range [{self.az_min}, {self.az_max}] is empty")

    @property
    def az_span(self) -> float:
        """Width of the azimuth range in degrees (0, 360]."""
        span = (self.az_max - self.az_min) % 360.0
        return 360.0 if span == 0.0 and self.az_max != self.az_min else span

    def contains(self, viewpoints_deg: np.ndarray, margin_deg: float = 0.0) -> np.ndarray:
        """Boolean (...,): inside the region grown by `margin_deg` on every side."""
        v = normalize(viewpoints_deg)
        el_ok = (v[..., 0] >= self.el_min - margin_deg) & (v[..., 0] <= self.el_max + margin_deg)
        off = azimuth_offset(v[..., 1], self.az_min - margin_deg)
        az_ok = off <= self.az_span + 2.0 * margin_deg
        # Near the pole every azimuth is within a few degrees of the region.
        pole = (v[..., 0] <= margin_deg) if self.el_min == 0.0 else np.zeros_like(el_ok)
        return el_ok & (az_ok | pole)

    def clip(self, viewpoints_deg: np.ndarray) -> np.ndarray:
        """Nearest point of the rectangle in chart coordinates, (..., 2) degrees."""
        v = normalize(viewpoints_deg)
        el = np.clip(v[..., 0], self.el_min, self.el_max)
        off = azimuth_offset(v[..., 1], self.az_min)
        # Outside the span: go to the nearer end (measured around the circle).
        past = off > self.az_span
        to_end = off - self.az_span
        to_start = 360.0 - off
        off = np.where(past, np.where(to_end < to_start, self.az_span, 0.0), off)
        return np.stack([el, np.mod(self.az_min + off, 360.0)], axis=-1)

    def sample_uniform(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n viewpoints uniform in area on the sphere patch, (n, 2) degrees.

        Uniform area means cos(elevation) uniform, not elevation uniform.
        """
        c_hi = np.cos(np.radians(self.el_min))
        c_lo = np.cos(np.radians(self.el_max))
        el = np.degrees(np.arccos(rng.uniform(c_lo, c_hi, size=n)))
        az = np.mod(self.az_min + rng.uniform(0.0, self.az_span, size=n), 360.0)
        return np.stack([el, az], axis=-1)

    def grid(self, n_el: int, n_az: int) -> np.ndarray:
        """Cell centres of an n_el x n_az raster over the region, (n_el * n_az, 2) degrees."""
        if n_el < 1 or n_az < 1:
            raise ValueError("a grid needs at least one cell per axis")
        el = self.el_min + (np.arange(n_el) + 0.5) * (self.el_max - self.el_min) / n_el
        az = self.az_min + (np.arange(n_az) + 0.5) * self.az_span / n_az
        e, a = np.meshgrid(el, az, indexing="ij")
        return np.stack([e.ravel(), np.mod(a.ravel(), 360.0)], axis=-1)

    def to_dict(self) -> dict[str, float]:
        """Plain dict for JSON/npz storage."""
        return {"el_min": self.el_min, "el_max": self.el_max,
                "az_min": self.az_min, "az_max": self.az_max}


PAPER_REGION = ViewRegion(0.0, 90.0, 140.0, 270.0)
"""The reachable region of the paper's Sec. VI: elevation [0, 90], azimuth [140, 270] degrees."""
