"""Synthetic tabletop scenes for tests and benchmarks, harder than the model's own assumptions.

Task description: objects (discs on the table plane) stand in clusters, touching; each object
is cut into parts. Pushing a part moves its object by a few centimetres; every object touching
a moving one moves too with probability `p_contact` (co-movement, chained through contacts);
contacts are recomputed after each push, so pushed objects separate over time as on a real
table.

Randomisations: cluster layout, object sizes, parts per object, push directions, contacts,
tracker errors: a wrong location (the observation flipped) with probability `p_false` per part
and step (the paper saw about 1%), and lost parts (observation `null`) with the number of lost
steps per part drawn from the paper's Table I (65% never lost, 15% lost 1-3 of 15 steps, 9%
4-7, 11% 8-14; scaled to the horizon). Some objects can start out of reach (their parts are
seen but cannot be pushed) and be brought in by an operator move, which moves objects by hand
and logs no step (Sec. IV-C).

Success conditions belong to the caller; ground truth is the object of each part.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from core.segmentation.interaction_log import InteractionLog

#: Table I of van Hoof et al. (2014): (lost steps out of 15, low, high) and share of parts.
TABLE_I_LOSSES = ((0, 0, 0.65), (1, 3, 0.15), (4, 7, 0.09), (8, 14, 0.11))


@dataclass(frozen=True)
class SyntheticConfig:
    """Settings of a synthetic scene. Lengths in metres.

    Attributes:
        n_objects: objects within reach at the start.
        n_out_of_reach: further objects, out of reach until an operator move.
        n_clusters: clusters the reachable objects are split into (touching inside one).
        parts_per_object: inclusive range of parts per object.
        radius: inclusive range of object radii.
        push_distance: how far a moving object travels in one push.
        p_push_moves: probability that the pushed object moves at all.
        p_contact: probability that a touching neighbour of a moving object moves with it.
        p_false: probability that the tracker reports the wrong movement of a part.
        losses: the lost-steps table (low, high, share), for a horizon of 15 steps.
        horizon: number of pushes the loss schedule is drawn for.
        cluster_sizes: objects per cluster (overrides `n_clusters`), e.g. (3, 1) for a
            cluster of three and an isolated object.
    """

    n_objects: int = 4
    n_out_of_reach: int = 0
    n_clusters: int = 1
    parts_per_object: tuple[int, int] = (3, 6)
    radius: tuple[float, float] = (0.04, 0.07)
    push_distance: float = 0.05
    p_push_moves: float = 0.95
    p_contact: float = 0.3
    p_false: float = 0.01
    losses: tuple[tuple[int, int, float], ...] = TABLE_I_LOSSES
    horizon: int = 15
    cluster_sizes: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if self.n_objects < 1 or self.n_out_of_reach < 0 or self.n_clusters < 1:
            raise ValueError("need n_objects >= 1, n_out_of_reach >= 0, n_clusters >= 1")
        lo, hi = self.parts_per_object
        if not 1 <= lo <= hi:
            raise ValueError("parts_per_object must be a range 1 <= low <= high")
        for p in (self.p_push_moves, self.p_contact, self.p_false):
            if not 0.0 <= p <= 1.0:
                raise ValueError("probabilities must lie in [0, 1]")
        if self.cluster_sizes is not None and (
                sum(self.cluster_sizes) != self.n_objects or min(self.cluster_sizes) < 1):
            raise ValueError("cluster_sizes must be positive and sum to n_objects")


class SyntheticScene:
    """A scene that answers pushes with observations, and keeps the interaction log.

    The state is the object centres (K, 2), which objects are reachable, and the log so far.
    """

    def __init__(self, config: SyntheticConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        k_in, k_out = config.n_objects, config.n_out_of_reach
        k = k_in + k_out
        self.radii = rng.uniform(*config.radius, size=k)
        self.centres = np.zeros((k, 2))
        self.reachable = np.zeros(k, bool)
        self.reachable[:k_in] = True
        if config.cluster_sizes is not None:
            clusters = np.split(np.arange(k_in), np.cumsum(config.cluster_sizes)[:-1])
        else:
            clusters = np.array_split(np.arange(k_in), config.n_clusters)
        anchors = [np.array([0.55, 0.0])]
        for c in range(1, len(clusters)):
            anchors.append(np.array([0.55, 0.0]) + 0.35 * np.array([np.cos(c * 2.1), np.sin(c * 2.1)]))
        for members, anchor in zip(clusters, anchors, strict=False):
            self._place_cluster(members, anchor)
        if k_out:
            self._place_cluster(np.arange(k_in, k), np.array([1.2, 0.0]))
        parts_obj, offsets = [], []
        for obj in range(k):
            n = int(rng.integers(config.parts_per_object[0], config.parts_per_object[1] + 1))
            ang = rng.uniform(0, 2 * np.pi, n)
            rad = self.radii[obj] * 0.7 * np.sqrt(rng.uniform(0, 1, n))
            parts_obj += [obj] * n
            offsets.append(np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1))
        self.part_object = np.asarray(parts_obj, np.int64)
        self.part_offset = np.concatenate(offsets)
        n_parts = len(self.part_object)
        self.first_seen = self.part_positions()
        self._lost = self._loss_schedule(n_parts)
        self._actions: list[int] = []
        self._observed: list[np.ndarray] = []

    # -- scene geometry ---------------------------------------------------------------------

    def _place_cluster(self, members: np.ndarray, anchor: np.ndarray) -> None:
        """Objects placed one by one, each touching one already placed (a random tree)."""
        rng = self._rng
        placed: list[int] = []
        for obj in members:
            if not placed:
                self.centres[obj] = anchor
            else:
                for _ in range(100):
                    other = placed[int(rng.integers(len(placed)))]
                    ang = rng.uniform(0, 2 * np.pi)
                    d = self.radii[obj] + self.radii[other]
                    c = self.centres[other] + d * np.array([np.cos(ang), np.sin(ang)])
                    gaps = [np.linalg.norm(c - self.centres[p]) - self.radii[obj] - self.radii[p]
                            for p in placed]
                    if min(gaps) >= -1e-9:
                        break
                self.centres[obj] = c
            placed.append(int(obj))

    def contacts(self) -> np.ndarray:
        """(K, K) bool: objects touching (within 5 mm)."""
        d = np.linalg.norm(self.centres[:, None] - self.centres[None], axis=2)
        touch = d <= self.radii[:, None] + self.radii[None] + 0.005
        np.fill_diagonal(touch, False)
        return touch

    def part_positions(self) -> np.ndarray:
        """(N, 3) current part centres, metres, z = 2 cm above the table."""
        xy = self.centres[self.part_object] + self.part_offset
        return np.column_stack([xy, np.full(len(xy), 0.02)])

    def _loss_schedule(self, n_parts: int) -> np.ndarray:
        """(horizon, N) bool: the steps at which each part is lost (Table I, scaled)."""
        cfg, rng = self.config, self._rng
        shares = np.array([s for _, _, s in cfg.losses])
        lost = np.zeros((cfg.horizon, n_parts), bool)
        scale = cfg.horizon / 15.0
        for j, row in enumerate(rng.choice(len(shares), size=n_parts, p=shares / shares.sum())):
            lo, hi, _ = cfg.losses[row]
            count = int(round(rng.integers(lo, hi + 1) * scale))
            if count:
                lost[rng.choice(cfg.horizon, size=min(count, cfg.horizon), replace=False), j] = True
        return lost

    # -- acting -----------------------------------------------------------------------------

    @property
    def n_parts(self) -> int:
        return len(self.part_object)

    @property
    def ground_truth(self) -> list[int]:
        return [int(o) for o in self.part_object]

    def candidates(self) -> np.ndarray:
        """Part ids that can be pushed (their object is within reach)."""
        return np.flatnonzero(self.reachable[self.part_object])

    def push(self, part: int) -> np.ndarray:
        """Push `part`; returns the observation row (N,) int8: 1 moved, 0 still, -1 lost."""
        if part not in set(self.candidates().tolist()):
            raise ValueError(f"part {part} cannot be pushed (unknown or out of reach)")
        cfg, rng = self.config, self._rng
        k = len(self.centres)
        moving = np.zeros(k, bool)
        obj = int(self.part_object[part])
        direction = self.centres[obj] - self.centres.mean(axis=0)
        direction += rng.normal(scale=0.5 * (np.linalg.norm(direction) + 1e-3), size=2)
        direction /= np.linalg.norm(direction) + 1e-12
        if rng.uniform() < cfg.p_push_moves:
            moving[obj] = True
            touch = self.contacts()
            frontier = [obj]
            while frontier:
                a = frontier.pop()
                for b in np.flatnonzero(touch[a] & ~moving):
                    if rng.uniform() < cfg.p_contact:
                        moving[b] = True
                        frontier.append(int(b))
        self.centres[moving] += cfg.push_distance * direction
        moved = moving[self.part_object].astype(np.int8)
        flip = rng.uniform(size=self.n_parts) < cfg.p_false
        observed = np.where(flip, 1 - moved, moved).astype(np.int8)
        t = len(self._actions)
        if t < cfg.horizon:
            observed[self._lost[t]] = -1
        self._actions.append(int(part))
        self._observed.append(observed)
        return observed

    def operator_move(self) -> None:
        """Bring every out-of-reach object within reach by hand, next to the others.

        Not a push: no step is logged (the parts keep their ids and their first-seen
        positions)."""
        out = np.flatnonzero(~self.reachable)
        if len(out) == 0:
            return
        inside = np.flatnonzero(self.reachable)
        far = self.centres[inside].max(axis=0) if len(inside) else np.array([0.55, 0.0])
        self._place_cluster(out, np.array([0.55, far[1] + 0.25]))
        self.reachable[out] = True

    def log(self, provenance: dict | None = None) -> InteractionLog:
        """The interaction log so far, with the first-seen positions and the ground truth."""
        t = len(self._actions)
        observed = np.array(self._observed, np.int8).reshape(t, self.n_parts)
        prov = {"generator": "core.segmentation.synthetic", "config": asdict(self.config)}
        prov.update(provenance or {})
        return InteractionLog(
            n_parts=self.n_parts,
            actions=np.asarray(self._actions, np.int64),
            observed=observed,
            positions=self.first_seen,
            ground_truth=tuple(self.ground_truth),
            provenance=prov,
        )
