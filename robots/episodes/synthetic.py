"""Robot-free episodes: a table of rigid objects cut into parts, and objects recognised by turning.

They implement the protocols of `robots.episodes.protocol` without pybullet, so the service
runs (`nudge serve --robot synthetic`) and its tests are fast where the question is the
service and not the physics. Physics here is the ideal the paper's observation model
assumes: pushing a part moves every part of its object by `push_m` along the direction, an
object touched by the moving one moves too (a contact, with probability `p_contact`), and
each part is missed by the tracker with probability `p_miss` (observation -1). Hidden parts
(under the first object) are born when that object first moves.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from core.recognition.knn import KnnRecogniser
from robots.episodes.types import (
    FirstLook,
    Particles,
    PartsView,
    PlannedPush,
    PushOutcome,
    RecognitionBelief,
    ViewCandidate,
)


class SyntheticEpisode:
    """A seeded synthetic scene; all I/O is plain lists and numpy arrays (picklable)."""

    def __init__(
        self,
        scene: str | None = None,
        seed: int = 0,
        *,
        n_objects: int = 4,
        parts_per_object: int = 3,
        n_hidden: int = 1,
        points_per_part: int = 400,
        push_m: float = 0.06,
        p_miss: float = 0.05,
        p_contact: float = 0.1,
        push_seconds: float = 0.0,
        workspace_m: float = 0.5,
        lose_missed: bool = False,
    ) -> None:
        if n_objects < 1 or parts_per_object < 1 or n_hidden < 0 or points_per_part < 1:
            raise ValueError("synthetic scene needs at least one object with one part")
        self.scene = scene or "synthetic"
        self.seed = int(seed)
        self.push_m = float(push_m)
        self.p_miss = float(p_miss)
        self.p_contact = float(p_contact)
        self.push_seconds = float(push_seconds)
        self.workspace_m = float(workspace_m)
        # As the pybullet tracker: a part missed in the latest observation is "not found"
        # (its place unknown) and is not offered for a push until it is seen again.
        self.lose_missed = bool(lose_missed)
        self.missed = np.zeros(0, bool)
        scene_rng, self._rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(2)
        )
        # Objects on a ring around the origin of the table; parts scattered 2-4 cm from the
        # object's centre; hidden parts belong to object 0 (revealed when it moves).
        angles = np.linspace(0, 2 * np.pi, n_objects, endpoint=False)
        obj_centres = np.stack(
            [0.25 * np.cos(angles), 0.25 * np.sin(angles), np.full(n_objects, 0.03)], axis=1
        )
        labels: list[int] = []
        offsets: list[np.ndarray] = []
        for k in range(n_objects):
            for _ in range(parts_per_object):
                labels.append(k)
                offsets.append(np.r_[scene_rng.uniform(-0.04, 0.04, 2), 0.0])
        for _ in range(n_hidden):
            labels.append(0)
            offsets.append(np.r_[scene_rng.uniform(-0.02, 0.02, 2), -0.02])
        self.labels = np.asarray(labels, np.int64)
        self.n_parts = len(labels)
        self.part_offset = np.asarray(offsets)  # (N, 3) metres, in the object's frame
        self.obj_position = obj_centres  # (K, 3) metres, robot frame
        self.born = np.zeros(self.n_parts, np.int64)
        self.hidden = np.zeros(self.n_parts, bool)
        self.hidden[self.n_parts - n_hidden :] = True
        self.n_steps = 0
        self._clouds = [
            scene_rng.normal(0, 0.012, (points_per_part, 3)).astype(np.float32)
            for _ in range(self.n_parts)
        ]
        self._stopped = False

    # ------------------------------------------------------------------ protocol

    def reset(self) -> FirstLook:
        """The first look at the scene: the parts that exist now."""
        n = self.n_visible()
        return FirstLook(n, self.centres()[:n].copy())

    def n_visible(self) -> int:
        # Hidden parts are last, so the visible ones are a prefix: ids never change.
        return int(self.n_parts - np.sum(self.hidden))

    def centres(self) -> np.ndarray:
        """(N, 3) metres, robot frame: the current centre of every part."""
        return self.obj_position[self.labels] + self.part_offset

    def _found(self, n: int) -> np.ndarray:
        if not self.lose_missed:
            return np.ones(n, bool)
        return ~np.r_[self.missed, np.zeros(max(0, n - len(self.missed)), bool)][:n]

    def _normals(self, c: np.ndarray) -> np.ndarray:
        """Outward normals: horizontal, away from the table's centre."""
        h = c * np.array([1.0, 1.0, 0.0])
        norm = np.linalg.norm(h, axis=1, keepdims=True)
        return np.where(norm > 1e-9, h / np.maximum(norm, 1e-9), np.array([-1.0, 0, 0]))

    def _make_plan(self, part: int, direction: np.ndarray | None) -> PlannedPush:
        n = self.n_visible()
        if isinstance(part, bool) or not isinstance(part, int | np.integer) or not 0 <= part < n:
            raise ValueError(f"part {part} is not a part of this scene (0..{n - 1})")
        if not self._found(n)[part]:
            raise ValueError(f"part {part} was not found in the latest observation; "
                             "where it is now is not known")
        c = self.centres()[part]
        if np.linalg.norm(c[:2]) > self.workspace_m:
            raise ValueError(f"part {part} is outside the workspace")
        d = -self._normals(c[None])[0] if direction is None else np.asarray(direction, float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d[:2]) < 1e-6:
            raise ValueError("direction must be a finite 3-vector with a horizontal part")
        d = np.r_[d[:2], 0.0] / np.linalg.norm(d[:2])
        return PlannedPush(int(part), c - 0.05 * d, d, 0.05 + self.push_m)

    def parts(self) -> PartsView:
        """The visible parts, their outward normals and a planned push into each (none for a
        part outside the workspace or, with `lose_missed`, missed in the latest look)."""
        n = self.n_visible()
        c = self.centres()[:n]
        plans = []
        for i in range(n):
            try:
                plans.append(self._make_plan(i, None))
            except ValueError:
                plans.append(None)
        clouds = tuple(self._clouds[i] + c[i].astype(np.float32) for i in range(n))
        return PartsView(c, self._normals(c), self._found(n), tuple(plans), clouds)

    def plan(self, part: int, direction: np.ndarray | list[float] | None = None) -> PlannedPush:
        """The push of `part` (default: against its outward normal). ValueError if none."""
        return self._make_plan(part, None if direction is None else np.asarray(direction, float))

    def push(self, plan: PlannedPush) -> PushOutcome:
        """Execute `plan`: every part of the pushed object moves by push_m along its direction.

        Returns the observation; parts born by this push come last. ValueError for a plan of
        an unknown, missed or unreachable part, or a bad direction."""
        if not isinstance(plan, PlannedPush):
            raise ValueError("push takes a PlannedPush (plan it with parts() or plan())")
        part = plan.part
        self._make_plan(part, None)  # the part is known, found and within reach
        d = np.asarray(plan.direction, float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d[:2]) < 1e-6:
            raise ValueError("a plan's direction must be a finite 3-vector with a horizontal part")
        d = np.r_[d[:2], 0.0] / np.linalg.norm(d[:2])  # pushes are along the table
        if self._stopped:
            raise RuntimeError("stop is latched")
        t_end = time.monotonic() + self.push_seconds
        while time.monotonic() < t_end:  # bounded-speed motion; the latch aborts it
            if self._stopped:
                raise RuntimeError("push aborted: stop latched")
            time.sleep(0.01)
        obj = int(self.labels[part])
        moved_objs = {obj}
        for k in range(len(self.obj_position)):
            if k != obj and self._rng.random() < self.p_contact:
                moved_objs.add(k)
        for k in moved_objs:
            self.obj_position[k] += self.push_m * d
        self.n_steps += 1
        if 0 in moved_objs and np.any(self.hidden):
            self.born[self.hidden] = self.n_steps
            self.hidden[:] = False
        return self._observe(part, moved_objs)

    def rescan(self) -> PushOutcome:
        """Look again after the operator changed the scene by hand; nothing is pushed."""
        n = self.n_visible()
        return PushOutcome(None, np.full(n, -1, np.int8), n, self.centres()[:n].copy())

    def _observe(self, action: int, moved_objs: set[int]) -> PushOutcome:
        n = self.n_visible()
        moved = np.isin(self.labels[:n], list(moved_objs)).astype(np.int8)
        miss = self._rng.random(n) < self.p_miss
        miss[action] = False  # the pushed part is watched closely
        observed = np.where(miss, -1, moved).astype(int)
        newly = self.born[:n] == self.n_steps
        observed[newly & (self.n_steps > 0)] = -1  # first seen now: no "before" to compare
        self.missed = miss & ~newly
        return PushOutcome(int(action), observed.astype(np.int8), n, self.centres()[:n].copy())

    def ground_truth(self) -> list[int]:
        """The object of every visible part."""
        return self.labels[: self.n_visible()].tolist()

    def save_scene(self) -> dict[str, Any]:
        """JSON-able scene state (object poses, tracker randomness, step count)."""
        return {
            "obj_position": self.obj_position.tolist(),
            "hidden": self.hidden.tolist(),
            "born": self.born.tolist(),
            "n_steps": self.n_steps,
            "rng": self._rng.bit_generator.state,
            "missed": self.missed.tolist(),
        }

    def restore_scene(self, state: dict[str, Any]) -> None:
        self.missed = np.asarray(state.get("missed", []), bool)
        self.obj_position = np.asarray(state["obj_position"], float)
        self.hidden = np.asarray(state["hidden"], bool)
        self.born = np.asarray(state["born"], np.int64)
        self.n_steps = int(state["n_steps"])
        self._rng.bit_generator.state = state["rng"]

    def stop(self) -> None:
        self._stopped = True

    def reset_stop(self) -> None:
        self._stopped = False

    def close(self) -> None:
        pass


