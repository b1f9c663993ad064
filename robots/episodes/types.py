"""What an episode answers: typed results, plain data (frozen dataclasses of numpy arrays and
numbers) that pickle across the robot process's pipe and convert to JSON at the server.

Frames and units: the robot frame (origin at the arm base on the table top, z up), metres.
Viewpoints are [elevation, azimuth] in degrees in the hand frame, with the elevation the polar
angle of `core.recognition.view_sphere` (0..180, 0 along the hand's z axis) and the azimuth
in [0, 360).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


def _floats(a: np.ndarray) -> list[Any]:
    return np.asarray(a, float).tolist()


@dataclass(frozen=True, eq=False)
class PlannedPush:
    """A push planned once and executed exactly as planned.

    part: the part id it is aimed at; start (3,): the rod tip before the push; direction (3,):
    unit, in the table plane; distance: how far the rod travels from `start`, metres."""

    part: int
    start: np.ndarray
    direction: np.ndarray
    distance: float

    def to_json(self) -> dict[str, Any]:
        return {"start": _floats(self.start), "direction": _floats(self.direction),
                "distance": float(self.distance)}

    @classmethod
    def from_json(cls, part: int, obj: dict[str, Any]) -> PlannedPush:
        return cls(int(part), np.asarray(obj["start"], float), np.asarray(obj["direction"], float),
                   float(obj["distance"]))


@dataclass(frozen=True, eq=False)
class FirstLook:
    """The first observation of a segmentation scene: `n_parts` parts (ids 0..N-1) first seen
    at `positions` (N, 3) metres."""

    n_parts: int
    positions: np.ndarray


@dataclass(frozen=True, eq=False)
class PartsView:
    """The parts as the latest observation shows them, and the push planned for each.

    centres (N, 3) metres; normals (N, 3) unit, outward from the visible surface; found (N,)
    bool: found in the latest observation; plans: per part the planned push into its visible
    surface, or None where none exists (not found, no free start, outside the workspace):
    "reachable" means a plan exists; clouds: N arrays (M_i, 3) float32 for display; cameras
    (C, 4, 4) T_robot_camera of the latest observation's views."""

    centres: np.ndarray
    normals: np.ndarray
    found: np.ndarray
    plans: tuple[PlannedPush | None, ...]
    clouds: tuple[np.ndarray, ...] = ()
    cameras: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))

    @property
    def n_parts(self) -> int:
        return len(self.plans)

    @property
    def reachable(self) -> np.ndarray:
        """(N,) bool: a push is planned for the part."""
        return np.array([p is not None for p in self.plans], bool)

    def geometry_json(self) -> dict[str, Any]:
        """Everything but the clouds, JSON-ready (what the server stores with a step)."""
        return {"centres": _floats(self.centres), "normals": _floats(self.normals),
                "found": np.asarray(self.found, bool).tolist(),
                "plans": [None if p is None else p.to_json() for p in self.plans],
                "cameras": _floats(self.cameras)}

    @classmethod
    def from_geometry_json(cls, obj: dict[str, Any]) -> PartsView:
        plans = tuple(None if p is None else PlannedPush.from_json(i, p)
                      for i, p in enumerate(obj["plans"]))
        return cls(np.asarray(obj["centres"], float).reshape(-1, 3),
                   np.asarray(obj["normals"], float).reshape(-1, 3),
                   np.asarray(obj["found"], bool), plans, (),
                   np.asarray(obj.get("cameras") or np.zeros((0, 4, 4)), float).reshape(-1, 4, 4))


@dataclass(frozen=True, eq=False)
class PushOutcome:
    """What one observation after a push (or a rescan: `action` None) shows.

    observed (n_parts,) int8: 1 moved, 0 still, -1 not seen (all -1 after a rescan: no push
    was made, so no part's movement is observed); n_parts: parts known now (the
    new ones, found in this observation, have the last ids); positions (n_parts, 3): where
    every part was first seen, metres."""

    action: int | None
    observed: np.ndarray
    n_parts: int
    positions: np.ndarray


@dataclass(frozen=True, eq=False)
class RecognitionBelief:
    """P(object) after a look: `objects` names, `viewpoint` (2,) reached (degrees),
    `probabilities` (K,) over `objects`, `entropy` in nats."""

    objects: tuple[str, ...]
    viewpoint: np.ndarray
    probabilities: np.ndarray
    entropy: float

    def to_json(self) -> dict[str, Any]:
        p = np.nan_to_num(np.asarray(self.probabilities, float), nan=0.0)
        return {"viewpoint": _floats(self.viewpoint), "probabilities": p.tolist(),
                "entropy": float(self.entropy) if np.isfinite(self.entropy) else None}


@dataclass(frozen=True, eq=False)
class ViewCandidate:
    """A viewpoint to turn to (2,) degrees and the planner's score for it (expected entropy
    reduction in nats, or the variance criterion)."""

    viewpoint: np.ndarray
    gain: float


@dataclass(frozen=True, eq=False)
class Particles:
    """Particles for display: viewpoints (P, 2) degrees, objects (P,) index into the belief's
    `objects`, weights (P,) summing to 1."""

    viewpoints: np.ndarray
    objects: np.ndarray
    weights: np.ndarray
