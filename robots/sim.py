"""The pybullet robot: a KUKA iiwa with an eye-in-hand RGB-D camera and a push rod.

Task description: a table with catalogue objects (`robots.scene`); the arm observes from the
configured viewpoints (the camera pose comes from forward kinematics and the hand-eye
transform, as on a real robot) and pushes with a rod fixed to its flange, moved by inverse
kinematics under real physics (240 Hz). Success conditions belong to the caller.

pybullet conventions (xyzw quaternions, OpenGL view matrices, z-buffer depth, packed
segmentation values) are converted here, at the edge. Each robot holds its own physics client
(DIRECT mode) and renders with TinyRenderer on the CPU.
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from robots.arm_model import iiwa_rod_urdf
from robots.catalogue import ObjectSpec, texture, write_assets
from robots.config import RobotConfig, ViewPose, WorkspaceConfig
from robots.protocol import Observation, PushResult, RGBDFrame, RobotState
from robots.scene import SCENES, Placement, SceneSpec, generate_scene

_DT = 1.0 / 240.0
_HOME = (0.0, 0.5, 0.0, -1.6, 0.0, 1.05, 0.0)


def _quat_xyzw_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """pybullet's xyzw quaternion of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return float(x), float(y), float(z), float(w)


def _pose(pos: Sequence[float], quat_xyzw: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)
    T[:3, 3] = pos
    return T


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) T_robot_camera (OpenCV axes) of a camera at `eye` looking at `target`, image
    up roughly along +z."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, (0.0, 0.0, 1.0))
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.c_[x, y, z]
    T[:3, 3] = eye
    return T