def slow_episode(scene: str | None = None, seed: int = 0) -> SyntheticEpisode:
    """A synthetic scene whose pushes take 1.5 s (to stop one half-way, in tests and demos)."""
    return SyntheticEpisode(scene, seed, push_seconds=1.5)


def narrow_episode(scene: str | None = None, seed: int = 0) -> SyntheticEpisode:
    """A synthetic scene whose workspace (radius 0.24 m) leaves some parts out of reach."""
    return SyntheticEpisode(scene, seed, workspace_m=0.24)


def lossy_episode(scene: str | None = None, seed: int = 0) -> SyntheticEpisode:
    """A synthetic scene whose tracker loses a third of the parts each push, and does not
    offer a part it did not find in the latest observation (as the pybullet tracker)."""
    return SyntheticEpisode(scene, seed, p_miss=0.35, lose_missed=True)


def dense_episode(scene: str | None = None, seed: int = 0) -> SyntheticEpisode:
    """A synthetic scene of 20 parts x 1000 points = 20k points (the 3-D stream benchmark).
    The tracker misses many parts and objects often touch, so the posterior stays uncertain
    and the view's sample colouring keeps changing (an unchanged colouring is not re-sent)."""
    return SyntheticEpisode(scene, seed, parts_per_object=5, n_hidden=0, points_per_part=1000,
                            p_miss=0.35, p_contact=0.35)


