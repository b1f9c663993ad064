"""Where to put the rod to push a part (van Hoof et al. 2014, Sec. IV-A: "pushing the selected
part near its center in a direction based on its estimated surface normal", about 6 cm).

The push goes into the surface: along the part's normal reversed, in the table plane (so that
direction . normal < 0 for every part with a side normal). A part
on a top face (normal near vertical) has no such direction; it is pushed from the outside of
the scene towards the scene's centre instead (a deviation the paper does not need to state:
its robot could push down on tops). The rod starts in free space: the start walks back from
the centre against the push direction until the rod's column holds no cloud point, then
keeps a gap; the rod then travels the gap plus the push distance. When that way out is much
longer than another direction's (the part is behind another object, which the rod would push
instead), the direction with the shortest way out is taken among those still into the
surface (within about 75 degrees of the reversed normal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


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
    obstacles: cKDTree | None = None,
) -> PushPlan:
    """A push of the part at `centre` (3,) with surface `normal` (3,), given the scene's
    (M, 3) cloud (robot frame, metres). `direction` overrides the push direction (unit,
    table plane). The rod tip runs at half the centre's height above the table, within
    `height`. `obstacles` may give `obstacle_tree(cloud_points)` built once for many parts.
    ValueError if no free start is found within `max_walk` or the direction is vertical."""
    centre = np.asarray(centre, float)
    pts = np.asarray(cloud_points, float).reshape(-1, 3)
    if direction is not None:
        d = np.asarray(direction, float).reshape(3).copy()
        d[2] = 0.0
        if np.linalg.norm(d) < 1e-6:
            raise ValueError("a vertical direction cannot push along the table")
    into_surface = False
    if direction is None:
        d = -np.asarray(normal, float).reshape(3).copy()
        d[2] = 0.0
        into_surface = np.linalg.norm(d) >= 0.35 * max(np.linalg.norm(normal), 1e-9)
        if not into_surface:
            d = (pts.mean(axis=0) if len(pts) else centre) - centre
            d[2] = 0.0
            if np.linalg.norm(d) < 1e-3:
                d = np.array([1.0, 0.0, 0.0])
    d /= np.linalg.norm(d)
    z = table_height + float(np.clip(0.5 * (centre[2] - table_height), *height))
    reach = rod_radius + clearance
    tree = obstacles if obstacles is not None else obstacle_tree(pts, table_height)
    steps = np.arange(0.0, max_walk + 1e-9, 0.005)

    def walk(us: np.ndarray) -> np.ndarray:
        """(K,) how far back from the centre against each of the (K, 3) directions the rod's
        column is first free (inf if not within max_walk)."""
        if tree.n == 0:
            return np.zeros(len(us))
        q = centre[None, None, :2] - steps[None, :, None] * us[:, None, :2]
        dist, _ = tree.query(q.reshape(-1, 2), distance_upper_bound=1.01 * reach)
        free = dist.reshape(len(us), len(steps)) > reach
        first = np.argmax(free, axis=1)
        return np.where(free.any(axis=1), steps[first], np.inf)

    if direction is None:
        # A part behind another object cannot be pushed from that side: the rod would push
        # the object in front. Of the normal direction and eight others, take the one with
        # the shortest way out to free space (the normal's if it is within 2 cm of it).
        # Only directions into the visible surface are offered (pushing from behind would
        # take the rod round the object and push it towards the camera).
        angles = np.deg2rad(np.arange(0, 360, 45))
        us = np.r_[d[None], np.c_[np.cos(angles), np.sin(angles), np.zeros(8)]]
        if into_surface:
            us = np.r_[d[None], us[1:][us[1:] @ d > 0.25]]
        walks = walk(us)
        s_d = float(walks[0])
        if len(us) > 1:
            k = 1 + int(np.argmin(walks[1:]))
            if walks[k] + 0.02 < s_d:
                d, s_d = us[k], float(walks[k])
    else:
        s_d = float(walk(d[None])[0])
    if not np.isfinite(s_d):
        raise ValueError("no free place to start the push from")
    start = np.r_[centre[:2] - (s_d + gap) * d[:2], z]
    # the rod meets the surface after the gap and the clearance, then pushes push_distance
    return PushPlan(start, d, float(gap + clearance + push_distance))


def obstacle_tree(cloud_points: np.ndarray, table_height: float = 0.0) -> cKDTree:
    """KD-tree of the table-plane (x, y) of the cloud points above the table: what the rod's
    column must keep clear of."""
    pts = np.asarray(cloud_points, float).reshape(-1, 3)
    return cKDTree(pts[pts[:, 2] > table_height + 0.004][:, :2])
