"""A segmentation episode on the simulated robot: observe, cut into parts, push, track.

It speaks the episode protocol of `server.sessions` (reset / parts / push / rescan /
ground_truth / save_scene / restore_scene / stop / reset_stop), like
`server.synthetic_episode.SyntheticEpisode`, with the pybullet robot (`robots.sim`) and the
part tracker (`core.parts`) behind it. All results are plain lists (picklable, JSON-ready).
`server.robot_process` hosts it in its own process; it is usable from Python directly too.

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
from core.parts.push_planning import PushPlan, obstacle_tree, plan_push
from core.parts.tracker import PartTracker, StepResult, TrackerConfig
from core.parts.truth import anchor_points, part_links, true_positions, true_rotations
from robots.config import RobotConfig
from robots.protocol import Observation, Robot
from robots.recording import Recorder
from robots.scene import SCENES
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

    def _meta(self) -> dict[str, Any]:
        return {"scene": self.scene, "seed": self.seed,
                "tracker": self.tracker_config.to_dict(),
                "robot": self.robot.config.to_dict()}

    # ------------------------------------------------------------------ protocol

    def reset(self) -> dict[str, Any]:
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
        return {"n_parts": self.tracker.n_parts, "positions": self.tracker.positions.tolist()}

    def parts(self) -> dict[str, Any]:
        """centres (N, 3) m, normals (N, 3), reachable (N,) bool (found in the latest
        observation and pushable within the workspace), found (N,) bool (found in the latest
        observation, by a fit or carried with its surface), clouds: N arrays (M_i, 3)
        float32 (at most 300 points each, for display), cameras: the (4, 4) T_robot_camera
        of the last observation's views."""
        t = self.tracker
        clouds = []
        members = t.last.members if t.last is not None else [np.zeros(0, int)] * t.n_parts
        pts = t.last.cloud.points if t.last is not None else np.zeros((0, 3))
        for m in members:
            step = max(1, len(m) // 300)
            clouds.append(pts[m[::step]].astype(np.float32))
        t0 = time.perf_counter()
        obstacles = obstacle_tree(pts, self.robot.config.table_height)
        reachable = [self._plan(i, None, obstacles=obstacles) is not None
                     for i in range(t.n_parts)]
        self.timings["plan"] = time.perf_counter() - t0
        return {"centres": t.centres.tolist(), "normals": t.normals.tolist(),
                "reachable": reachable, "found": (t.last_seen == t.n_steps).tolist(),
                "clouds": clouds, "cameras": getattr(self, "cameras", [])}

    def push(self, part: int, direction: list[float] | None = None) -> dict[str, Any]:
        """Push `part` near its centre along its surface normal reversed (or `direction`),
        about 6 cm past contact; observe and track. ValueError (nothing moves) for an
        unknown part, a bad direction or a push outside the workspace."""
        n = self.tracker.n_parts
        if isinstance(part, bool) or not isinstance(part, int | np.integer) or not 0 <= part < n:
            raise ValueError(f"part {part} is not a part of this scene (0..{n - 1})")
        if direction is not None:
            d = np.asarray(direction, float)
            if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d[:2]) < 1e-6:
                raise ValueError("direction must be a finite 3-vector with a horizontal part")
        plan = self._plan(int(part), direction, strict=True)
        assert plan is not None
        centre = self.tracker.centres[int(part)].copy()
        t0 = time.perf_counter()
        self.robot.push(plan.start, plan.direction, plan.distance)
        self.timings["push"] = time.perf_counter() - t0
        return self._after(int(part), plan, pushed=True, centre=centre)

    def rescan(self) -> dict[str, Any]:
        """The scene was changed by hand: in simulation the scene's next scripted operator
        move (if any) is applied; then observe and re-find the parts, logging no push."""
        if hasattr(self.robot, "operator_move"):
            self.robot.operator_move()
        out = self._after(None, None, pushed=False)
        out["observed"] = [-1] * len(out["observed"])
        return out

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
        return obs

    def _plan(self, part: int, direction: list[float] | None, strict: bool = False,
              obstacles: Any = None) -> PushPlan | None:
        t = self.tracker
        if t.last_seen[part] != t.n_steps:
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
        ws = self.robot.workspace
        up = np.array([0.0, 0.0, self.robot.config.approach_height])
        end = plan.start + plan.distance * plan.direction
        if not ws.contains_many(np.stack([plan.start, end, plan.start + up, end + up])).all():
            if strict:
                raise ValueError(f"part {part} is outside the workspace")
            return None
        return plan

    def _after(self, action: int | None, plan: PushPlan | None, pushed: bool,
               centre: np.ndarray | None = None) -> dict[str, Any]:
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
        obs_list = [int(v) for v in res.observed]
        return {"action": action, "observed": obs_list, "n_parts": self.tracker.n_parts,
                "positions": self.tracker.positions.tolist()}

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
        scene: a scene name of `robots.scene.SCENES` (default "cluster4").
        seed: root seed, split into the scene's and the tracker's streams.
        radius, tracker, recording_dir: as `RobotEpisode`.
        robot_config: robot settings (default: `RobotConfig` with a 320 x 240 camera).
    Other keywords (those of `SyntheticEpisode`) are accepted and ignored.
    """

    def __init__(self, scene: str | None = None, seed: int = 0, *, radius: float = 0.06,
                 tracker: TrackerConfig | None = None, robot_config: RobotConfig | None = None,
                 recording_dir: str | Path | None = None, **_ignored: Any) -> None:
        name = scene or "cluster4"
        if name not in SCENES:
            raise ValueError(f"unknown scene {name!r}; known: {', '.join(SCENES)}")
        cfg = robot_config or RobotConfig().with_camera(**DEFAULT_CAMERA)
        scene_seq = np.random.SeedSequence(int(seed)).spawn(2)[0]
        robot = PybulletRobot(cfg, name, seed=int(scene_seq.generate_state(1)[0]))
        super().__init__(robot, name, seed, radius=radius, tracker=tracker,
                         recording_dir=recording_dir)


def make_sim_episode(**kw: Any) -> SimEpisode:
    """The factory `nudge serve --robot sim` uses (server.sessions.ROBOT_FACTORIES)."""
    return SimEpisode(**kw)
