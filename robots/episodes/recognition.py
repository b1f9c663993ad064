"""A recognition episode on the simulated in-hand set-up (Browatzki et al.): the object in
the hand, the particle filter over (object, viewpoint), the viewpoint planner.

It implements `robots.episodes.protocol.RecognitionEpisode` (results: the dataclasses of
`robots.episodes.types`), and also gives `history()` (every iteration, for the benchmark).
Viewpoints are [elevation, azimuth] in degrees in the hand frame (Eq. 1-2), the elevation
the polar angle of `core.recognition.view_sphere` (0..180). `scene`
names the object set, optionally with the held object: "cups", "boxes", "cups:cup-plain", or
an object-set file (`nudge.object-set/1`, `robots.object_set_file`) "path/set.json" or
"path/set.json:object"; without an object the seed picks one. The set's library is taught on first use and cached
on disk (`cache`, default ~/.cache/nudge/recognition), so later episodes load it.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from core.recognition import particle_filter as pf
from core.recognition.background import remove_background
from core.recognition.calibration import normalising_dims, scale_map, with_scale
from core.recognition.exploration import ExplorationConfig
from core.recognition.features import view_features
from core.recognition.planners import PlannerConfig, PlanningMaps, expected_entropy
from core.recognition.recogniser import Iteration, Recogniser, RecognitionConfig
from core.recognition.view_sphere import normalize
from robots.episodes.scenes import parse_object_scene
from robots.episodes.types import (
    HeldPanel,
    InHandScene,
    Particles,
    RecognitionBelief,
    ViewCandidate,
)
from robots.inhand import InHandConfig, InHandRobot, forward, learned_calibration, learned_library
from robots.recognition_objects import object_set, set_label

#: neighbours of the kNN baseline's guess shown beside the filter's belief
KNN_K = 3


def _default_cache() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nudge" / "recognition"


def parse_scene(scene: str | None) -> tuple[str, str | None]:
    """"cups" -> ("cups", None); "cups:cup-plain" -> ("cups", "cup-plain")."""
    return parse_object_scene(scene)


class RecognitionEpisode:
    """One object in the hand, recognised by turning it (seeded, restorable).

    criterion: the planner ("variance", "entropy", "random"); resampling: "bootstrap" or
    "paper"; grasp_jitter_deg: the unknown turn of the object in the hand is uniform within
    +-this; n_display: particles reported for the 3-D view (the heaviest);
    calibration_views: held-out views per object rendered (once, cached beside the library)
    for the per-cell likelihood scale of `core.recognition.calibration`, as the benchmark
    uses by default (0: the single library-wide sigma).
    """

    def __init__(self, scene: str | None = None, seed: int = 0, *, cache: str | Path | None = None,
                 particles: int = 75, criterion: str = "variance", resampling: str = "bootstrap",
                 grasp_jitter_deg: float = 10.0, max_frames: int = 320, n_display: int = 600,
                 move_seconds: float = 0.0, calibration_views: int = 120) -> None:
        set_name, obj = parse_scene(scene)
        # The episode runs in its own process: one BLAS/OpenMP thread for all its small
        # products (threads only slow them down, badly so on a busy machine).
        threadpool_limits(1)
        self.set_name = set_name
        self.scene = f"{set_name}:{obj}" if obj else set_name
        self.seed = int(seed)
        specs = object_set(set_name)
        self.names = [s.name for s in specs]
        if obj is not None and obj not in self.names:
            raise ValueError(f"no object {obj!r} in the {set_name} set ({', '.join(self.names)})")
        self.robot_config = InHandConfig()
        self.library = learned_library(set_label(set_name), specs, Path(cache) if cache else _default_cache(),
                                       seed=0, robot_config=self.robot_config,
                                       exploration=ExplorationConfig(max_frames=max_frames,
                                                                     region=self.robot_config.region))
        self.maps = self.library.maps()
        if calibration_views < 0:
            raise ValueError("calibration_views must be non-negative")
        sigma = self.library.calibrated_sigma()
        scale_dims = 0.0
        if calibration_views > 0:
            views = learned_calibration(self.library.folder, specs, int(calibration_views),
                                        float(grasp_jitter_deg), 0, self.robot_config,
                                        self.library.features)
            # the normaliser of the per-cell scale, as the benchmark's --scale-dims auto
            scale_dims = normalising_dims(self.maps, views, sigma)
            self.maps = with_scale(self.maps, scale_map(self.maps, views))
        self.config = RecognitionConfig(
            filter=pf.FilterConfig(particles_per_object=particles, sigma=sigma,
                                   scale_dims=scale_dims, resampling=resampling,
                                   region=self.robot_config.region),  # type: ignore[arg-type]
            planner=PlannerConfig(criterion=criterion, max_levels=3),  # type: ignore[arg-type]
            region=self.robot_config.region)
        self.pmaps = PlanningMaps(self.maps)
        s_world, s_robot, s_filter = np.random.SeedSequence(self.seed).spawn(3)
        world = np.random.default_rng(s_world)
        self.true_index = self.names.index(obj) if obj else int(world.integers(len(specs)))
        self.grasp_yaw_deg = float(world.uniform(-grasp_jitter_deg, grasp_jitter_deg))
        self.start = self.robot_config.region.sample_uniform(world, 1)[0]
        self.spec = specs[self.true_index]
        self.robot = InHandRobot(self.robot_config, np.random.default_rng(s_robot))
        self._rng = np.random.default_rng(s_filter)
        self.rec = Recogniser(self.maps, self.config, self.pmaps)
        self._knn = self.library.knn()
        self._knn_names = [str(n) for n in self.library.objects]
        self._views: list[np.ndarray] = []  # the features of every look, for the kNN guess
        self.n_display = int(n_display)
        self.move_seconds = float(move_seconds)
        self._stopped = False

    # ------------------------------------------------------------------ protocol

    def _look(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        img, vp = self.robot.look(target)
        return view_features(*remove_background(img, self._rng), self.library.features), vp

    check_scene = staticmethod(parse_object_scene)

    def _belief(self) -> RecognitionBelief:
        it = self.rec.history[-1]
        return RecognitionBelief(tuple(self.names), normalize(it.viewpoint),
                                 np.asarray(it.probabilities, float), float(it.entropy),
                                 self._knn_guess())

    def _knn_guess(self) -> tuple[str, float] | None:
        """The vision-only baseline (Sec. VI, k = 3 as `nudge bench recognition`'s "knn") on
        the views seen so far: its most probable object and that probability."""
        if not self._views:
            return None
        p = self._knn.sequence_probabilities(np.asarray(self._views), KNN_K)[-1]
        k = int(np.argmax(p))
        return self._knn_names[k], float(p[k])

    def reset(self) -> RecognitionBelief:
        """The object is put in the hand, turned to the start viewpoint, and seen once."""
        self.robot.hold(self.spec, self.grasp_yaw_deg)
        z, vp = self._look(self.start)
        self._views = [z]
        self.rec.start(self._rng, z, vp)
        return self._belief()

    def _require_started(self) -> None:
        if not self.rec.started:
            raise ValueError("the episode has not been reset yet")

    def candidates(self) -> list[ViewCandidate]:
        """The planner's viewpoint first, then the best cells of its first raster (score:
        expected information gain in nats, or the variance criterion D; 0 for random)."""
        self._require_started()
        # Planning must not consume the filter's stream (a proposal may be rejected).
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(9, len(self.rec.history))))
        prop = self.rec.propose(rng)
        out = [ViewCandidate(normalize(np.asarray(prop.viewpoint, float)), float(prop.score))]
        for v, sc in zip(prop.alternatives, prop.alternative_scores, strict=True):
            out.append(ViewCandidate(normalize(np.asarray(v, float)), float(sc)))
        return out

    def rotate(self, viewpoint: np.ndarray | list[float]) -> RecognitionBelief:
        """Turn the object to `viewpoint` [elevation, azimuth] (degrees, inside the reachable
        region), look, update the belief. ValueError for a viewpoint that cannot be reached."""
        self._require_started()
        v = np.asarray(viewpoint, dtype=float)
        if v.shape != (2,) or not np.all(np.isfinite(v)):
            raise ValueError("viewpoint must be [elevation, azimuth] in degrees")
        region = self.robot_config.region
        if not region.contains(v, margin_deg=1e-6):
            raise ValueError(f"viewpoint {v.tolist()} is outside the reachable region (elevation "
                             f"{region.el_min:g}..{region.el_max:g}, azimuth {region.az_min:g}..{region.az_max:g})")
        if self._stopped:
            raise RuntimeError("stop is latched")
        t_end = time.monotonic() + self.move_seconds
        while time.monotonic() < t_end:  # bounded-speed motion; the latch aborts it
            if self._stopped:
                raise RuntimeError("rotation aborted: stop latched")
            time.sleep(0.01)
        z, vp = self._look(v)
        self._views.append(z)
        self.rec.observe(self._rng, vp, z)
        return self._belief()

    def particles(self) -> Particles:
        """The heaviest particles for the view sphere display: (P, 2) viewpoints [el, az]
        degrees on the object's sphere, (P,) object index, (P,) weights summing to 1."""
        self._require_started()
        st = self.rec.state
        assert st is not None
        n = min(self.n_display, len(st.log_weights))
        idx = np.argsort(-st.log_weights, kind="stable")[:n]
        w = np.exp(st.log_weights[idx] - st.log_weights[idx].max())
        # The filter keeps its particles on the unnormalised chart; show the canonical point.
        return Particles(normalize(st.viewpoints[idx]), st.objects[idx].astype(np.int64),
                         w / w.sum())

    def display(self) -> InHandScene:
        """The set-up for the 3-D view: the held object's pieces and pose, the hand, the
        head camera, and the expected entropy (Eq. 17-20, nats) of P(object) after turning to
        each cell of the planner's first raster (whatever the planning criterion; no random
        stream is used). A few hundred milliseconds at most on the default set."""
        from scipy.spatial.transform import Rotation

        from robots.sim import look_at

        c = self.robot_config
        R_world_hand, p_object, _ = forward(self.robot.q, c)
        T_hand = np.eye(4)
        T_hand[:3, :3] = R_world_hand
        T_object = np.eye(4)
        T_object[:3, :3] = R_world_hand @ Rotation.from_euler(
            "z", self.robot.grasp_yaw_deg, degrees=True).as_matrix()
        T_object[:3, 3] = p_object
        held = self.robot.spec
        panels = () if held is None else tuple(
            HeldPanel(p.shape, tuple(p.centre), tuple(p.half_extents), float(p.yaw), tuple(p.rgb))
            for p in held.panels)
        if held is not None and held.model is not None:
            # A model from a set file is shown as its bounding box (centred on the object).
            half = tuple(float(v) / 2 for v in held.model.box[:3])
            panels = (HeldPanel("box", (0.0, 0.0, 0.0), half, 0.0, (0.7, 0.7, 0.68)),)
        cells, h = np.zeros((0, 2)), np.zeros(0)
        if self.rec.state is not None and self.rec.history:
            cells = c.region.grid(*self.config.planner.grid)
            with threadpool_limits(1):
                h = expected_entropy(self.rec.state, self.rec.history[-1].viewpoint, cells,
                                     self.pmaps, self.config.filter, self.config.planner)
        return InHandScene("" if held is None else held.name, panels, T_object, T_hand,
                           look_at(np.asarray(c.eye_m, float), p_object), float(c.fov_deg),
                           np.asarray(cells, float), np.asarray(h, float))

    def ground_truth(self) -> str:
        return self.names[self.true_index]

    def history(self) -> dict[str, Any]:
        """Every iteration so far: viewpoint, action, P(object), entropy, and the true
        object's probability (for the quality view)."""
        return {"objects": list(self.names), "iterations": [
            {"viewpoint": it.viewpoint.tolist(), "action": it.action.tolist(),
             "probabilities": it.probabilities.tolist(), "entropy": float(it.entropy),
             "true_probability": float(it.probabilities[self.true_index])}
            for it in self.rec.history]}

    def save_scene(self) -> dict[str, Any]:
        """JSON-able state: the robot, the filter, the history, the random streams."""
        st = self.rec.state
        return {
            "robot": self.robot.save_state(),
            "filter": None if st is None else {
                "objects": st.objects.tolist(), "viewpoints": st.viewpoints.tolist(),
                "log_weights": st.log_weights.tolist(), "t": st.t},
            "history": self.history()["iterations"],
            "rng": self._rng.bit_generator.state,
            "knn_views": [np.asarray(z, float).tolist() for z in self._views],
        }

    def restore_scene(self, state: dict[str, Any]) -> None:
        self.robot.restore_state(state["robot"], self.spec)
        f = state["filter"]
        self.rec.state = None if f is None else pf.FilterState(
            np.asarray(f["objects"], np.int64), np.asarray(f["viewpoints"], float),
            np.asarray(f["log_weights"], float), int(f["t"]))
        self.rec.history = [Iteration(np.asarray(h["viewpoint"], float), np.asarray(h["action"], float),
                                      np.asarray(h["probabilities"], float), float(h["entropy"]))
                            for h in state["history"]]
        self._rng.bit_generator.state = state["rng"]
        self._views = [np.asarray(z, float) for z in state.get("knn_views") or []]

    def stop(self) -> None:
        self._stopped = True

    def reset_stop(self) -> None:
        self._stopped = False

    def close(self) -> None:
        self.robot.close()
