"""The in-hand recognition set-up in pybullet: an object held in a wrist in front of a head
camera, and viewpoint control by weighted nearest-neighbour joint averaging (Sec. III-B).

Task description: a held object (from `robots.recognition_objects`) is turned by a 3-joint
wrist in front of a fixed head camera whose gaze follows the object; the viewpoint is the
direction from the object to the eye in the hand frame, (elevation, azimuth) of Eq. (1)-(2)
(see `core.recognition.view_sphere`). Randomisations: the grasp (a turn of the object about
the hand's z axis, unknown to the recogniser), pixel noise. Success conditions belong to the
caller.

Kinematics (frames named as T_world_hand): the wrist pivot is at the world origin; joints
q = (q1, q2, q3) in degrees give R_world_hand = C^T Rz(-q3) Ry(-q2) Rz(-q1), with C = Ry(-90)
turning world x (towards the eye) onto z. Without the hold offset, q1 would be the azimuth,
q2 the elevation and q3 a roll about the gaze; the object is held `hold_offset_m` from the
pivot, so turning the wrist also moves the object, the head re-aims, and the joint -> view
map is coupled and nonlinear (as on a real arm), which is what the learned controller of
Eq. (3)-(4) is for. The hand itself is not drawn.

pybullet conventions (xyzw quaternions, OpenGL matrices) stay in this module. Each robot holds
its own DIRECT client and renders with TinyRenderer on the CPU.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from core.recognition.background import remove_background
from core.recognition.exploration import ExplorationConfig, explore
from core.recognition.features import FeatureConfig, view_features
from core.recognition.library import Library
from core.recognition.view_map import MapGrid
from core.recognition.view_sphere import PAPER_REGION, ViewRegion, angle_between, from_unit, to_unit
from robots.recognition_objects import ObjectSpec, Panel


def _rot(axis: str, deg: np.ndarray | float) -> np.ndarray:
    """Rotation matrix (3, 3), or (n, 3, 3) for n angles, about one axis, degrees."""
    d = np.asarray(deg, float)
    return Rotation.from_euler(axis, d.reshape(-1, 1) if d.ndim else d, degrees=True).as_matrix()


_C = _rot("y", -90.0)


@dataclass(frozen=True)
class InHandConfig:
    """Settings of the in-hand set-up.

    width, height: image size (pixels); fov_deg: vertical field of view of the head camera.
    eye_m: camera position (world, metres); hold_offset_m: object centre in the hand frame
    relative to the wrist pivot (metres). joint_limits_deg: (3, 2) lower/upper per joint.
    pixel_noise: standard deviation of Gaussian pixel noise (8-bit levels).
    region: the reachable/allowed part of the view sphere (the paper's by default).
    n_samples: (viewpoint, joint) samples recorded by random motion for the controller;
    n_neighbours: N of Eq. (3); approx_eps: the KD-tree's approximation factor (the
    approximate nearest-neighbour search of Sec. III-B); w_phi, w_q: weights of Eq. (4)
    (per degree of gaze angle / of joint distance).
    """

    width: int = 128
    height: int = 128
    fov_deg: float = 24.0
    eye_m: tuple[float, float, float] = (0.42, 0.0, 0.0)
    hold_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.04)
    joint_limits_deg: tuple[tuple[float, float], ...] = ((120.0, 290.0), (-12.0, 102.0), (-4.0, 4.0))
    backdrop_rgb: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.22, 0.27, 0.36), (0.30, 0.24, 0.33))
    pixel_noise: float = 2.0
    region: ViewRegion = field(default_factory=lambda: PAPER_REGION)
    n_samples: int = 6000
    n_neighbours: int = 6
    approx_eps: float = 0.2
    w_phi: float = 1.0
    w_q: float = 0.02

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ValueError("images must be at least 16 x 16 pixels")
        if len(self.joint_limits_deg) != 3 or any(lo >= hi for lo, hi in self.joint_limits_deg):
            raise ValueError("joint limits are three (lower, upper) pairs with lower < upper")
        if self.n_samples < self.n_neighbours or self.n_neighbours < 1:
            raise ValueError("need at least n_neighbours >= 1 controller samples")


def R_world_hand(q_deg: np.ndarray) -> np.ndarray:
    """Hand orientation(s) for joints q (..., 3) degrees: (..., 3, 3)."""
    q = np.asarray(q_deg, float)
    flat = q.reshape(-1, 3)
    r = _C.T @ _rot("z", -flat[:, 2]) @ _rot("y", -flat[:, 1]) @ _rot("z", -flat[:, 0])
    return r.reshape(q.shape[:-1] + (3, 3))


def forward(q_deg: np.ndarray, config: InHandConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward kinematics: (R_world_hand (..., 3, 3), p_world_object (..., 3) metres,
    viewpoint (..., 2) degrees: the eye's direction from the object in the hand frame)."""
    r = R_world_hand(q_deg)
    p = np.einsum("...ij,j->...i", r, np.asarray(config.hold_offset_m, float))
    g_world = np.asarray(config.eye_m, float) - p
    g_hand = np.einsum("...ji,...j->...i", r, g_world)  # R^T g
    return r, p, from_unit(g_hand)


