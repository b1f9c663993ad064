"""A segmentation episode: observe, cut into parts, plan pushes, push, track.

It implements `robots.episodes.protocol.SegmentationEpisode` on any `robots.protocol.Robot`
(`RobotEpisode`) and on the seeded pybullet scenes (`SimEpisode`), with the part tracker of
`core.parts` behind it. Results are the dataclasses of `robots.episodes.types`. The server
hosts it in its own process (`server.robot_process`); the benchmarks drive it directly.

Pushes are planned here and only here: `parts()` plans one for every part (a part is
reachable when a plan exists), `plan()` plans one for a chosen part or direction, and
`push(plan)` checks the plan again and executes exactly it.

Seeds: one root seed is split into the scene's and the tracker's streams (RANSAC samples).
The same seed gives the same scene, the same parts and the same observations.

Recording: when `recording_dir` is given, every observation's raw RGB-D frames and camera
poses are written there (compressed), with a manifest of the actions, so that
`nudge reperceive` can re-run perception with other settings.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.parts.cloud import View
from core.parts.push_planning import obstacle_tree, plan_push
from core.parts.tracker import PartTracker, StepResult, TrackerConfig
from core.parts.truth import anchor_points, part_links, true_positions, true_rotations
from robots.config import RobotConfig
from robots.episodes.scenes import check_segmentation_scene
from robots.episodes.types import FirstLook, PartsView, PlannedPush, PushOutcome
from robots.protocol import Observation, Robot
from robots.recording import Recorder
from robots.scene import SceneSpec
from robots.scene_file import is_scene_file, load_scene_file
from robots.sim import PybulletRobot

#: Image size of the episode's camera: 3 views at 320 x 240 cost about 0.1 s to render here.
DEFAULT_CAMERA = {"width": 320, "height": 240}


def views_of(obs: Observation) -> list[View]:
    """The frames of an observation as `core.parts` views (robot pixels excluded)."""
    return [View(f.rgb, f.depth, f.K, f.T_robot_camera,
                 None if f.self_mask is None else ~f.self_mask, f.labels) for f in obs.frames]


class RobotEpisode:
    """A segmentation episode on any `robots.protocol.Robot`: its observations cut into
    tracked parts, pushes planned from the parts' normals.

    A real robot driver plugs in here: `RobotEpisode(driver, seed=...)`. What only a
    simulator has is used when present and skipped otherwise: `reset()` (rebuild the scene),
    `save_state()` / `restore_state()`, `operator_move()`, ground-truth labels and link poses
    in the observation (without them `ground_truth()` is all None).

    Args:
        robot: the robot. scene: the scene's name (for provenance). seed: root seed.
        radius: part radius, metres. tracker: full tracker settings (overrides `radius`).
        recording_dir: folder for the raw recording, or None (default: the environment
            variable NUDGE_RECORDINGS_DIR, else no recording).
    """

    def __init__(self, robot: Robot, scene: str = "real", seed: int = 0, *,
                 radius: float = 0.06, tracker: TrackerConfig | None = None,
                 recording_dir: str | Path | None = None) -> None:
        self.robot = robot
        self.scene = scene
        self.seed = int(seed)
        self.tracker_config = tracker or TrackerConfig(radius=radius,
                                                       table_height=robot.config.table_height)
        self._track_seq = np.random.SeedSequence(self.seed).spawn(2)[1]
        self.tracker = PartTracker(self.tracker_config)
        self._rng = np.random.default_rng(self._track_seq)
        rec = recording_dir or os.environ.get("NUDGE_RECORDINGS_DIR")
        self.recorder = Recorder(rec, self._meta()) if rec else None
        self.timings: dict[str, float] = {}
        self._truth: dict[str, Any] = {}
        self.true_moved = np.zeros(0, bool)
        self.last_step: StepResult | None = None
        self.posture = np.zeros(0)  # the arm's joints to display (radians), see parts()

    def _meta(self) -> dict[str, Any]:
        return {"scene": self.scene, "seed": self.seed,
                "tracker": self.tracker_config.to_dict(),
                "robot": self.robot.config.to_dict()}

    # ------------------------------------------------------------------ protocol

    def reset(self) -> FirstLook:
        """Rebuild the scene from the seed (simulator), observe, cut into parts."""
        if hasattr(self.robot, "reset"):
            self.robot.reset()
        self.tracker = PartTracker(self.tracker_config)
        self._rng = np.random.default_rng(self._track_seq)
        if self.recorder is not None:
            self.recorder.start(self._meta())
        obs = self._observe()
        t0 = time.perf_counter()
        self.last_step = self.tracker.first(views_of(obs))
        self.timings["perceive"] = time.perf_counter() - t0
        self._truth_init(obs)
        if self.recorder is not None:
            self.recorder.add(obs, "first", None, None)
        return FirstLook(self.tracker.n_parts, self.tracker.positions.copy())

    def parts(self) -> PartsView:
        """The parts of the latest observation, each with its planned push (None: not found
        in the latest observation, no free start, or outside the workspace); clouds at most
        300 points a part, for display."""
        t = self.tracker
        clouds = []
        members = t.last.members if t.last is not None else [np.zeros(0, int)] * t.n_parts
        pts = t.last.cloud.points if t.last is not None else np.zeros((0, 3))
        for m in members:
            step = max(1, len(m) // 300)
            clouds.append(pts[m[::step]].astype(np.float32))
        t0 = time.perf_counter()
        obstacles = obstacle_tree(pts, self.robot.config.table_height)
        plans = tuple(self._plan(i, None, obstacles=obstacles) for i in range(t.n_parts))
        self.timings["plan"] = time.perf_counter() - t0
        names = tuple(getattr(self.robot, "joint_names", ()) or ())
        joints = np.asarray(self.posture, float).reshape(-1)
        if len(names) != len(joints):
            names, joints = (), np.zeros(0)
        base = getattr(self.robot, "base_pose", None)
        cfg = self.robot.config
        return PartsView(t.centres.copy(), t.normals.copy(), t.found.copy(), plans,
                         tuple(clouds), np.asarray(getattr(self, "cameras", np.zeros((0, 4, 4))),
                                                   float).reshape(-1, 4, 4),
                         names, joints,
                         np.asarray(base() if callable(base) else np.eye(4), float).reshape(4, 4),
                         np.array([*cfg.table_x, *cfg.table_y, cfg.table_height], float))

    def plan(self, part: int, direction: np.ndarray | list[float] | None = None) -> PlannedPush:
        """The push of `part` near its centre: into its visible surface (against the estimated
        outward normal) or along `direction` (a finite 3-vector with a horizontal part),
        about 6 cm past contact. ValueError for an unknown part, a part not found in the
        latest observation, a bad direction, no free start or a push outside the workspace."""
        self._check_part(part)
        if direction is not None:
            d = np.asarray(direction, float)
            if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d[:2]) < 1e-6:
                raise ValueError("direction must be a finite 3-vector with a horizontal part")
        plan = self._plan(int(part), direction, strict=True)
        assert plan is not None
        return plan

    def push(self, plan: PlannedPush) -> PushOutcome:
        """Execute exactly `plan`, then observe and track. It is checked first (ValueError, and
        nothing moves): the part must exist and be found in the latest observation, the
        direction be a unit vector in the table plane, the distance 0..0.3 m, and the rod's
        path (start, end, and both raised by the approach height) inside the workspace."""
        if not isinstance(plan, PlannedPush):
            raise ValueError("push takes a PlannedPush (plan it with parts() or plan())")
        part = plan.part
        self._check_part(part)
        if not self.tracker.found[part]:
            raise ValueError(f"part {part} was not found in the latest observation; "
                             "where it is now is not known")
        start = np.asarray(plan.start, float).reshape(-1)
        d = np.asarray(plan.direction, float).reshape(-1)
        if start.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(start))
                                                          and np.all(np.isfinite(d))):
            raise ValueError("a plan needs a finite start and direction (3-vectors)")
        if abs(np.linalg.norm(d) - 1.0) > 1e-6 or abs(d[2]) > 1e-6:
            raise ValueError("a plan's direction must be a unit vector in the table plane")
        if not 0.0 < float(plan.distance) <= 0.3:
            raise ValueError("a plan's distance must be in (0, 0.3] m")
        if not self._in_workspace(start, d, float(plan.distance)):
            raise ValueError(f"part {part} is outside the workspace")
        plan = PlannedPush(int(part), start, d, float(plan.distance))  # arrays from here on
        centre = self.tracker.centres[part].copy()
        t0 = time.perf_counter()
        self.robot.push(start, d, float(plan.distance))
        self.timings["push"] = time.perf_counter() - t0
        at_push = self._posture()
        out = self._after(part, plan, pushed=True, centre=centre)
        self.posture = at_push  # the view shows where the arm pushed, not where it looked
        return out

    def rescan(self) -> PushOutcome:
        """The scene was changed by hand: in simulation the scene's next scripted operator
        move (if any) is applied; then observe and re-find the parts, logging no push."""
        if hasattr(self.robot, "operator_move"):
            self.robot.operator_move()
        out = self._after(None, None, pushed=False)
        return PushOutcome(None, np.full(out.n_parts, -1, np.int8), out.n_parts, out.positions)

    def ground_truth(self) -> list[int | None]:
        """Object (index into the scene's objects) of every part: the majority over its
        points when it was born; None where no point was labelled (evaluation only)."""
        return [int(x) if x >= 0 else None for x in self._truth["objects"]]

    def save_scene(self) -> dict[str, Any]:
        """JSON-ready state: the robot's scene, the tracker and its random stream, and where
        the recording stands."""
        robot_state = self.robot.save_state() if hasattr(self.robot, "save_state") else None
        return {"robot": robot_state, "tracker": self.tracker.save(),
                "recording": None if self.recorder is None else self.recorder.position(),
                "rng": self._rng.bit_generator.state,
                "truth": {k: np.asarray(v).tolist() for k, v in self._truth.items()}}

    def restore_scene(self, state: dict[str, Any]) -> None:
        """Restore a `save_scene` state (a real robot's scene is wherever it is: only the
        tracker is restored)."""
        if state.get("robot") is not None and hasattr(self.robot, "restore_state"):
            self.robot.restore_state(state["robot"])
        self.tracker = PartTracker.load(state["tracker"])
        self._rng.bit_generator.state = state["rng"]
        self._truth = {k: np.asarray(v) for k, v in state["truth"].items()}
        if self.recorder is not None and state.get("recording"):
            self.recorder.resume(state["recording"])
        # The latest perception (part clouds for display) is not saved: look again.
        self.tracker.look(views_of(self.robot.observe()))
        self.posture = self._posture()

    def stop(self) -> None:
        self.robot.stop()

    def reset_stop(self) -> None:
        self.robot.reset_stop()

    def close(self) -> None:
        close = getattr(self.robot, "close", None)
        if close is not None:
            close()

    # ------------------------------------------------------------------ helpers

    def _observe(self) -> Observation:
        t0 = time.perf_counter()
        obs = self.robot.observe()
        self.timings["render"] = time.perf_counter() - t0
        # where the eye-in-hand camera looked from, for the 3-D view's frustums
        self.cameras = [np.asarray(f.T_robot_camera, float).tolist() for f in obs.frames]
        self.posture = self._posture()
        return obs

    def _posture(self) -> np.ndarray:
        """The arm's joints for display (radians): the simulator's posture at the end of its
        latest motion, else the robot's proprioception; empty if neither is known. A few
        joint reads, no rendering."""
        shown = getattr(self.robot, "display_joints", None)
        try:
            q = shown() if callable(shown) else self.robot.state().joint_positions
        except (AttributeError, NotImplementedError, RuntimeError):
            return np.zeros(0)
        return np.asarray(q, float).reshape(-1)

    def _check_part(self, part: Any) -> None:
        n = self.tracker.n_parts
        if isinstance(part, bool) or not isinstance(part, int | np.integer) or not 0 <= part < n:
            raise ValueError(f"part {part} is not a part of this scene (0..{n - 1})")

    def _in_workspace(self, start: np.ndarray, direction: np.ndarray, distance: float) -> bool:
        ws = self.robot.workspace
        up = np.array([0.0, 0.0, self.robot.config.approach_height])
        end = start + distance * direction
        return bool(ws.contains_many(np.stack([start, end, start + up, end + up])).all())

    def _plan(self, part: int, direction: Any, strict: bool = False,
              obstacles: Any = None) -> PlannedPush | None:
        t = self.tracker
        if not t.found[part]:
            # Not found in the latest observation: its centre is where it was last seen, and
            # the rod would push whatever is there now (or nothing), recorded as a push of
            # this part. The paper pushes parts it observes.
            if strict:
                raise ValueError(f"part {part} was not found in the latest observation; "
                                 "where it is now is not known")
            return None
        cloud = t.last.cloud.points if t.last is not None else np.zeros((0, 3))
        try:
            plan = plan_push(cloud, t.centres[part], t.normals[part],
                             direction=None if direction is None else np.asarray(direction, float),
                             push_distance=self.robot.config.push_distance,
                             rod_radius=self.robot.config.rod_radius,
                             table_height=self.robot.config.table_height,
                             obstacles=obstacles)
        except ValueError:
            if strict:
                raise
            return None
        if not self._in_workspace(plan.start, plan.direction, plan.distance):
            if strict:
                raise ValueError(f"part {part} is outside the workspace")
            return None
        return PlannedPush(int(part), np.asarray(plan.start, float),
                           np.asarray(plan.direction, float), float(plan.distance))

    def _after(self, action: int | None, plan: PlannedPush | None, pushed: bool,
               centre: np.ndarray | None = None) -> PushOutcome:
        obs = self._observe()
        t0 = time.perf_counter()
        res = self.tracker.step(views_of(obs), self._rng, pushed=pushed)
        self.timings["perceive"] = time.perf_counter() - t0
        self.last_step = res
        self._truth_update(obs, res)
        if self.recorder is not None:
            self.recorder.add(obs, "push" if pushed else "rescan", action,
                              None if plan is None else {
                                  "start": plan.start.tolist(),
                                  "direction": plan.direction.tolist(),
                                  "distance": plan.distance,
                                  "part_centre": np.asarray(centre).tolist()})
        return PushOutcome(action, np.asarray(res.observed, np.int8), self.tracker.n_parts,
                           self.tracker.positions.copy())

    # Ground truth (evaluation only): each part's link at birth, its anchor on that link, and
    # the link poses of the previous observation, for the true movement of every part.

    def _has_truth(self, obs: Observation) -> bool:
        return (obs.link_poses is not None and obs.link_object is not None
                and all(f.labels is not None for f in obs.frames))

    def _truth_init(self, obs: Observation) -> None:
        if not self._has_truth(obs):
            n = self.tracker.n_parts
            self._truth = {"links": np.full(n, -1), "objects": np.full(n, -1),
                           "purity": np.full(n, np.nan)}
            return
        p = self.tracker.last
        links, objs, purity = part_links(p.members, p.cloud.labels, obs.link_object)
        self._truth = {"links": links, "objects": objs, "purity": purity,
                       "link_object": obs.link_object,
                       "anchors": anchor_points(self.tracker.centres, links, obs.link_poses),
                       "link_poses": obs.link_poses}

    def _truth_update(self, obs: Observation, res: StepResult) -> None:
        tr = self._truth
        if "anchors" not in tr:
            pad = np.full(res.n_new, -1)
            tr["links"], tr["objects"] = np.r_[tr["links"], pad], np.r_[tr["objects"], pad]
            tr["purity"] = np.r_[tr["purity"], np.full(res.n_new, np.nan)]
            self.true_moved = np.zeros(self.tracker.n_parts, bool)
            return
        n_old = len(tr["links"])
        before = true_positions(tr["anchors"], tr["links"], tr["link_poses"])
        after = true_positions(tr["anchors"], tr["links"], obs.link_poses)
        cfg = self.tracker_config
        moved = np.linalg.norm(after - before, axis=1) > cfg.move_threshold
        if cfg.move_rotation > 0:  # the tracker's rule, on the true motion
            turned = true_rotations(tr["links"], tr["link_poses"], obs.link_poses)
            moved |= np.nan_to_num(turned) > cfg.move_rotation
        if cfg.motion_consensus:  # the tracker's rule too: the parts of one body decide together
            links = np.asarray(tr["links"])
            for link in np.unique(links[moved & (links >= 0)]):
                moved[links == link] = True
        self.true_moved = np.r_[moved, np.zeros(res.n_new, bool)]
        self.true_moved[np.r_[tr["links"] < 0, np.ones(res.n_new, bool)]] = False
        if res.n_new:
            p = self.tracker.last
            l2, o2, p2 = part_links(p.members[n_old:], p.cloud.labels, obs.link_object)
            tr["links"] = np.r_[tr["links"], l2]
            tr["objects"] = np.r_[tr["objects"], o2]
            tr["purity"] = np.r_[tr["purity"], p2]
            tr["anchors"] = np.r_[tr["anchors"],
                                  anchor_points(self.tracker.centres[n_old:], l2, obs.link_poses)]
        tr["link_poses"] = obs.link_poses

    def truth_report(self) -> dict[str, np.ndarray]:
        """Evaluation: per part the object at birth, purity now, drift of the centre from
        where its anchor really is (metres; NaN where unknown)."""
        tr = self._truth
        p = self.tracker.last
        if "anchors" not in tr:
            nan = np.full(self.tracker.n_parts, np.nan)
            return {"objects": tr["objects"], "purity": nan, "drift": nan}
        _, _, purity_now = part_links(p.members, p.cloud.labels, tr["link_object"])
        true_pos = true_positions(tr["anchors"], tr["links"], tr["link_poses"])
        drift = np.linalg.norm(true_pos - self.tracker.centres, axis=1)
        return {"objects": tr["objects"], "purity": purity_now, "drift": drift}


class SimEpisode(RobotEpisode):
    """A seeded pybullet scene (`robots.sim.PybulletRobot`) cut into tracked parts.

    Args:
        scene: a scene name of `robots.scene.SCENES` (default "cluster4") or the path of a
            scene file (`robots.scene_file`, nudge.scene/1).
        seed: root seed, split into the scene's and the tracker's streams.
        radius, tracker, recording_dir: as `RobotEpisode`.
        robot_config: robot settings (default: `RobotConfig` with a 320 x 240 camera).
    Other keywords (those of `SyntheticEpisode`) are accepted and ignored.
    """

    check_scene = staticmethod(check_segmentation_scene)

    def __init__(self, scene: str | None = None, seed: int = 0, *, radius: float = 0.06,
                 tracker: TrackerConfig | None = None, robot_config: RobotConfig | None = None,
                 recording_dir: str | Path | None = None, **_ignored: Any) -> None:
        name = check_segmentation_scene(scene)
        cfg = robot_config or RobotConfig().with_camera(**DEFAULT_CAMERA)
        scene_seq = np.random.SeedSequence(int(seed)).spawn(2)[0]
        spec: SceneSpec | str = name
        if is_scene_file(name):
            # a scene file places its objects itself (a cluster from its own seed)
            spec = load_scene_file(name, cfg)
        robot = PybulletRobot(cfg, spec, seed=int(scene_seq.generate_state(1)[0]))
        super().__init__(robot, name, seed, radius=radius, tracker=tracker,
                         recording_dir=recording_dir)
