"""A robot-free segmentation episode: a table of rigid objects, each cut into parts.

It speaks the episode protocol of `server.sessions` (reset / parts / push / rescan /
ground_truth / save_scene / restore_scene / stop / reset_stop) without pybullet, so the
service runs (`nudge serve --robot synthetic`) and its tests are fast where the question is
the service and not the physics. Physics here is the ideal the paper's observation model
assumes: pushing a part moves every part of its object by `push_m` along the direction, an
object touched by the moving one moves too (a contact, with probability `p_contact`), and
each part is missed by the tracker with probability `p_miss` (observation -1). Hidden parts
(under the first object) are born when that object first moves.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np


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

    def reset(self) -> dict[str, Any]:
        """The first look at the scene: the parts that exist now."""
        return {"n_parts": self.n_visible(), "positions": self.centres()[: self.n_visible()].tolist()}

    def n_visible(self) -> int:
        # Hidden parts are last, so the visible ones are a prefix: ids never change.
        return int(self.n_parts - np.sum(self.hidden))

    def centres(self) -> np.ndarray:
        """(N, 3) metres, robot frame: the current centre of every part."""
        return self.obj_position[self.labels] + self.part_offset

    def parts(self) -> dict[str, Any]:
        """Part geometry for the 3-D view and the push planner (visible parts only).

        centres (N, 3) m, normals (N, 3) unit (here: away from the scene centre, horizontal),
        reachable (N,) bool, clouds: N arrays (M_i, 3) float32 m in the robot frame."""
        n = self.n_visible()
        c = self.centres()[:n]
        normals = c * np.array([1.0, 1.0, 0.0])
        norm = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.where(norm > 1e-9, -normals / np.maximum(norm, 1e-9), np.array([1.0, 0, 0]))
        reachable = np.linalg.norm(c[:, :2], axis=1) <= self.workspace_m
        clouds = [self._clouds[i] + c[i].astype(np.float32) for i in range(n)]
        return {
            "centres": c.tolist(),
            "normals": normals.tolist(),
            "reachable": reachable.tolist(),
            "clouds": clouds,
        }

    def push(self, part: int, direction: list[float] | None = None) -> dict[str, Any]:
        """Push `part` by push_m along `direction` (unit, robot frame; default its normal).

        Returns {"action", "observed" (N_after,) 1/0/-1, "n_parts", "positions"} where parts
        born by this push come last. ValueError for an unknown or unreachable part."""
        n = self.n_visible()
        if not isinstance(part, int | np.integer) or not 0 <= part < n:
            raise ValueError(f"part {part} is not a part of this scene (0..{n - 1})")
        info = self.parts()
        if not info["reachable"][part]:
            raise ValueError(f"part {part} is outside the workspace")
        d = np.asarray(info["normals"][part] if direction is None else direction, float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-6:
            raise ValueError("direction must be a non-zero 3-vector")
        d = d / np.linalg.norm(d)
        d[2] = 0.0  # pushes are along the table
        if np.linalg.norm(d) < 1e-6:
            raise ValueError("a vertical direction cannot push along the table")
        d /= np.linalg.norm(d)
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

    def rescan(self) -> dict[str, Any]:
        """Look again after the operator changed the scene by hand; nothing is pushed."""
        n = self.n_visible()
        return {"action": None, "observed": [-1] * n, "n_parts": n, "positions": self.centres()[:n].tolist()}

    def _observe(self, action: int, moved_objs: set[int]) -> dict[str, Any]:
        n = self.n_visible()
        moved = np.isin(self.labels[:n], list(moved_objs)).astype(np.int8)
        miss = self._rng.random(n) < self.p_miss
        miss[action] = False  # the pushed part is watched closely
        observed = np.where(miss, -1, moved).astype(int)
        newly = self.born[:n] == self.n_steps
        observed[newly & (self.n_steps > 0)] = -1  # first seen now: no "before" to compare
        return {
            "action": int(action),
            "observed": observed.tolist(),
            "n_parts": n,
            "positions": self.centres()[:n].tolist(),
        }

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
        }

    def restore_scene(self, state: dict[str, Any]) -> None:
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


def dense_episode(scene: str | None = None, seed: int = 0) -> SyntheticEpisode:
    """A synthetic scene of 20 parts x 1000 points = 20k points (the 3-D stream benchmark)."""
    return SyntheticEpisode(scene, seed, parts_per_object=5, n_hidden=0, points_per_part=1000)
