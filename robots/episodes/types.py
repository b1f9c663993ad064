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
    (C, 4, 4) T_robot_camera of the latest observation's views.

    For display only (empty when the episode does not know them): joint_names (J,) and
    joints (J,) radians, the arm's posture to draw (at the end of the push stroke after a
    push, else at the last view of the observation); T_robot_base (4, 4) the arm's base;
    table (5,) the table top [x_min, x_max, y_min, y_max, z] metres."""

    centres: np.ndarray
    normals: np.ndarray
    found: np.ndarray
    plans: tuple[PlannedPush | None, ...]
    clouds: tuple[np.ndarray, ...] = ()
    cameras: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    joint_names: tuple[str, ...] = ()
    joints: np.ndarray = field(default_factory=lambda: np.zeros(0))
    T_robot_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    table: np.ndarray = field(default_factory=lambda: np.zeros(0))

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
                "cameras": _floats(self.cameras),
                "arm": {"joint_names": list(self.joint_names), "joints": _floats(self.joints),
                        "T_robot_base": _floats(self.T_robot_base)},
                "table": _floats(self.table)}

    @classmethod
    def from_geometry_json(cls, obj: dict[str, Any]) -> PartsView:
        """The inverse of `geometry_json` (views stored before the display fields load with
        them empty)."""
        plans = tuple(None if p is None else PlannedPush.from_json(i, p)
                      for i, p in enumerate(obj["plans"]))
        arm = obj.get("arm") or {}
        names = tuple(str(n) for n in arm.get("joint_names") or ())
        joints = np.asarray(arm.get("joints") or [], float).reshape(-1)
        if len(joints) != len(names):
            names, joints = (), np.zeros(0)
        return cls(np.asarray(obj["centres"], float).reshape(-1, 3),
                   np.asarray(obj["normals"], float).reshape(-1, 3),
                   np.asarray(obj["found"], bool), plans, (),
                   np.asarray(obj.get("cameras") or np.zeros((0, 4, 4)), float).reshape(-1, 4, 4),
                   names, joints,
                   np.asarray(arm.get("T_robot_base") or np.eye(4), float).reshape(4, 4),
                   np.asarray(obj.get("table") or [], float).reshape(-1))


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
    `probabilities` (K,) over `objects`, `entropy` in nats; `knn`: the vision-only kNN
    baseline's guess on the same views (object name, its probability), or None."""

    objects: tuple[str, ...]
    viewpoint: np.ndarray
    probabilities: np.ndarray
    entropy: float
    knn: tuple[str, float] | None = None

    def to_json(self) -> dict[str, Any]:
        p = np.nan_to_num(np.asarray(self.probabilities, float), nan=0.0)
        out: dict[str, Any] = {"viewpoint": _floats(self.viewpoint), "probabilities": p.tolist(),
                               "entropy": float(self.entropy) if np.isfinite(self.entropy) else None}
        if self.knn is not None:
            out["knn"] = {"object": self.knn[0], "probability": float(self.knn[1])}
        return out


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


@dataclass(frozen=True, eq=False)
class HeldPanel:
    """One piece of the held object for display, in the object frame: shape "box" or
    "cylinder" (about z; radius half_extents[0], half height half_extents[2]), centre (3,)
    and half_extents (3,) metres, yaw about z radians, rgb in [0, 1]."""

    shape: str
    centre: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    yaw: float
    rgb: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class InHandScene:
    """The in-hand set-up for display (the set-up's world frame: the wrist pivot at the
    origin, metres; camera frames OpenCV axes).

    object: the held object's name ("" if none is held); panels: its pieces;
    T_world_object, T_world_hand, T_world_camera (4, 4); fov_deg: the camera's vertical field
    of view; raster_viewpoints (C, 2) [elevation (polar), azimuth] degrees in the hand frame
    and raster_entropy (C,) nats: the expected entropy of P(object) after turning there
    (Eq. 17-20), empty when the episode does not compute it."""

    object: str
    panels: tuple[HeldPanel, ...]
    T_world_object: np.ndarray
    T_world_hand: np.ndarray
    T_world_camera: np.ndarray
    fov_deg: float
    raster_viewpoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    raster_entropy: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def to_json(self) -> dict[str, Any]:
        return {"object": self.object,
                "panels": [{"shape": p.shape, "centre": list(p.centre),
                            "half_extents": list(p.half_extents), "yaw": float(p.yaw),
                            "rgb": list(p.rgb)} for p in self.panels],
                "T_world_object": _floats(self.T_world_object),
                "T_world_hand": _floats(self.T_world_hand),
                "T_world_camera": _floats(self.T_world_camera),
                "fov_deg": float(self.fov_deg),
                "raster": {"viewpoints": _floats(self.raster_viewpoints),
                           "expected_entropy": _floats(self.raster_entropy)}}