class PybulletRobot:
    """The simulated robot (implements `robots.protocol.Robot`).

    Args:
        config: robot configuration (default `RobotConfig()`).
        scene: a scene name of `robots.scene.SCENES` or a `SceneSpec`.
        seed: seed of the scene (ignored when `scene` is a SceneSpec).

    Randomisations: only the scene (from the seed); physics and rendering are deterministic,
    so the same seed gives the same scene and the same outcome of the same push.
    """

    FLANGE_LINK = 6
    ROD_LINK = 7
    TIP_LINK = 8

    def __init__(self, config: RobotConfig | None = None, scene: SceneSpec | str = "cluster4",
                 seed: int = 0) -> None:
        self._config = config or RobotConfig()
        self._stop = threading.Event()
        self._tmp = tempfile.TemporaryDirectory(prefix="nudge-sim-")
        self._assets = Path(self._tmp.name)
        self._cid = pb.connect(pb.DIRECT)
        self._textures: dict[str, list[int]] = {}
        self._meshes: dict[str, tuple[Path, list[Path]]] = {}
        self._time = 0.0
        self.scene = scene if isinstance(scene, SceneSpec) else generate_scene(scene, seed)
        self._next_operator_move = 0
        self._build()

    # ---- construction -------------------------------------------------------------------

    def _build(self) -> None:
        c = self._cid
        pb.resetSimulation(physicsClientId=c)
        self._textures.clear()
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(_DT, physicsClientId=c)
        pb.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        cfg = self._config
        tx, ty = cfg.table_x, cfg.table_y
        half = [(tx[1] - tx[0]) / 2, (ty[1] - ty[0]) / 2, 0.02]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half,
                                   rgbaColor=[0.55, 0.55, 0.55, 1], physicsClientId=c)
        self._table = pb.createMultiBody(
            0, col, vis, [(tx[0] + tx[1]) / 2, (ty[0] + ty[1]) / 2, cfg.table_height - 0.02],
            physicsClientId=c)
        pb.changeDynamics(self._table, -1, lateralFriction=0.5, physicsClientId=c)
        urdf = iiwa_rod_urdf(self._assets, cfg.rod_length, cfg.rod_radius)
        self._arm = pb.loadURDF(str(urdf), [0, 0, cfg.table_height], useFixedBase=True,
                                flags=pb.URDF_USE_SELF_COLLISION * 0, physicsClientId=c)
        self._joints = list(range(7))
        info = [pb.getJointInfo(self._arm, j, physicsClientId=c) for j in self._joints]
        self._lower = np.array([i[8] for i in info])
        self._upper = np.array([i[9] for i in info])
        self._set_joints(np.array(_HOME))
        self._posture = np.array(_HOME)  # for display: see `display_joints`
        self._bodies: list[int] = []
        self._links: list[tuple[int, int, int]] = []  # (object index, body, link) per link
        for k, placement in enumerate(self.scene.objects):
            body = self._spawn(placement.shape(), placement)
            self._bodies.append(body)
            n = pb.getNumJoints(body, physicsClientId=c)
            for link in range(-1, n):
                self._links.append((k, body, link))
        self._link_index = {(b, lk): i for i, (_, b, lk) in enumerate(self._links)}
        self._settle_to_rest()

    def _texture(self, obj: ObjectSpec, link: int = -1) -> int:
        """The texture of one link of the object (-1 the base; every link has its own)."""
        if obj.name not in self._meshes:
            self._meshes[obj.name] = write_assets(obj, self._assets)
        if obj.name not in self._textures:
            self._textures[obj.name] = [pb.loadTexture(str(p), physicsClientId=self._cid)
                                        for p in self._meshes[obj.name][1]]
        return self._textures[obj.name][link + 1]

    def _shapes(self, obj: ObjectSpec) -> tuple[int, int]:
        c = self._cid
        tex = self._texture(obj)
        del tex
        mesh = self._meshes[obj.name][0]
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=str(mesh), physicsClientId=c)
        if obj.kind in ("box", "train", "chain"):
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[s / 2 for s in obj.size],
                                          physicsClientId=c)
        elif obj.kind == "cylinder":
            col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=obj.size[0],
                                          height=obj.size[1], physicsClientId=c)
        else:
            col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=obj.size[0], physicsClientId=c)
        return col, vis

    def _spawn_model(self, p: Placement) -> int:
        """A user's model (`robots.scene.Model`) resting on the table with its footprint's
        centre at (p.x, p.y) and yaw p.yaw, textured as the scene file says."""
        from robots.model_bounds import spawn_model

        m = p.model
        assert m is not None
        _, _, _, dx, dy, z_bottom = m.box
        c, si = np.cos(p.yaw), np.sin(p.yaw)
        origin = [p.x - (c * dx - si * dy), p.y - (si * dx + c * dy),
                  self._config.table_height - z_bottom + 0.001]
        quat = pb.getQuaternionFromEuler([0, 0, p.yaw])
        body = spawn_model(pb, self._cid, m.kind, m.path, m.scale, m.mass, origin, list(quat))
        if body < 0:
            raise RuntimeError(f"pybullet could not load {m.path}")
        if m.texture != "none":
            for lk in range(-1, pb.getNumJoints(body, physicsClientId=self._cid)):
                key = f"{p.name}#{lk}"
                if key not in self._textures:
                    if m.texture == "auto":
                        # the catalogue's seeded print (shows on models with texture coordinates)
                        img = texture(p.shape(), 256, lk + 1)
                        path = self._assets / f"{key.replace('#', '_')}.png"
                        import cv2

                        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                    else:
                        path = Path(m.texture)
                    self._textures[key] = [pb.loadTexture(str(path), physicsClientId=self._cid)]
                pb.changeVisualShape(body, lk, textureUniqueId=self._textures[key][0],
                                     rgbaColor=[1, 1, 1, 1], physicsClientId=self._cid)
        return body

    def _spawn(self, obj: ObjectSpec, p: Placement) -> int:
        if p.model is not None:
            return self._spawn_model(p)
        c = self._cid
        col, vis = self._shapes(obj)
        z = self._config.table_height + obj.height / 2 + 0.001
        quat = pb.getQuaternionFromEuler([0, 0, p.yaw])
        if obj.kind in ("train", "chain"):
            sx = obj.size[0]
            gap = 0.012
            length = obj.footprint[0]
            offset = -(length / 2 - sx / 2)
            base = np.array([p.x + offset * np.cos(p.yaw), p.y + offset * np.sin(p.yaw), z])
            n = obj.links - 1
            hinge = sx / 2 + gap / 2
            body = pb.createMultiBody(
                obj.mass, col, vis, base.tolist(), quat,
                linkMasses=[obj.mass] * n, linkCollisionShapeIndices=[col] * n,
                linkVisualShapeIndices=[vis] * n,
                linkPositions=[[hinge, 0, 0]] + [[2 * hinge, 0, 0]] * (n - 1),
                linkOrientations=[[0, 0, 0, 1]] * n,
                linkInertialFramePositions=[[hinge, 0, 0]] * n,
                linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
                linkParentIndices=list(range(n)),
                linkJointTypes=[pb.JOINT_REVOLUTE] * n,
                linkJointAxis=[[0, 0, 1]] * n, physicsClientId=c)
            # The visual/collision shapes sit at the link's inertial frame, half a wagon
            # beyond its hinge.
            for j in range(n):
                if obj.kind == "train":
                    # A train's couplings swing freely within +-50 degrees.
                    pb.setJointMotorControl2(body, j, pb.VELOCITY_CONTROL, force=0.01,
                                             physicsClientId=c)
                    pb.changeDynamics(body, j, jointLowerLimit=-0.9, jointUpperLimit=0.9,
                                      physicsClientId=c)
                else:
                    # The caterpillar is soft: weak springs pull it back straight.
                    pb.setJointMotorControl2(body, j, pb.POSITION_CONTROL, targetPosition=0.0,
                                             force=0.15, positionGain=0.05, physicsClientId=c)
                    pb.changeDynamics(body, j, jointLowerLimit=-0.6, jointUpperLimit=0.6,
                                      physicsClientId=c)
            links = range(-1, n)
        else:
            body = pb.createMultiBody(obj.mass, col, vis, [p.x, p.y, z], quat, physicsClientId=c)
            links = range(-1, 0)
        for lk in links:
            pb.changeVisualShape(body, lk, textureUniqueId=self._texture(obj, lk),
                                 rgbaColor=[1, 1, 1, 1], physicsClientId=c)
            pb.changeDynamics(body, lk, lateralFriction=obj.friction,
                              rollingFriction=obj.rolling_friction,
                              spinningFriction=obj.rolling_friction, physicsClientId=c)
        return body

    # ---- the protocol ---------------------------------------------------------------------

    @property
    def config(self) -> RobotConfig:
        return self._config

    @property
    def workspace(self) -> WorkspaceConfig:
        return self._config.workspace

    @property
    def client_id(self) -> int:
        """The pybullet physics client of this robot."""
        return self._cid

    def close(self) -> None:
        """Disconnect from pybullet and remove the generated assets."""
        if self._cid >= 0:
            pb.disconnect(physicsClientId=self._cid)
            self._cid = -1
        self._tmp.cleanup()

    def __enter__(self) -> PybulletRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self, seed: int | None = None, scene: str | None = None) -> None:
        """Rebuild the scene (the same seed gives the same scene; a scene from a file is
        rebuilt as it is); clears the stop."""
        built_in = scene is not None or (seed is not None and self.scene.name in SCENES)
        if built_in:
            self.scene = generate_scene(scene or self.scene.name,
                                        self.scene.seed if seed is None else seed)
        self._stop.clear()
        self._time = 0.0
        self._next_operator_move = 0
        self._build()

    def observe(self, views: Sequence[ViewPose] | None = None) -> Observation:
        """Take one RGB-D frame from each view (default `config.views`)."""
        self._check_stop()
        frames = tuple(self._frame(v) for v in (views or self._config.views))
        self._set_joints(np.array(_HOME))
        return Observation(frames, self._time, self.link_poses(),
                           np.array([k for k, _, _ in self._links], np.int64),
                           tuple(p.name for p in self.scene.objects))

    def _frame(self, view: ViewPose) -> RGBDFrame:
        cfg = self._config
        T_robot_camera_goal = look_at(np.array(view.eye), np.array(view.target))
        T_robot_flange_goal = T_robot_camera_goal @ np.linalg.inv(cfg.hand_eye)
        q = self._ik(self.FLANGE_LINK, T_robot_flange_goal[:3, 3], T_robot_flange_goal[:3, :3])
        self._set_joints(q)
        self._posture = q.copy()
        T_robot_camera = self.flange_pose() @ cfg.hand_eye
        return self.render(T_robot_camera)

    def render(self, T_robot_camera: np.ndarray) -> RGBDFrame:
        """Render an RGB-D frame from a camera pose (OpenCV axes, robot frame)."""
        cam = self._config.camera
        T_gl = T_robot_camera @ np.diag([1.0, -1.0, -1.0, 1.0])
        view = np.linalg.inv(T_gl).flatten(order="F").tolist()
        proj = pb.computeProjectionMatrixFOV(cam.fov_y_deg, cam.width / cam.height, cam.near,
                                             cam.far, physicsClientId=self._cid)
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            cam.width, cam.height, view, proj, renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            lightDirection=[0.4, -0.3, 1.0], shadow=0, physicsClientId=self._cid)
        rgb = np.asarray(rgba, np.uint8).reshape(cam.height, cam.width, 4)[:, :, :3].copy()
        zbuf = np.asarray(zbuf, np.float64).reshape(cam.height, cam.width)
        depth = cam.far * cam.near / (cam.far - (cam.far - cam.near) * zbuf)
        depth[zbuf >= 1.0 - 1e-7] = 0.0
        seg = np.asarray(seg, np.int64).reshape(cam.height, cam.width)
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        link = np.where(seg >= 0, (seg >> 24) - 1, -2)
        labels = np.full(seg.shape, -1, np.int32)
        for i, (_, b, lk) in enumerate(self._links):
            labels[(body == b) & (link == lk)] = i
        return RGBDFrame(rgb, depth.astype(np.float32), cam.intrinsics(), T_robot_camera,
                         self_mask=body == self._arm, labels=labels)

    def push(self, start: np.ndarray, direction: np.ndarray,
             distance: float | None = None) -> PushResult:
        """See `robots.protocol.Robot.push`."""
        cfg = self._config
        start = np.asarray(start, float).reshape(-1)
        d = np.asarray(direction, float).reshape(-1)
        if start.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(start))
                                                          and np.all(np.isfinite(d))):
            raise ValueError("push start and direction must be 3 finite numbers each")
        d = np.array([d[0], d[1], 0.0])
        if np.linalg.norm(d) < 1e-3:
            raise ValueError("push direction has no horizontal part")
        d /= np.linalg.norm(d)
        dist = cfg.push_distance if distance is None else float(distance)
        if not (0 < dist <= 0.3):
            raise ValueError(f"push distance {dist} m outside (0, 0.3]")
        up = np.array([0.0, 0.0, cfg.approach_height])
        end = start + dist * d
        for name, q in (("start", start), ("end", end), ("approach", start + up),
                        ("retract", end + up)):
            if not cfg.workspace.contains(q):
                raise ValueError(f"push {name} point {np.round(q, 3).tolist()} is outside "
                                 "the workspace")
        self._check_stop()
        t0 = self._time
        R_down = np.diag([1.0, -1.0, -1.0])  # rod (flange z) pointing down
        self._set_joints(self._ik(self.TIP_LINK, start + up, R_down, iters=6))
        seg = self._move_line(start + up, start, R_down, 0.2, stop_on="contact")
        travelled, fmax, reason = 0.0, seg[1], seg[0]
        if reason == "done":
            reason, fmax2, travelled = self._push_line(start, end, R_down)
            fmax = max(fmax, fmax2)
        here = self.tip_position()
        self._posture = self.joint_positions()
        if not self._stop.is_set():
            self._move_line(here, here + up, R_down, 0.3, stop_on=None)
            self._settle(cfg.settle_seconds)
            self._set_joints(np.array(_HOME))
        return PushResult(reason, travelled, fmax, self._time - t0)

    def _contact_force(self) -> float:
        pts = pb.getContactPoints(bodyA=self._arm, physicsClientId=self._cid)
        return float(sum(p[9] for p in pts if p[2] != self._arm))

    def _move_line(self, a: np.ndarray, b: np.ndarray, R: np.ndarray, speed: float,
                   stop_on: str | None) -> tuple[str, float]:
        n = max(1, int(np.linalg.norm(b - a) / speed / _DT))
        fmax = 0.0
        for i in range(1, n + 1):
            if self._stop.is_set():
                return "stopped", fmax
            self._drive(a + (b - a) * i / n, R)
            f = self._contact_force()
            fmax = max(fmax, f)
            if stop_on == "contact" and f > 2.0:
                return "contact", fmax
        return "done", fmax

    def _push_line(self, a: np.ndarray, b: np.ndarray, R: np.ndarray) -> tuple[str, float, float]:
        cfg = self._config
        n = max(1, int(np.linalg.norm(b - a) / cfg.push_speed / _DT))
        fmax = 0.0
        d = (b - a) / np.linalg.norm(b - a)
        for i in range(1, n + 1):
            if self._stop.is_set():
                return "stopped", fmax, float(np.dot(self.tip_position() - a, d))
            self._drive(a + (b - a) * i / n, R)
            f = self._contact_force()
            fmax = max(fmax, f)
            if f > cfg.max_force:
                return "force", fmax, float(np.dot(self.tip_position() - a, d))
        for _ in range(12):  # let the arm catch up with the last target
            self._drive(b, R)
        return "done", fmax, float(np.dot(self.tip_position() - a, d))

    def _drive(self, tip: np.ndarray, R: np.ndarray) -> None:
        q = pb.calculateInverseKinematics(
            self._arm, self.TIP_LINK, tip.tolist(), list(_quat_xyzw_from_matrix(R)),
            lowerLimits=self._lower.tolist(), upperLimits=self._upper.tolist(),
            jointRanges=(self._upper - self._lower).tolist(), restPoses=list(_HOME),
            maxNumIterations=20, physicsClientId=self._cid)
        pb.setJointMotorControlArray(self._arm, self._joints, pb.POSITION_CONTROL,
                                     targetPositions=q[:7], forces=[300.0] * 7,
                                     positionGains=[0.3] * 7, physicsClientId=self._cid)
        self._step()

    def _step(self) -> None:
        pb.stepSimulation(physicsClientId=self._cid)
        self._time += _DT

    def _settle_to_rest(self) -> None:
        """Settle half a second, then on in 0.1 s steps (at most 2.5 s more) until at rest.

        A model that rocks or rolls (the duck at 0.8 rad/s, a ball) still moves after half a
        second: the first observation would catch it mid-swing and the first push would see
        it "moved". Catalogue scenes are at rest by then (under 3 mm/s and 0.05 rad/s on 110
        benchmark scenes), so they take no extra step."""
        self._settle(0.5)
        for _ in range(25):
            if self._at_rest():
                break
            self._settle(0.1)

    def _at_rest(self, speed: float = 0.01, turn: float = 0.1) -> bool:
        """Whether every object moves slower than `speed` m/s and turns slower than `turn`
        rad/s."""
        for body in self._bodies:
            v, w = pb.getBaseVelocity(body, physicsClientId=self._cid)
            if np.linalg.norm(v) > speed or np.linalg.norm(w) > turn:
                return False
        return True

    def _settle(self, seconds: float) -> None:
        q = self.joint_positions()
        pb.setJointMotorControlArray(self._arm, self._joints, pb.POSITION_CONTROL,
                                     targetPositions=q.tolist(), forces=[300.0] * 7,
                                     physicsClientId=self._cid)
        for _ in range(int(seconds / _DT)):
            self._step()

    def _ik(self, link: int, pos: np.ndarray, R: np.ndarray, iters: int = 8) -> np.ndarray:
        """Joint positions putting `link` at (pos, R); a few IK rounds from the current
        state converge much better than one."""
        saved = self.joint_positions()
        quat = list(_quat_xyzw_from_matrix(R))
        q = saved
        for _ in range(iters):
            q = np.array(pb.calculateInverseKinematics(
                self._arm, link, np.asarray(pos).tolist(), quat, lowerLimits=self._lower.tolist(),
                upperLimits=self._upper.tolist(), jointRanges=(self._upper - self._lower).tolist(),
                restPoses=list(_HOME), maxNumIterations=100, residualThreshold=1e-5,
                physicsClientId=self._cid))[:7]
            self._set_joints(q)
        self._set_joints(saved)
        return q

    def _set_joints(self, q: np.ndarray) -> None:
        for j, v in zip(self._joints, q, strict=True):
            pb.resetJointState(self._arm, j, float(v), 0.0, physicsClientId=self._cid)
        pb.setJointMotorControlArray(self._arm, self._joints, pb.POSITION_CONTROL,
                                     targetPositions=[float(v) for v in q], forces=[300.0] * 7,
                                     physicsClientId=self._cid)

    def _check_stop(self) -> None:
        if self._stop.is_set():
            raise RuntimeError("the robot is stopped (latched); reset the stop first")

    def stop(self) -> None:
        self._stop.set()

    def reset_stop(self) -> None:
        self._stop.clear()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def joint_positions(self) -> np.ndarray:
        return np.array([pb.getJointState(self._arm, j, physicsClientId=self._cid)[0]
                         for j in self._joints])

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The arm's joint names, as in its URDF, in the order of `joint_positions`."""
        return tuple(pb.getJointInfo(self._arm, j, physicsClientId=self._cid)[1].decode()
                     for j in self._joints)

    def display_joints(self) -> np.ndarray:
        """(7,) radians: the arm's posture at the end of its latest motion, for display: the
        last view of an observation, or the end of a push stroke (before it retracted and
        went home)."""
        return self._posture.copy()

    def base_pose(self) -> np.ndarray:
        """(4, 4) T_robot_base: the arm's base on the table top."""
        T = np.eye(4)
        T[2, 3] = self._config.table_height
        return T

    def flange_pose(self) -> np.ndarray:
        """(4, 4) T_robot_flange from forward kinematics."""
        s = pb.getLinkState(self._arm, self.FLANGE_LINK, computeForwardKinematics=True,
                            physicsClientId=self._cid)
        T = _pose(s[4], s[5])
        # The URDF flange face is 4.5 cm along link 7's z axis.
        T[:3, 3] += T[:3, 2] * 0.045
        return T

    def tip_position(self) -> np.ndarray:
        s = pb.getLinkState(self._arm, self.TIP_LINK, computeForwardKinematics=True,
                            physicsClientId=self._cid)
        return np.array(s[4])

    def state(self) -> RobotState:
        return RobotState(self.joint_positions(), self.flange_pose(), self.tip_position(),
                          self._stop.is_set(), None)

    # ---- in-hand: provided by the recognition simulator ---------------------------------

    def hold(self, object_name: str) -> None:
        raise NotImplementedError("in-hand handling is implemented by robots.inhand")

    def rotate_held(self, elevation_deg: float, azimuth_deg: float) -> tuple[float, float]:
        raise NotImplementedError("in-hand handling is implemented by robots.inhand")

    def view_held(self) -> RGBDFrame:
        raise NotImplementedError("in-hand handling is implemented by robots.inhand")

    def release(self) -> None:
        raise NotImplementedError("in-hand handling is implemented by robots.inhand")

    # ---- simulator extras: truth, operator moves, state ---------------------------------

    def link_poses(self) -> np.ndarray:
        """(L, 4, 4) pose of every object link in the robot frame (truth, evaluation)."""
        out = np.empty((len(self._links), 4, 4))
        for i, (_, b, lk) in enumerate(self._links):
            if lk < 0:
                pos, quat = pb.getBasePositionAndOrientation(b, physicsClientId=self._cid)
            else:
                s = pb.getLinkState(b, lk, computeForwardKinematics=True,
                                    physicsClientId=self._cid)
                pos, quat = s[4], s[5]
            out[i] = _pose(pos, quat)
        return out

    @property
    def link_object(self) -> np.ndarray:
        """(L,) object index of every link."""
        return np.array([k for k, _, _ in self._links], np.int64)

    def move_object(self, index: int, x: float, y: float, yaw: float) -> None:
        """Put object `index` at (x, y, yaw) by hand (an operator move; not a push)."""
        if not 0 <= index < len(self._bodies):
            raise ValueError(f"no object {index}")
        placement = self.scene.objects[index]
        body = self._bodies[index]
        # Rebuild the body at its new place: resetting a multibody base alone would leave
        # its links' joint state as it was.
        pb.removeBody(body, physicsClientId=self._cid)
        new = self._spawn(placement.shape(), replace(placement, x=x, y=y, yaw=yaw))
        self._bodies[index] = new
        self._links = [(k, new if k == index else b, lk) for k, b, lk in self._links]
        self._link_index = {(b, lk): i for i, (_, b, lk) in enumerate(self._links)}
        self._settle_to_rest()

    def operator_move(self) -> bool:
        """Apply the scene's next scripted operator move; False when none is left."""
        if self._next_operator_move >= len(self.scene.operator_moves):
            return False
        m = self.scene.operator_moves[self._next_operator_move]
        self._next_operator_move += 1
        self.move_object(m.index, m.x, m.y, m.yaw)
        return True

    def save_state(self) -> dict[str, Any]:
        """Plain, JSON-ready state of the scene: the scene spec, every object's base pose and
        joint positions, the arm's joints and the robot clock."""
        objs = []
        for b in self._bodies:
            pos, quat = pb.getBasePositionAndOrientation(b, physicsClientId=self._cid)
            n = pb.getNumJoints(b, physicsClientId=self._cid)
            joints = [pb.getJointState(b, j, physicsClientId=self._cid)[0] for j in range(n)]
            objs.append({"position": list(pos), "quaternion_xyzw": list(quat), "joints": joints})
        return {"scene": self.scene.to_dict(), "objects": objs,
                "arm": self.joint_positions().tolist(), "time": self._time,
                "operator_moves_done": self._next_operator_move}

    def restore_state(self, state: dict[str, Any]) -> None:
        """Restore a `save_state` dict (the scene is rebuilt first if it differs)."""
        scene = SceneSpec.from_dict(state["scene"])
        if scene != self.scene:
            self.scene = scene
        self._build()
        if len(state["objects"]) != len(self._bodies):
            raise ValueError("saved state does not match the scene")
        for b, o in zip(self._bodies, state["objects"], strict=True):
            pb.resetBasePositionAndOrientation(b, o["position"], o["quaternion_xyzw"],
                                               physicsClientId=self._cid)
            pb.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=self._cid)
            for j, v in enumerate(o["joints"]):
                pb.resetJointState(b, j, v, 0.0, physicsClientId=self._cid)
        self._set_joints(np.array(state["arm"]))
        self._time = float(state["time"])
        self._next_operator_move = int(state.get("operator_moves_done", 0))


def wall_clock() -> float:
    return time.perf_counter()
