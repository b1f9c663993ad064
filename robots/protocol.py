"""The Robot protocol: what a robot (simulated or real) offers the perception-action loop.

A real robot driver (for example a thin ROS client) implements `Robot`, is set up from a
config file (`RobotConfig.load`), and is wrapped in the segmentation episode the server
drives: a module with a factory

    def make_episode(scene=None, seed=0, **_):
        return robots.episodes.segmentation.RobotEpisode(MyDriver(RobotConfig.load("robot.json")),
                                           scene or "real", seed)

is named on the command line as `nudge serve --robot package.module:make_episode`.
Everything crosses this boundary as plain data (numpy arrays, frozen dataclasses), so a
driver may live in another process.

Frames and units: the robot frame (origin at the arm base on the table top, z up), metres,
radians; camera frames follow OpenCV (x right, y down, z forward); poses are 4 x 4
homogeneous transforms named `T_a_b` (pose of frame b in frame a, maps b-coordinates to a).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from robots.config import RobotConfig, ViewPose, WorkspaceConfig


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """One RGB-D image with its camera pose.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 metres along the optical axis; 0 where there is no depth.
        K: (3, 3) intrinsics, pixels.
        T_robot_camera: (4, 4) camera pose in the robot frame (from the arm's forward
            kinematics and the hand-eye calibration).
        self_mask: (H, W) bool, pixels showing the robot itself (a real driver renders its
            links from the kinematic model; the simulator reads it from the renderer).
        labels: (H, W) int32 ground-truth link index into `Observation.link_poses`, -1 for
            table/background/robot. Simulator only (evaluation, never inference); else None.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_robot_camera: np.ndarray
    self_mask: np.ndarray | None = None
    labels: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Observation:
    """The frames of one observation (several viewpoints) and, in simulation, the truth.

    Attributes:
        frames: the RGB-D frames, one per viewpoint.
        time: robot clock at the observation, seconds.
        link_poses: (L, 4, 4) pose of every rigid object link in the robot frame, or None
            (real robot). Evaluation only.
        link_object: (L,) int64, the object index each link belongs to (an articulated
            object has several links, one object), or None.
        object_names: the catalogue names of the objects, or None.
    """

    frames: tuple[RGBDFrame, ...]
    time: float = 0.0
    link_poses: np.ndarray | None = None
    link_object: np.ndarray | None = None
    object_names: tuple[str, ...] | None = None


StopReason = Literal["done", "force", "contact", "stopped", "unreachable"]


@dataclass(frozen=True)
class PushResult:
    """What happened during a push.

    Attributes:
        reason: "done" (full distance), "force" (contact force above the limit), "contact"
            (the rod met something while descending to the start), "stopped" (latched stop),
            "unreachable" (inverse kinematics could not follow the path).
        travelled: distance the rod tip moved along the push direction, metres.
        max_force: largest contact force seen on the rod, newtons.
        seconds: robot time the push took, seconds.
    """

    reason: StopReason
    travelled: float
    max_force: float
    seconds: float


@dataclass(frozen=True, eq=False)
class RobotState:
    """Proprioception.

    Attributes:
        joint_positions: (J,) radians.
        T_robot_flange: (4, 4) flange pose.
        rod_tip: (3,) rod tip position, robot frame, metres.
        stopped: True while the latched stop is set.
        holding: name of the object in the hand, or None.
    """

    joint_positions: np.ndarray
    T_robot_flange: np.ndarray
    rod_tip: np.ndarray
    stopped: bool
    holding: str | None = None
    extra: dict = field(default_factory=dict)


@runtime_checkable
class Robot(Protocol):
    """A robot that observes a tabletop, pushes with a rod and turns an object in its hand.

    Safety contract: `push` checks the whole rod path against `workspace` first and raises
    ValueError (changing nothing) when any of it lies outside; it stops on its own when the
    contact force exceeds `config.max_force`; `stop()` halts any motion at once, may be called
    from any thread, and stays latched (every motion raises RuntimeError) until
    `reset_stop()`.
    """

    @property
    def config(self) -> RobotConfig:
        """The configuration the robot was set up with."""
        ...

    @property
    def workspace(self) -> WorkspaceConfig:
        """Limits of the rod's motion (robot frame)."""
        ...

    def observe(self, views: Sequence[ViewPose] | None = None) -> Observation:
        """Move the eye-in-hand camera through `views` (default `config.views`) and take
        one RGB-D frame at each."""
        ...

    def push(
        self, start: np.ndarray, direction: np.ndarray, distance: float | None = None
    ) -> PushResult:
        """Push with the rod tip: descend vertically from `config.approach_height` above
        `start` (3,) metres, robot frame, a free point beside the object; move `distance`
        metres (default `config.push_distance` plus the caller's clearance) along `direction`
        (a unit vector in the table plane; its z part is dropped); retract upwards.

        Raises ValueError (nothing moves) if any of the path leaves the workspace or the
        direction has no horizontal part, RuntimeError while the stop is latched."""
        ...

    def stop(self) -> None:
        """Latched stop: halt now (the push under way included) and refuse motion."""
        ...

    def reset_stop(self) -> None:
        """Release the latched stop."""
        ...

    def state(self) -> RobotState:
        """Joint positions, flange pose, rod tip, stop and holding flags."""
        ...

    # In-hand object handling (the recognition loop).
    def hold(self, object_name: str) -> None:
        """Take the named object into the hand (in simulation it is placed there; a real
        robot may wait for an operator hand-over). ValueError if unknown."""
        ...

    def rotate_held(self, elevation_deg: float, azimuth_deg: float) -> tuple[float, float]:
        """Turn the held object so that the camera sees it from viewpoint (elevation,
        azimuth) on the object's view sphere, degrees; returns the viewpoint actually reached
        (proprioception, with the robot's own error)."""
        ...

    def view_held(self) -> RGBDFrame:
        """One RGB-D frame of the held object against the robot's background."""
        ...

    def release(self) -> None:
        """Put the held object down (or back) and free the hand."""
        ...
