"""Rigid fits of a kept surface onto the current cloud: the tracker's geometric fallback.

Plain objects (a moulded plastic part, an untextured mesh) give SIFT few key points, too few
for the RANSAC fit of Sec. III-B. Their surface is still there to be seen. A kept surface
(points where the part or its segment was, and their colours) is registered on the current
cloud from a few starting guesses by point-to-plane ICP, and the best registration is
accepted by the rule of the key point fit: at least max(`min_inliers`, `inlier_fraction` *
K) of its K points are inliers, here a point that lands within `threshold` of a current
point of about its colour (or, for a print turned to another place on the same shape, of
about the same colours on average). An accepted fit must also be unambiguous: a different
registration (its centroid more than `distinct` away) that explains nearly as many points
(`ambiguity` of the best count) means the surface alone cannot say where it went (a flat
face slid along itself, two alike objects).

Frames: robot frame, metres; a transform maps q = R p + t.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from core.parts.ransac import fit_rigid


@dataclass(frozen=True)
class SurfaceFitConfig:
    """Settings of `fit_surface` (metres; colours as mean absolute RGB difference, 0-255).

    Attributes:
        threshold: an inlier lands within this of a current point (RANSAC's 1 cm).
        colour: ... whose colour differs by at most this.
        min_inliers, inlier_fraction: accept at >= max(min_inliers, inlier_fraction * K).
        gates: the correspondence gate of each ICP round (coarse to fine); its length is the
            number of rounds.
        damping: Levenberg damping of the 6 x 6 point-to-plane system (a flat surface leaves
            its in-plane motion unconstrained; damping keeps that motion small instead of
            arbitrary).
        distinct, ambiguity: a second registration whose centroid lies more than `distinct`
            from the best one's and that has at least `ambiguity` times its inliers makes the
            fit ambiguous (rejected).
        max_points: the kept surface is thinned to at most this many points.
        near_tie: of the registrations with at least this share of the best one's inliers
            (and a mean inlier distance within 1 mm of the closest of them), the one that
            moves the surface's centroid least is taken.
        max_starts: ICP refines at most this many starting guesses, those that bring most
            points near the target (after dropping near-duplicates).
        whole_colour: when no registration has enough points that agree in colour one by
            one, those that land on the target are its inliers if their mean colour differs
            from the target's there by at most this (a print turned out of place; 0: off).
    """

    threshold: float = 0.01
    colour: float = 40.0
    min_inliers: int = 6
    inlier_fraction: float = 0.6
    gates: tuple[float, ...] = (0.04, 0.03, 0.02, 0.015, 0.01, 0.008, 0.006, 0.006)
    damping: float = 1e-4
    distinct: float = 0.02
    ambiguity: float = 0.9
    max_points: int = 300
    whole_colour: float = 20.0
    max_starts: int = 8
    near_tie: float = 0.95

    def __post_init__(self) -> None:
        if not self.threshold > 0 or not self.colour >= 0:
            raise ValueError("surface fit threshold must be > 0 and colour >= 0")
        if not 0 < self.inlier_fraction <= 1 or self.min_inliers < 3:
            raise ValueError("surface fit inlier_fraction must be in (0, 1], min_inliers >= 3")
        if not self.gates or min(self.gates) <= 0:
            raise ValueError("surface fit gates must be positive")


@dataclass(frozen=True, eq=False)
class SurfaceFit:
    """An accepted registration q = R p + t of a kept surface.

    Attributes:
        R: (3, 3). t: (3,) metres. inliers: (K,) bool over the (thinned) surface points.
        n_inliers: their number. runner_up: inliers of the best distinct other registration
            (0 when there was none).
    """

    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    runner_up: int

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    def apply(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) points transformed."""
        return np.asarray(p) @ self.R.T + self.t


@dataclass(frozen=True, eq=False)
class Target:
    """The current cloud as a registration target.

    Attributes:
        points: (M, 3). normals: (M, 3) unit (zeros where unknown). rgb: (M, 3) uint8.
        tree: a cKDTree over `points`.
    """

    points: np.ndarray
    normals: np.ndarray
    rgb: np.ndarray
    tree: cKDTree

    @classmethod
    def of(cls, points: np.ndarray, normals: np.ndarray, rgb: np.ndarray,
           tree: cKDTree | None = None) -> Target:
        return cls(points, normals, rgb, tree if tree is not None else cKDTree(points))


def _rotation(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w (radians), Rodrigues' formula."""
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3)
    k = w / a
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)


