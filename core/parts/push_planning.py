"""Where to put the rod to push a part (van Hoof et al. 2014, Sec. IV-A: "pushing the selected
part near its center in a direction based on its estimated surface normal", about 6 cm).

The push goes into the surface: along the part's normal reversed, in the table plane. A part
on a top face (normal near vertical) has no such direction; it is pushed from the outside of
the scene towards the scene's centre instead (a deviation the paper does not need to state:
its robot could push down on tops). The rod starts in free space: the start walks back from
the centre against the push direction until the rod's column holds no cloud point, then
keeps a gap; the rod then travels the gap plus the push distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PushPlan:
    """start (3,) robot frame m (the rod tip before the push), direction (3,) unit in the
    table plane, distance m."""

    start: np.ndarray
    direction: np.ndarray
    distance: float


def plan_push(
    cloud_points: np.ndarray,
    centre: np.ndarray,
    normal: np.ndarray,
    *,
    direction: np.ndarray | None = None,
    push_distance: float = 0.06,
    rod_radius: float = 0.008,
    clearance: float = 0.012,
    gap: float = 0.02,
    height: tuple[float, float] = (0.015, 0.04),
    table_height: float = 0.0,
    max_walk: float = 0.35,
) -> PushPlan:
    """A push of the part at `centre` (3,) with surface `normal` (3,), given the scene's
    (M, 3) cloud (robot frame, metres). `direction` overrides the push direction (unit,
    table plane). The rod tip runs at half the centre's height above the table, within
    `height`. ValueError if no free start is found within `max_walk` or the direction is
    vertical."""
    centre = np.asarray(centre, float)
    pts = np.asarray(cloud_points, float).reshape(-1, 3)
    if direction is not None:
        d = np.asarray(direction, float).reshape(3).copy()
        d[2] = 0.0
        if np.linalg.norm(d) < 1e-6:
            raise ValueError("a vertical direction cannot push along the table")
    else:
        d = -np.asarray(normal, float).reshape(3).copy()
        d[2] = 0.0
        if np.linalg.norm(d) < 0.35 * max(np.linalg.norm(normal), 1e-9):
            d = (pts.mean(axis=0) if len(pts) else centre) - centre
            d[2] = 0.0
            if np.linalg.norm(d) < 1e-3:
                d = np.array([1.0, 0.0, 0.0])
    d /= np.linalg.norm(d)
    z = table_height + float(np.clip(0.5 * (centre[2] - table_height), *height))
    above = pts[pts[:, 2] > table_height + 0.004]
    xy = above[:, :2]
    reach = rod_radius + clearance
    s = 0.0
    while s <= max_walk:
        p = centre[:2] - s * d[:2]
        if len(xy) == 0 or np.min(np.linalg.norm(xy - p, axis=1)) > reach:
            break
        s += 0.005
    else:
        raise ValueError("no free place to start the push from")
    start = np.r_[centre[:2] - (s + gap) * d[:2], z]
    return PushPlan(start, d, float(gap + push_distance))
