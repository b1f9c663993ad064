"""The worlds the experiments push in: the synthetic scenes of `core.segmentation.synthetic`
or the pybullet robot with the part tracker (`robots.episodes.segmentation`), behind one small
interface.

A world knows its interaction log so far, which parts can be pushed, and the ground truth
(evaluation only); it can push a part, apply the scene's operator move (not a push: no step
is logged), and save and restore its state so that two policies can start from the same one.

A world's scene is a layout name of `LAYOUTS` or, for the pybullet world, the path of a scene
file (`robots.scene_file`, nudge.scene/1); the synthetic world has layouts only.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

import numpy as np

from core.segmentation.gibbs import GibbsConfig, Posterior, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.movement import Rates
from core.segmentation.policy import random_push, rank_pushes
from core.segmentation.synthetic import SyntheticConfig, SyntheticScene

#: Experiment layouts: synthetic settings and the pybullet scene of the same layout.
LAYOUTS: dict[str, tuple[dict[str, Any], str]] = {
    "cluster4": ({"n_objects": 4}, "cluster4"),
    "cluster3_far2": ({"n_objects": 3, "n_out_of_reach": 2}, "cluster3_far2"),
    "cluster3_isolated1": ({"n_objects": 4, "cluster_sizes": (3, 1)}, "cluster3_isolated1"),
}


class World(Protocol):
    def log(self) -> InteractionLog: ...
    def candidates(self) -> np.ndarray: ...
    def found(self) -> np.ndarray | None: ...
    def push(self, part: int) -> None: ...
    def operator_move(self) -> None: ...
    def save(self) -> Any: ...
    def restore(self, state: Any) -> None: ...
    def close(self) -> None: ...


def _is_file(scene: str) -> bool:
    from robots.scene_file import is_scene_file

    return scene not in LAYOUTS and is_scene_file(str(scene))


class SyntheticWorld:
    def __init__(self, layout: str, rng: np.random.Generator, horizon: int = 15) -> None:
        if layout not in LAYOUTS:
            raise ValueError(f"the synthetic world has layouts only ({', '.join(LAYOUTS)}), "
                             f"not {layout!r}: use the sim world for scene files")
        self.scene = SyntheticScene(SyntheticConfig(horizon=horizon, **LAYOUTS[layout][0]), rng)

    def log(self) -> InteractionLog:
        return self.scene.log()

    def candidates(self) -> np.ndarray:
        return self.scene.candidates()

    def found(self) -> None:
        return None  # the synthetic scene's log holds what its observations saw

    def push(self, part: int) -> None:
        self.scene.push(part)

    def operator_move(self) -> None:
        self.scene.operator_move()

    def save(self) -> Any:
        return copy.deepcopy(self.scene)

    def restore(self, state: Any) -> None:
        self.scene = copy.deepcopy(state)

    def close(self) -> None:
        pass


class SimWorld:
    """The pybullet robot through the segmentation episode the dashboard drives (in this
    process): the same plans, the same log growth (`InteractionLog.extend`).

    `scene`: a layout name of `LAYOUTS` or the path of a scene file (placed as the file
    says; `seed` then drives the tracker's stream only)."""

    def __init__(self, scene: str, seed: int) -> None:
        from robots.episodes.segmentation import SimEpisode

        if scene not in LAYOUTS and not _is_file(scene):
            raise ValueError(f"unknown layout {scene!r}: use {', '.join(LAYOUTS)} or a scene "
                             "file (.json)")
        self.episode = SimEpisode(scene=LAYOUTS[scene][1] if scene in LAYOUTS else str(scene),
                                  seed=seed)
        first = self.episode.reset()
        self._log = InteractionLog(first.n_parts, np.zeros(0, np.int64),
                                   np.zeros((0, first.n_parts), np.int8),
                                   positions=first.positions)
        self._view = self.episode.parts()

    def log(self) -> InteractionLog:
        truth = self.episode.ground_truth()
        return self._log.with_ground_truth(truth[: self._log.n_parts])

    def candidates(self) -> np.ndarray:
        return np.flatnonzero(self._view.reachable[: self._log.n_parts])

    def found(self) -> np.ndarray:
        """(N,) the parts the latest observation found (a rescan's too: it logs no row)."""
        return np.asarray(self._view.found[: self._log.n_parts], bool)

    def push(self, part: int) -> None:
        plan = self._view.plans[int(part)]
        if plan is None:
            raise ValueError(f"part {part} has no planned push")
        out = self.episode.push(plan)
        self._log = self._log.extend(out.action, out.observed, out.n_parts, out.positions)
        self._view = self.episode.parts()

    def operator_move(self) -> None:
        """The scene's scripted operator moves (cluster3_far2: one per far object; a scene
        file: its `operator_moves`), one rescan each (each rescan applies the next move)."""
        for _ in range(len(self.episode.robot.scene.operator_moves)):
            out = self.episode.rescan()
            self._log = self._log.extend(None, out.observed, out.n_parts, out.positions)
        self._view = self.episode.parts()

    def save(self) -> Any:
        return (self.episode.save_scene(), self._log)

    def restore(self, state: Any) -> None:
        self.episode.restore_scene(state[0])
        self._log = state[1]
        self._view = self.episode.parts()

    def close(self) -> None:
        self.episode.close()


def make_world(kind: str, scene: str, seed_seq: np.random.SeedSequence, horizon: int = 15
               ) -> SyntheticWorld | SimWorld:
    """The world `kind` ("synthetic" or "sim") on `scene` (a layout name; for "sim" also a
    scene-file path), seeded from `seed_seq`; ValueError for a scene file in the synthetic
    world."""
    if kind == "synthetic":
        return SyntheticWorld(scene, np.random.default_rng(seed_seq), horizon)
    if kind == "sim":
        return SimWorld(scene, int(seed_seq.generate_state(1)[0]))
    raise ValueError(f"unknown world {kind!r}: use synthetic or sim")


def calibration_posteriors(kind: str, n_scenes: int, pushes: int, seed_seq: np.random.SeedSequence,
                           progress: Any = None, scenes: Sequence[str] | None = None
                           ) -> Iterator[Posterior]:
    """The earlier data of Sec. IV-C: for each of `n_scenes` cluster4 scenes (or each scene of
    `scenes`, layout names or scene files, when given: `n_scenes` is then unused) pushed
    `pushes` times at random, the posterior (400 samples) of its log."""
    chosen = list(scenes) if scenes else ["cluster4"] * n_scenes
    for ss, scene in zip(seed_seq.spawn(len(chosen)), chosen, strict=True):
        world_ss, rng_ss = ss.spawn(2)
        rng = np.random.default_rng(rng_ss)
        world = make_world(kind, scene, world_ss, pushes)
        try:
            for _ in range(pushes):
                cand = world.candidates()
                if len(cand) == 0:
                    break  # every object pushed out of reach
                world.push(random_push(cand, rng))
            yield sample_posterior(world.log(), GibbsConfig(n_samples=400), rng)
        finally:
            world.close()
        if progress is not None:
            progress.update(1)


def calibrate_rates(kind: str, n_scenes: int, pushes: int, seed_seq: np.random.SeedSequence,
                    progress: Any = None, scenes: Sequence[str] | None = None) -> Rates:
    """MAP rates from earlier data (Sec. IV-C, `calibration_posteriors`, on `scenes` when
    given), each sample's rates canonicalised (the m <-> 1 - m symmetry), averaged over
    scenes."""
    found = [post.map_rates().as_array()
             for post in calibration_posteriors(kind, n_scenes, pushes, seed_seq, progress,
                                                scenes)]
    return Rates(*map(float, np.mean(found, axis=0)))


def choose(policy: str, world: World, post: Posterior | None, rng: np.random.Generator
           ) -> tuple[int | None, float]:
    """The part the policy pushes, and its expected information gain (NaN for random); part
    None when no part can be pushed (every object out of reach)."""
    cand = world.candidates()
    if len(cand) == 0:
        return None, float("nan")
    if policy == "random":
        return random_push(cand, rng), float("nan")
    if policy == "mi":
        if post is None:
            raise ValueError("the mutual-information policy needs the posterior")
        best = rank_pushes(post, world.log(), cand, rng, found=world.found())[0]
        return best.part, best.gain
    raise ValueError(f"unknown policy {policy!r}")