def icp(P: np.ndarray, target: Target, R: np.ndarray, t: np.ndarray,
        config: SurfaceFitConfig) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) refined by point-to-plane ICP of (K, 3) points on the target, one round per
    gate of `config.gates` (correspondences: the nearest target point within the gate; rows
    without a target normal fall back to point-to-point)."""
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    for gate in config.gates:
        q = P @ R.T + t
        d, k = target.tree.query(q, distance_upper_bound=gate)
        ok = np.isfinite(d)
        if ok.sum() < config.min_inliers:
            break
        q, y, n = q[ok], target.points[k[ok]], target.normals[k[ok]]
        has_n = np.linalg.norm(n, axis=1) > 0.5
        if has_n.sum() < config.min_inliers:
            dR, dt = fit_rigid(q, y)
        else:
            # linearised about the centroid m (a rotation about the robot frame's origin,
            # half a metre away, would be a translation as well):
            # ((I + [w]x)(q - m) + m + v - y) . n = 0 -> [(q - m) x n, n] [w; v] = (y - q) . n
            qn, nn = q[has_n], n[has_n]
            m = qn.mean(axis=0)
            A = np.c_[np.cross(qn - m, nn), nn]
            b = np.einsum("ij,ij->i", y[has_n] - qn, nn)
            H = A.T @ A + config.damping * len(A) * np.eye(6)
            x = np.linalg.solve(H, A.T @ b)
            dR = _rotation(x[:3])
            dt = m - dR @ m + x[3:]
        R, t = dR @ R, dR @ t + dt
    return R, t


def inliers(P: np.ndarray, rgb: np.ndarray, target: Target, R: np.ndarray, t: np.ndarray,
            config: SurfaceFitConfig) -> np.ndarray:
    """(K,) bool: the points that land within `threshold` of a target point of about their
    colour (mean absolute RGB difference <= `colour`)."""
    return _landing(P, rgb, target, R, t, config)[0]


def _landing(P: np.ndarray, rgb: np.ndarray, target: Target, R: np.ndarray, t: np.ndarray,
             config: SurfaceFitConfig) -> tuple[np.ndarray, np.ndarray, bool, float]:
    """Where the points land: (K,) bool inliers of their own colour, (K,) bool landing near
    the target at all (within `threshold`), whether those near agree in colour on average
    (mean colours within `whole_colour`), and the mean distance of the inliers (metres, inf
    without)."""
    d, k = target.tree.query(P @ R.T + t, distance_upper_bound=config.threshold)
    near = np.isfinite(d)
    own = np.zeros(len(P), bool)
    whole = False
    if np.any(near):
        mine, theirs = rgb[near].astype(np.float64), target.rgb[k[near]].astype(np.float64)
        own[near] = np.abs(mine - theirs).mean(axis=1) <= config.colour
        whole = bool(np.abs(mine.mean(axis=0) - theirs.mean(axis=0)).mean()
                     <= config.whole_colour)
    return own, near, whole, float(d[own].mean()) if np.any(own) else float("inf")


def fit_surface(P: np.ndarray, rgb: np.ndarray, target: Target,
                starts: list[tuple[np.ndarray, np.ndarray]], config: SurfaceFitConfig
                ) -> SurfaceFit | None:
    """The registration of the kept surface (K, 3) points `P` with (K, 3) uint8 colours
    `rgb` on `target` that explains most of its points, from ICP started at each (R, t) of
    `starts`; None when the best one is not acceptable or is ambiguous (module docstring)."""
    P = np.asarray(P, float)
    if P.ndim != 2 or P.shape[1] != 3 or len(rgb) != len(P):
        raise ValueError("fit_surface needs (K, 3) points and (K, 3) colours")
    if len(P) > config.max_points:
        keep = np.linspace(0, len(P) - 1, config.max_points).round().astype(np.int64)
        P, rgb = P[keep], rgb[keep]
    need = max(config.min_inliers, int(np.ceil(config.inlier_fraction * len(P))))
    if len(P) < need or not starts or len(target.points) == 0:
        return None
    centroid = P.mean(axis=0)
    own: list[tuple[int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    whole: list[tuple[int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    for R0, t0 in _screen(P, target, starts, config):
        R, t = icp(P, target, R0, t0, config)
        inl, near, agree, dist = _landing(P, rgb, target, R, t, config)
        c = R @ centroid + t
        own.append((int(inl.sum()), dist, R, t, inl, c))
        if config.whole_colour > 0 and agree:
            whole.append((int(near.sum()), dist, R, t, near, c))
    # Points of their own colour decide; only when no registration has enough of them do
    # points on a shape of the same colours on average (a print turned elsewhere on it).
    found = own if max(f[0] for f in own) >= need or not whole else whole
    # Of the registrations that explain about as many points as the best (`near_tie`),
    # the one that moves the surface least: a round or plain shape fits turned in many
    # ways, and an object not pushed mostly stays where it is. Of as many, the closest.
    best_n = max(f[0] for f in found)
    top = [f for f in found if f[0] >= config.near_tie * best_n]
    # ... and as converged: within a millimetre of the closest one's mean distance
    closest = min(f[1] for f in top)
    ties = [f for f in top if f[1] <= closest + 0.001]
    ties.sort(key=lambda f: (round(float(np.linalg.norm(f[5] - centroid) / 0.005)), -f[0],
                             f[1]))
    n, _, R, t, inl, c = ties[0]
    if n < need:
        return None
    # ICP once more from there, on the fine gates: the start closest to where the surface
    # was may have been the one left furthest from convergence
    fine = dataclasses.replace(config, gates=tuple(g for g in config.gates
                                                   if g <= 2 * config.threshold / 3))
    if fine.gates:
        R2, t2 = icp(P, target, R, t, fine)
        inl2, near2, _, _ = _landing(P, rgb, target, R2, t2, config)
        n2 = int((inl2 if found is own else near2).sum())
        if n2 >= n:
            n, R, t, inl, c = n2, R2, t2, (inl2 if found is own else near2), R2 @ centroid + t2
    runner_up = max((f[0] for f in found if np.linalg.norm(f[5] - c) > config.distinct),
                    default=0)
    if runner_up >= config.ambiguity * n:
        return None
    return SurfaceFit(R, t, inl, runner_up)


def _screen(P: np.ndarray, target: Target, starts: list[tuple[np.ndarray, np.ndarray]],
            config: SurfaceFitConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """The starts worth refining: one of each group that puts the surface within 1 cm and
    5 degrees of another, and of those the `max_starts` that bring most points within the
    first gate (the rest would take ICP further than it can go; ties keep the given order)."""
    pts = P[:: max(1, len(P) // 60)]
    c = P.mean(axis=0)
    seen: set[tuple[int, ...]] = set()
    kept, score = [], []
    for R, t in starts:
        heading = np.degrees(np.arctan2(R[1, 0], R[0, 0]))
        key = (*np.round((R @ c + t) / 0.01).astype(int).tolist(), round(heading / 5.0))
        if key in seen:
            continue
        seen.add(key)
        d, _ = target.tree.query(pts @ np.asarray(R).T + t, distance_upper_bound=config.gates[0])
        kept.append((R, t))
        score.append(int(np.isfinite(d).sum()))
    order = np.argsort(-np.asarray(score), kind="stable")[: config.max_starts]
    return [kept[int(k)] for k in order]


def yaw_starts(translations: list[np.ndarray], about: np.ndarray, yaws_deg: tuple[float, ...]
               ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Starting guesses: each translation, combined with each turn about the vertical line
    through `about` (3,) (an object pushed on a table slides and turns about z)."""
    out = []
    for dt in translations:
        for a in yaws_deg:
            c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
            Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            out.append((Rz, about - Rz @ about + np.asarray(dt, float)))
    return out