class ViewpointController:
    """Reach a viewpoint by the weighted nearest-neighbour joint average of Eq. (3)-(4).

    samples_vp (S, 2) degrees and samples_q (S, 3) degrees: (viewpoint, joints) recorded by
    random motion. Eq. (4) prints the weight as growing with the gaze angle and joint
    distance; a neighbour must count *less* the farther it is, so here
    W_i ~ 1 / (w_phi Phi<phi_i, phi> + w_q ||q_i - q|| + 0.1), normalised (evident intent).
    The middle term of Eq. (4) (a 3-D target location) is not used: the head keeps the object
    in view.
    """

    def __init__(self, samples_vp: np.ndarray, samples_q: np.ndarray, config: InHandConfig) -> None:
        self.vp = np.asarray(samples_vp, float)
        self.q = np.asarray(samples_q, float)
        self.config = config
        self.tree = cKDTree(to_unit(self.vp))

    def solve(self, target_deg: np.ndarray, q_now_deg: np.ndarray | None = None) -> np.ndarray:
        """Joints (3,) degrees for a viewpoint (2,) degrees (Eq. 3), near q_now if given."""
        c = self.config
        t = np.asarray(target_deg, float)
        if t.shape != (2,) or not np.all(np.isfinite(t)):
            raise ValueError(f"a viewpoint is a finite (elevation, azimuth) pair, got {target_deg!r}")
        _, idx = self.tree.query(to_unit(t), k=c.n_neighbours, eps=c.approx_eps)
        idx = np.atleast_1d(idx)
        phi = angle_between(self.vp[idx], t)
        cost = c.w_phi * phi
        if q_now_deg is not None:
            cost = cost + c.w_q * np.linalg.norm(self.q[idx] - np.asarray(q_now_deg, float), axis=1)
        w = 1.0 / (cost + 0.1)
        return (w / w.sum()) @ self.q[idx]


def record_samples(rng: np.random.Generator, config: InHandConfig) -> tuple[np.ndarray, np.ndarray]:
    """Random motion: joints uniform within their limits and the viewpoints they give, kept
    where the view is inside the region grown by 10 degrees. ((S', 2), (S', 3)) degrees."""
    lim = np.asarray(config.joint_limits_deg, float)
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(config.n_samples, 3))
    _, _, vp = forward(q, config)
    keep = config.region.contains(vp, margin_deg=10.0)
    return vp[keep], q[keep]


