"""Robot configuration: frozen dataclasses, loadable from a JSON config file.

Frames: the *robot frame* has its origin at the arm's base on the table top, x pointing away
from the robot over the table, z up; all lengths are metres, angles radians unless a name says
`_deg`. The camera frame follows OpenCV: x right, y down, z along the optical axis.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole RGB-D camera.

    Attributes:
        width, height: image size in pixels.
        fov_y_deg: vertical field of view, degrees.
        near, far: depth range, metres (pixels beyond `far` read as no depth).
    """

    width: int = 640
    height: int = 480
    fov_y_deg: float = 58.0
    near: float = 0.05
    far: float = 2.0

    def intrinsics(self) -> np.ndarray:
        """(3, 3) K: fx = fy, principal point at the image centre (pixel units)."""
        f = 0.5 * self.height / np.tan(0.5 * np.deg2rad(self.fov_y_deg))
        return np.array(
            [[f, 0.0, 0.5 * self.width], [0.0, f, 0.5 * self.height], [0.0, 0.0, 1.0]]
        )


@dataclass(frozen=True)
class WorkspaceConfig:
    """Where the push rod may go: an axis-aligned box in the robot frame, cut by a reach radius.

    Attributes:
        x, y, z: (min, max) metres in the robot frame.
        reach: maximum horizontal distance from the base axis, metres.
    """

    x: tuple[float, float] = (0.30, 0.85)
    y: tuple[float, float] = (-0.40, 0.40)
    z: tuple[float, float] = (0.005, 0.40)
    reach: float = 0.78

    def contains(self, point_robot: np.ndarray) -> bool:
        """True if the (3,) point (robot frame, metres) lies inside the workspace."""
        p = np.asarray(point_robot, dtype=float).reshape(3)
        return bool(
            self.x[0] <= p[0] <= self.x[1]
            and self.y[0] <= p[1] <= self.y[1]
            and self.z[0] <= p[2] <= self.z[1]
            and np.hypot(p[0], p[1]) <= self.reach
        )

    def contains_many(self, points_robot: np.ndarray) -> np.ndarray:
        """(M,) bool for (M, 3) points."""
        p = np.asarray(points_robot, dtype=float).reshape(-1, 3)
        return (
            (p[:, 0] >= self.x[0]) & (p[:, 0] <= self.x[1])
            & (p[:, 1] >= self.y[0]) & (p[:, 1] <= self.y[1])
            & (p[:, 2] >= self.z[0]) & (p[:, 2] <= self.z[1])
            & (np.hypot(p[:, 0], p[:, 1]) <= self.reach)
        )


@dataclass(frozen=True)
class ViewPose:
    """One observation viewpoint: the camera at `eye` looking at `target` (robot frame, m)."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]


def _default_views() -> tuple[ViewPose, ...]:
    # Three views of the scene centre from the robot's side, 55 degrees elevation, 0.5 m
    # away: the paper observed from three viewpoints after every push (Sec. IV-A).
    target = np.array([0.58, 0.0, 0.04])
    out = []
    for az_deg in (180.0, 135.0, 225.0):
        az, el = np.deg2rad(az_deg), np.deg2rad(55.0)
        d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        eye = target + 0.5 * d
        out.append(ViewPose(tuple(map(float, eye)), tuple(map(float, target))))
    return tuple(out)


def _default_hand_eye() -> tuple[tuple[float, ...], ...]:
    # Camera 7 cm beside the rod axis on the flange, looking along the flange z axis.
    T = np.eye(4)
    T[:3, 3] = (0.07, 0.0, 0.05)
    return tuple(tuple(map(float, r)) for r in T)


@dataclass(frozen=True)
class RobotConfig:
    """Everything a robot needs to be set up: sensors, calibration, table and limits.

    Attributes:
        camera: the eye-in-hand camera.
        T_flange_camera: (4, 4) hand-eye transform, camera pose in the flange frame.
        table_height: z of the table top in the robot frame, metres (the known plane).
        table_x, table_y: table-top extent (min, max) in the robot frame, metres.
        workspace: limits for push points and rod motion.
        views: viewpoints of one observation (>= 3 as the paper).
        push_speed: rod tip speed during a push, m/s.
        max_force: contact force on the rod that stops a push, newtons.
        push_distance: default push length past the contact point, metres (paper: ~6 cm).
        approach_height: clearance above the push start before descending, metres.
        rod_length, rod_radius: the push rod, metres.
        settle_seconds: simulated time to let objects come to rest after a push.
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    T_flange_camera: tuple[tuple[float, ...], ...] = field(default_factory=_default_hand_eye)
    table_height: float = 0.0
    table_x: tuple[float, float] = (0.15, 1.15)
    table_y: tuple[float, float] = (-0.6, 0.6)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    views: tuple[ViewPose, ...] = field(default_factory=_default_views)
    push_speed: float = 0.25
    max_force: float = 80.0
    push_distance: float = 0.06
    approach_height: float = 0.06
    rod_length: float = 0.18
    rod_radius: float = 0.008
    settle_seconds: float = 0.4

    def __post_init__(self) -> None:
        T = np.asarray(self.T_flange_camera, dtype=float)
        if T.shape != (4, 4) or not np.allclose(T[3], (0, 0, 0, 1)):
            raise ValueError("T_flange_camera must be a 4 x 4 homogeneous transform")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise ValueError("T_flange_camera rotation is not orthonormal")
        if len(self.views) < 1:
            raise ValueError("at least one view is needed")
        if self.push_speed <= 0 or self.max_force <= 0 or self.push_distance <= 0:
            raise ValueError("push_speed, max_force and push_distance must be positive")

    @property
    def hand_eye(self) -> np.ndarray:
        """(4, 4) T_flange_camera as an array."""
        return np.asarray(self.T_flange_camera, dtype=float)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (the config file's format)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, obj: dict[str, Any]) -> RobotConfig:
        """Build from a dict as written by `to_dict`; unknown keys are an error."""
        if not isinstance(obj, dict):
            raise ValueError("robot config must be a JSON object")
        known = {f.name for f in fields(cls)}
        unknown = set(obj) - known
        if unknown:
            raise ValueError(f"unknown robot config keys: {sorted(unknown)}")
        kw: dict[str, Any] = {}
        for k, v in obj.items():
            if k == "camera":
                kw[k] = CameraConfig(**v)
            elif k == "workspace":
                kw[k] = WorkspaceConfig(**{a: tuple(b) if isinstance(b, list) else b
                                           for a, b in v.items()})
            elif k == "views":
                kw[k] = tuple(ViewPose(tuple(x["eye"]), tuple(x["target"])) for x in v)
            elif k == "T_flange_camera":
                kw[k] = tuple(tuple(float(a) for a in row) for row in v)
            elif isinstance(v, list):
                kw[k] = tuple(v)
            else:
                kw[k] = v
        try:
            return cls(**kw)
        except TypeError as exc:
            raise ValueError(f"bad robot config: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> RobotConfig:
        """Read a JSON config file."""
        try:
            obj = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc.msg})") from None
        return cls.from_dict(obj)

    def dump(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2), encoding="utf-8")

    def with_camera(self, **changes: Any) -> RobotConfig:
        """A copy with some camera fields changed (e.g. a smaller image for tests)."""
        return replace(self, camera=replace(self.camera, **changes))