class SyntheticRecognitionEpisode:
    """A robot-free recognition episode: one of K objects is held; turning it to a viewpoint
    shows a 2-D feature that depends on the object and the viewpoint, plus noise.

    It implements `robots.episodes.protocol.RecognitionEpisode`. The belief is exact
    (a Bayes filter over the objects given the commanded viewpoints; the paper's filter is
    over (object, viewpoint) because the in-hand pose is uncertain, here it is known), and
    the particles for the 3-D view are drawn from it around the viewpoints seen so far.
    Candidates are the grid's viewpoints ranked by the expected reduction of the entropy of
    P(object) (Monte Carlo over the feature noise, seeded), the paper's planner criterion.
    """

    #: polar elevations (core.recognition.view_sphere): 90 is the hand's equator
    ELEVATIONS = (30.0, 60.0, 90.0, 120.0, 150.0)
    AZIMUTHS = tuple(float(a) for a in range(0, 360, 45))

    def __init__(self, scene: str | None = None, seed: int = 0, *, n_objects: int = 4,
                 noise: float = 0.4, n_particles: int = 400) -> None:
        if n_objects < 2:
            raise ValueError("recognition needs at least two objects")
        self.scene = scene or "synthetic-objects"
        self.seed = int(seed)
        self.noise = float(noise)
        self.n_particles = int(n_particles)
        world_rng, self._rng = (np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(2))
        self.objects = [f"object-{k}" for k in range(n_objects)]
        self.views = np.array([(e, a) for e in self.ELEVATIONS for a in self.AZIMUTHS])  # (V, 2) deg
        # (K, V, 2) features: objects look alike from some sides (ambiguity), not from others
        base = world_rng.uniform(0, 1, (1, len(self.views), 2))
        own = world_rng.uniform(0, 1, (n_objects, len(self.views), 2))
        alike = world_rng.random(len(self.views)) < 0.5
        self.features = np.where(alike[None, :, None], base + 0.05 * own, own)
        self.true_object = int(world_rng.integers(n_objects))
        self.log_p = np.full(n_objects, -np.log(n_objects))
        self.seen: list[int] = []
        self.observations: list[np.ndarray] = []  # every feature seen, for the kNN guess
        self.view = 0
        self._stopped = False
        # the vision-only baseline: each feature matched against every (object, view) feature
        self._knn = KnnRecogniser(self.features.reshape(-1, 2),
                                  np.repeat(np.arange(n_objects), len(self.views)), n_objects)

    # ------------------------------------------------------------------ protocol

    def _nearest(self, viewpoint: list[float]) -> int:
        el, az = float(viewpoint[0]), float(viewpoint[1])
        if not (np.isfinite(el) and np.isfinite(az)) or not 0.0 <= el <= 180.0:
            raise ValueError("viewpoint must be [elevation (polar) in 0..180, azimuth] degrees")
        d_az = np.abs((self.views[:, 1] - az + 180.0) % 360.0 - 180.0)
        return int(np.argmin(np.abs(self.views[:, 0] - el) + d_az))

    def _belief(self) -> RecognitionBelief:
        p = np.exp(self.log_p - self.log_p.max())
        p /= p.sum()
        h = float(-(p[p > 0] * np.log(p[p > 0])).sum())
        knn = None
        if self.observations:
            q = self._knn.sequence_probabilities(np.asarray(self.observations), 3)[-1]
            knn = (self.objects[int(np.argmax(q))], float(q.max()))
        return RecognitionBelief(tuple(self.objects), self.views[self.view].copy(), p, h, knn)

    def reset(self) -> RecognitionBelief:
        """The object is in the hand at the first viewpoint; one look."""
        self.log_p = np.full(len(self.objects), -np.log(len(self.objects)))
        self.seen = []
        self.observations = []
        self._look(0)
        return self._belief()

    def _look(self, v: int) -> None:
        self.view = v
        o = self.features[self.true_object, v] + self._rng.normal(0, self.noise, 2)
        ll = -0.5 * np.sum((self.features[:, v] - o) ** 2, axis=1) / self.noise**2
        self.log_p = self.log_p + ll
        self.log_p -= self.log_p.max()
        self.seen.append(v)
        self.observations.append(o)

    def candidates(self) -> list[ViewCandidate]:
        """Viewpoints ranked by expected entropy reduction (nats), best first."""
        p = np.exp(self.log_p - self.log_p.max())
        p /= p.sum()
        h_now = float(-(p[p > 0] * np.log(p[p > 0])).sum())
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(7, len(self.seen))))
        gains = []
        for v in range(len(self.views)):
            ks = rng.choice(len(self.objects), size=32, p=p)
            o = self.features[ks, v] + rng.normal(0, self.noise, (32, 2))
            ll = -0.5 * np.sum((self.features[None, :, v] - o[:, None]) ** 2, axis=2) / self.noise**2
            post = np.log(p + 1e-300)[None] + ll
            post = np.exp(post - post.max(axis=1, keepdims=True))
            post /= post.sum(axis=1, keepdims=True)
            h = -(post * np.log(np.where(post > 0, post, 1))).sum(axis=1).mean()
            gains.append(h_now - float(h))
        order = np.argsort(-np.asarray(gains), kind="stable")
        return [ViewCandidate(self.views[i].copy(), float(gains[i])) for i in order]

    def rotate(self, viewpoint: np.ndarray | list[float]) -> RecognitionBelief:
        """Turn the object to the grid viewpoint nearest `viewpoint`, look, update."""
        v = self._nearest(viewpoint)
        if self._stopped:
            raise RuntimeError("stop is latched")
        self._look(v)
        return self._belief()

    def particles(self) -> Particles:
        """(P, 2) viewpoints [el, az] deg, (P,) object index, (P,) weights summing to 1."""
        p = np.exp(self.log_p - self.log_p.max())
        p /= p.sum()
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(8, len(self.seen))))
        objs = rng.choice(len(self.objects), size=self.n_particles, p=p)
        at = self.views[rng.choice(self.seen, size=self.n_particles)]
        jitter = rng.normal(0, 8.0, (self.n_particles, 2))
        vp = np.stack([np.clip(at[:, 0] + jitter[:, 0], 0, 180), (at[:, 1] + jitter[:, 1]) % 360], axis=1)
        w = p[objs] / p[objs].sum()
        return Particles(vp, objs.astype(np.int64), w)

    def ground_truth(self) -> str:
        return self.objects[self.true_object]

    def save_scene(self) -> dict[str, Any]:
        return {"log_p": self.log_p.tolist(), "seen": list(self.seen), "view": self.view,
                "rng": self._rng.bit_generator.state,
                "observations": [np.asarray(o, float).tolist() for o in self.observations]}

    def restore_scene(self, state: dict[str, Any]) -> None:
        self.log_p = np.asarray(state["log_p"], float)
        self.seen = [int(v) for v in state["seen"]]
        self.view = int(state["view"])
        self._rng.bit_generator.state = state["rng"]
        self.observations = [np.asarray(o, float) for o in state.get("observations") or []]

    def stop(self) -> None:
        self._stopped = True

    def reset_stop(self) -> None:
        self._stopped = False

    def close(self) -> None:
        pass


class RefusingEpisode(SyntheticEpisode):
    """A synthetic scene whose robot refuses the first `refuse` pushes it is asked for, as a
    robot whose motion planner finds no way does (tests: a refused proposal is replaced)."""

    def __init__(self, scene: str | None = None, seed: int = 0, *, refuse: int = 1) -> None:
        super().__init__(scene, seed)
        self.refuse = int(refuse)

    def push(self, plan: PlannedPush) -> PushOutcome:
        if self.refuse > 0:
            self.refuse -= 1
            raise ValueError(f"part {plan.part} cannot be reached by the arm from this side")
        return super().push(plan)