class InHandRobot:
    """The simulated in-hand set-up: one held object at a time, a head camera, a wrist.

    Units: degrees for joints and viewpoints, metres for positions. Images are (H, W, 3)
    uint8 RGB. rng: the stream for pixel noise and the controller's sample recording.
    """

    def __init__(self, config: InHandConfig | None = None, rng: np.random.Generator | None = None) -> None:
        self.config = config or InHandConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.client = pb.connect(pb.DIRECT)
        self._backdrop()
        vp, q = record_samples(self.rng, self.config)
        self.controller = ViewpointController(vp, q, self.config)
        self.q = np.array([200.0, 45.0, 0.0])
        self.body: int | None = None
        self.spec: ObjectSpec | None = None
        self.grasp_yaw_deg = 0.0
        self._p_object_body = np.zeros(3)  # the held body's origin in the object frame
        self._textures: dict[str, int] = {}
        self._assets: Any = None  # a temporary folder for the seeded prints of held models

    # ---------------------------------------------------------------- scene

    def _backdrop(self) -> None:
        far = -0.35
        for k, z in enumerate((0.25, -0.25)):
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.01, 0.8, 0.25],
                                       rgbaColor=[*self.config.backdrop_rgb[k], 1.0],
                                       physicsClientId=self.client)
            pb.createMultiBody(0, -1, vis, basePosition=[far, 0.0, z], physicsClientId=self.client)

    def hold(self, spec: ObjectSpec, grasp_yaw_deg: float = 0.0) -> None:
        """Put `spec` in the hand, turned by grasp_yaw_deg about the hand's z axis. Panels
        become one multi-link body; a model (URDF or mesh) is loaded with its bounding box's
        centre at the object's origin, textured as its set file says."""
        if self.body is not None:
            pb.removeBody(self.body, physicsClientId=self.client)
            self.body = None
        cid = self.client
        if spec.model is not None:
            self.body, self._p_object_body = self._model_body(spec)
        else:
            self._p_object_body = np.zeros(3)
            # Each panel's pose in the object frame is its visual frame; the links sit at the
            # base origin, fixed.
            shapes = [self._visual(p) for p in spec.panels]
            n = len(spec.panels) - 1
            self.body = pb.createMultiBody(
                baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shapes[0],
                linkMasses=[0.0] * n, linkCollisionShapeIndices=[-1] * n,
                linkVisualShapeIndices=shapes[1:],
                linkPositions=[[0.0, 0.0, 0.0]] * n, linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
                linkInertialFramePositions=[[0, 0, 0]] * n, linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
                linkParentIndices=[0] * n, linkJointTypes=[pb.JOINT_FIXED] * n,
                linkJointAxis=[[0, 0, 1]] * n, physicsClientId=cid)
        self.spec = spec
        self.grasp_yaw_deg = float(grasp_yaw_deg)
        self._place()

    def _model_body(self, spec: ObjectSpec) -> tuple[int, np.ndarray]:
        """The body of a held model and its base's position in the object frame (3,) metres
        (minus its bounding box's centre: the hand holds the box's centre)."""
        from robots.model_bounds import spawn_model

        m = spec.model
        assert m is not None
        cid = self.client
        try:
            body = spawn_model(pb, cid, m.kind, m.path, m.scale, 0.0, [0.0, 0.0, 0.0], [0, 0, 0, 1])
        except pb.error as exc:
            raise RuntimeError(f"pybullet could not load {m.path}: {exc}") from None
        if body < 0:
            raise RuntimeError(f"pybullet could not load {m.path}")
        length, width, height, dx, dy, z_bottom = m.box
        offset = -np.array([dx, dy, z_bottom + height / 2])
        if m.texture != "none":
            for link in range(-1, pb.getNumJoints(body, physicsClientId=cid)):
                pb.changeVisualShape(body, link, textureUniqueId=self._model_texture(spec, link),
                                     rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
        return body, offset

    def _model_texture(self, spec: ObjectSpec, link: int) -> int:
        """The texture id of one link of a held model: its image, or for "auto" the
        catalogue's seeded print drawn from the object's name (as scene files do)."""
        m = spec.model
        assert m is not None
        key = f"{spec.name}#{link}#{m.texture}"
        if key not in self._textures:
            if m.texture == "auto":
                import tempfile

                import cv2

                from robots.catalogue import texture
                from robots.scene import Placement

                if self._assets is None:
                    self._assets = tempfile.TemporaryDirectory(prefix="nudge-inhand-")
                img = texture(Placement(spec.name, 0.0, 0.0, 0.0, m).shape(), 256, link + 1)
                path = Path(self._assets.name) / f"{hashlib.sha1(key.encode()).hexdigest()[:12]}.png"
                cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            else:
                path = Path(m.texture)
            self._textures[key] = pb.loadTexture(str(path), physicsClientId=self.client)
        return self._textures[key]

    def _visual(self, p: Panel) -> int:
        pose = {"rgbaColor": [*p.rgb, 1.0], "visualFramePosition": list(p.centre),
                "visualFrameOrientation": pb.getQuaternionFromEuler([0.0, 0.0, p.yaw]),
                "physicsClientId": self.client}
        if p.shape == "cylinder":
            return pb.createVisualShape(pb.GEOM_CYLINDER, radius=p.half_extents[0],
                                        length=2 * p.half_extents[2], **pose)
        return pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(p.half_extents), **pose)

    def _place(self) -> None:
        if self.body is None:
            return
        r, p, _ = forward(self.q, self.config)
        r_obj = r @ _rot("z", self.grasp_yaw_deg)
        x, y, z, w = Rotation.from_matrix(r_obj).as_quat()
        p_body = p + r_obj @ self._p_object_body
        pb.resetBasePositionAndOrientation(self.body, p_body.tolist(), [x, y, z, w],
                                           physicsClientId=self.client)

    # ---------------------------------------------------------------- joints and views

    def set_joints(self, q_deg: np.ndarray) -> None:
        """Move the wrist to q (3,) degrees, clipped to the joint limits."""
        lim = np.asarray(self.config.joint_limits_deg, float)
        q = np.asarray(q_deg, float)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joints are three finite angles in degrees, got {q_deg!r}")
        self.q = np.clip(q, lim[:, 0], lim[:, 1])
        self._place()

    def viewpoint(self) -> np.ndarray:
        """The measured viewpoint (2,) degrees in the hand frame (proprioception)."""
        return forward(self.q, self.config)[2]

    def object_viewpoint(self) -> np.ndarray:
        """The true viewpoint (2,) on the object's own view sphere (for evaluation only): the
        hand-frame view turned back by the grasp."""
        el, az = self.viewpoint()
        return np.array([el, (az - self.grasp_yaw_deg) % 360.0])

    def goto(self, target_deg: np.ndarray) -> np.ndarray:
        """Reach a viewpoint with the controller (clipped to the region); returns the measured
        viewpoint (2,) degrees."""
        t = self.config.region.clip(np.asarray(target_deg, float))
        self.set_joints(self.controller.solve(t, self.q))
        return self.viewpoint()

    def render(self) -> np.ndarray:
        """The head camera's image (H, W, 3) uint8, aimed at the object, with pixel noise."""
        c = self.config
        _, p, _ = forward(self.q, c)
        view = pb.computeViewMatrix(list(c.eye_m), p.tolist(), [0.0, 0.0, 1.0], physicsClientId=self.client)
        proj = pb.computeProjectionMatrixFOV(c.fov_deg, c.width / c.height, 0.05, 2.0, physicsClientId=self.client)
        _, _, rgba, _, _ = pb.getCameraImage(
            c.width, c.height, view, proj, renderer=pb.ER_TINY_RENDERER, shadow=0,
            lightDirection=[0.6, 0.3, 0.8], lightAmbientCoeff=0.55, lightDiffuseCoeff=0.5,
            lightSpecularCoeff=0.0, flags=pb.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client)
        img = np.asarray(rgba, np.uint8).reshape(c.height, c.width, 4)[..., :3].astype(float)
        if c.pixel_noise > 0:
            img += self.rng.normal(0.0, c.pixel_noise, img.shape)
        return np.clip(img, 0, 255).astype(np.uint8)

    def look(self, target_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Go to a viewpoint and take a picture: (image, measured viewpoint (2,) degrees)."""
        vp = self.goto(target_deg)
        return self.render(), vp

    # ---------------------------------------------------------------- state

    def save_state(self) -> dict[str, Any]:
        """JSON-able state: joints, held object's name, grasp, noise stream."""
        return {"q": self.q.tolist(), "object": self.spec.name if self.spec else None,
                "grasp_yaw_deg": self.grasp_yaw_deg, "rng": self.rng.bit_generator.state}

    def restore_state(self, state: dict[str, Any], spec: ObjectSpec | None = None) -> None:
        """Restore a saved state; pass the object's spec if another object is held now."""
        if spec is not None:
            self.hold(spec, state["grasp_yaw_deg"])
        self.grasp_yaw_deg = float(state["grasp_yaw_deg"])
        self.rng.bit_generator.state = state["rng"]
        self.set_joints(np.asarray(state["q"], float))

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1
        if self._assets is not None:
            self._assets.cleanup()
            self._assets = None


def viewpoint_errors(robot: InHandRobot, rng: np.random.Generator, n: int = 200) -> np.ndarray:
    """Angle (degrees) between commanded and reached viewpoints for n random targets in the
    region, each from the previous pose (as in use), (n,)."""
    targets = robot.config.region.sample_uniform(rng, n)
    return np.array([float(angle_between(robot.goto(t), t)) for t in targets])


def teach(robot: InHandRobot, spec: ObjectSpec, library: Library, rng: np.random.Generator,
          exploration: ExplorationConfig | None = None) -> int:
    """Explore `spec` in the hand (Eq. 6-8) and add it to `library`; returns its keyframe count.

    The object is held as it will be known (grasp turn 0), exploration starts from a random
    viewpoint of the region, and the measured viewpoints (proprioception) annotate keyframes.
    """
    cfg = exploration or ExplorationConfig(region=robot.config.region)
    robot.hold(spec, 0.0)
    start = robot.config.region.sample_uniform(rng, 1)[0]
    ex = explore(rng, robot.look, start, cfg, library.features)
    library.add(spec.name, ex.keyframe_viewpoints, ex.keyframe_features, ex.heldout_viewpoints,
                ex.heldout_features, provenance={
                    "code_version": _code_version(), "mark": spec.mark,
                    "frames": int(len(ex.frame_viewpoints)), "exploration": _plain(cfg.__dict__),
                    "robot": _plain(robot.config.__dict__)})
    return int(len(ex.keyframe_viewpoints))


def _plain(d: dict[str, Any]) -> dict[str, Any]:
    """A JSON-able copy of a config's fields."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        out[k] = v.to_dict() if hasattr(v, "to_dict") else v
    return json.loads(json.dumps(out, default=str))


def _code_version() -> str:
    try:
        from core.provenance import code_version

        return code_version()
    except Exception:  # provenance must never stop teaching
        return "unknown"


def set_fingerprint(specs: list[ObjectSpec], robot_config: InHandConfig,
                    exploration: ExplorationConfig | None, features: FeatureConfig, seed: int) -> str:
    """A short hash of everything a learned library depends on (its cache key): the objects
    (a set file's objects by their content digests, which cover the model files), the robot,
    exploration and feature settings, the seed."""
    # Libraries taught before PHOG had a choice of voting pixels used Sobel votes: leaving
    # that default out keeps their cache keys.
    feats = {k: v for k, v in features.__dict__.items() if not (k == "phog_edges" and v == "sobel")}
    blob = json.dumps({"specs": [s.cache_key() for s in specs], "robot": _plain(robot_config.__dict__),
                       "exploration": _plain((exploration or ExplorationConfig()).__dict__),
                       "features": feats, "seed": seed, "version": LIBRARY_VERSION},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


#: bump when teaching changes in a way the fingerprint cannot see
LIBRARY_VERSION = 3


def learned_library(set_name: str, specs: list[ObjectSpec], cache_dir: str | Path, seed: int = 0,
                    robot_config: InHandConfig | None = None,
                    exploration: ExplorationConfig | None = None,
                    progress: Any = None, features: FeatureConfig | None = None) -> Library:
    """The library of a whole object set, taught once and cached under
    cache_dir/<set>-<fingerprint>; later calls load the stored maps instead of re-learning.
    features: the descriptor settings (default `FeatureConfig()`); observations must use the
    library's (`Library.features`)."""
    rc = robot_config or InHandConfig()
    features = features or FeatureConfig()
    folder = Path(cache_dir) / f"{set_name}-{set_fingerprint(specs, rc, exploration, features, seed)}"
    if (folder / "index.json").exists():
        lib = Library.load(folder)
        if lib.names == [s.name for s in specs]:
            return lib
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(specs) + 1)]
    robot = InHandRobot(rc, rngs[0])
    tmp = folder.with_name(folder.name + ".partial")
    lib = Library(MapGrid(rc.region), features, folder=tmp)
    try:
        for spec, rng in zip(specs, rngs[1:], strict=True):
            n = teach(robot, spec, lib, rng, exploration)
            if progress is not None:
                progress(spec.name, n)
    finally:
        robot.close()
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)
    return Library.load(folder)


def calibration_views(robot: InHandRobot, specs: list[ObjectSpec], n_per_object: int,
                      rng: np.random.Generator, grasp_jitter_deg: float = 10.0,
                      features: FeatureConfig | None = None
                      ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Fresh held-out views taken as recognition will take them, for calibrating the
    likelihood: per object, n views at viewpoints uniform on the region with the object
    turned in the hand by a random grasp in [-jitter, jitter] degrees. Each view is
    annotated with its true viewpoint on the object's own view sphere (the hand-frame view
    turned back by the grasp), so it may fall up to `jitter` outside the taught region, as
    in use. Returns per object (viewpoints (n, 2) degrees, features (n, D) float32)."""
    out = []
    for spec in specs:
        vps, feats = [], []
        targets = robot.config.region.sample_uniform(rng, n_per_object)
        grasps = rng.uniform(-grasp_jitter_deg, grasp_jitter_deg, n_per_object)
        for target, g in zip(targets, grasps, strict=True):
            robot.hold(spec, float(g))
            img, _ = robot.look(target)
            feats.append(view_features(*remove_background(img, rng), features or FeatureConfig()))
            vps.append(robot.object_viewpoint())
        out.append((np.asarray(vps, float).reshape(-1, 2), np.asarray(feats, np.float32)))
    return out


def learned_calibration(library_folder: str | Path, specs: list[ObjectSpec], n_per_object: int,
                        grasp_jitter_deg: float, seed: int = 0,
                        robot_config: InHandConfig | None = None,
                        features: FeatureConfig | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """`calibration_views` of a set, cached beside its library folder (`<folder>.calibration-
    <n>-<jitter>-<seed>.npz`) so that they are rendered once."""
    folder = Path(library_folder)
    path = folder.with_name(f"{folder.name}.calibration-{n_per_object}-{grasp_jitter_deg:g}-{seed}.npz")
    if path.exists():
        with np.load(path) as z:
            if [str(s) for s in z["names"]] == [s.name for s in specs]:
                return [(z[f"vp{i}"], z[f"f{i}"]) for i in range(len(specs))]
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7919]))
    robot = InHandRobot(robot_config or InHandConfig(), np.random.default_rng(rng.integers(2**63)))
    try:
        views = calibration_views(robot, specs, n_per_object, rng, grasp_jitter_deg, features)
    finally:
        robot.close()
    arrays = {f"vp{i}": v for i, (v, _) in enumerate(views)}
    arrays.update({f"f{i}": f for i, (_, f) in enumerate(views)})
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, names=np.array([s.name for s in specs]), **arrays)
    tmp.replace(path)
    return views
