"""The interaction log D_T = {(a_t, o_t)}: the contract `nudge.interaction-log/1` of DESIGN.md.

In memory the observations are one int8 array: 1 seen moving, 0 seen still, -1 not seen
(JSON `null`; a part not yet born is -1 too). Part indices are part ids and never change.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "nudge.interaction-log/1"
MOVED, STILL, UNSEEN = 1, 0, -1

Label = int | str


@dataclass(frozen=True, eq=False)
class InteractionLog:
    """A log of pushes and the observed movement of every part.

    Attributes:
        n_parts: N, the number of parts (ids 0..N-1).
        actions: (T,) int64, the pushed part at each step.
        observed: (T, N) int8, 1 moved / 0 still / -1 not seen.
        positions: (N, 3) float64 metres in the robot frame where each part was first seen,
            or None.
        born: (N,) int64, the number of steps done when the part first existed (0: from the
            start).
        ground_truth: per part an object label or None (not labelled); None if no labels.
        provenance: free-form record of what made the log (code version, seed, settings).
    """

    n_parts: int
    actions: np.ndarray
    observed: np.ndarray
    positions: np.ndarray | None = None
    born: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    ground_truth: tuple[Label | None, ...] | None = None
    provenance: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        n = self.n_parts
        if not isinstance(n, int | np.integer) or isinstance(n, bool) or n < 1:
            raise ValueError("n_parts must be a positive integer")
        actions = np.asarray(self.actions, dtype=np.int64).reshape(-1)
        observed = np.asarray(self.observed, dtype=np.int8).reshape(len(actions), n)
        born = np.asarray(self.born, dtype=np.int64).reshape(-1)
        if born.size == 0:
            born = np.zeros(n, np.int64)
        object.__setattr__(self, "n_parts", int(n))
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "observed", observed)
        object.__setattr__(self, "born", born)
        if self.positions is not None:
            pos = np.asarray(self.positions, dtype=np.float64)
            if pos.shape != (n, 3):
                raise ValueError(f"positions must be {n} x 3, got {list(pos.shape)}")
            object.__setattr__(self, "positions", pos)
        if self.ground_truth is not None:
            object.__setattr__(self, "ground_truth", tuple(self.ground_truth))
        _validate(self)

    @property
    def n_steps(self) -> int:
        """T, the number of pushes in the log."""
        return int(self.actions.shape[0])

    def born_by(self, t: int) -> np.ndarray:
        """(N,) bool: parts that existed once t steps were done."""
        return self.born <= t

    def prefix(self, t: int) -> InteractionLog:
        """The log after its first t steps (same parts; parts born later simply unseen)."""
        if not 0 <= t <= self.n_steps:
            raise ValueError(f"prefix length {t} outside 0..{self.n_steps}")
        return replace(self, actions=self.actions[:t], observed=self.observed[:t])

    def at(self, t: int) -> InteractionLog:
        """The log as it was once t steps were done: its first t steps and only the parts
        born by then (ids are given in order of birth, so these are ids 0..n-1). The live
        session's log after step t equals this, so a belief of it is the belief shown then."""
        if not 0 <= t <= self.n_steps:
            raise ValueError(f"step {t} outside 0..{self.n_steps}")
        n = int(np.count_nonzero(self.born <= t))
        if not np.all(self.born[:n] <= t):
            raise ValueError("parts are not numbered in order of birth")
        gt = None if self.ground_truth is None else self.ground_truth[:n]
        return replace(
            self, n_parts=n, actions=self.actions[:t], observed=self.observed[:t, :n],
            positions=None if self.positions is None else self.positions[:n],
            born=self.born[:n], ground_truth=gt,
        )

    def append(self, action: int, observed: np.ndarray) -> InteractionLog:
        """A new log with one more step."""
        obs = np.asarray(observed, dtype=np.int8).reshape(1, self.n_parts)
        return replace(
            self,
            actions=np.append(self.actions, np.int64(action)),
            observed=np.concatenate([self.observed, obs], axis=0),
        )

    def extend(self, action: int | None, observed: np.ndarray | list[int], n_parts: int,
               positions: np.ndarray | list[list[float]] | None = None) -> InteractionLog:
        """The log after one observation: the one way a log grows (sessions, benchmarks).

        Parts first found in this observation enter with the next ids (`n_parts` in all now;
        `positions` (n_parts, 3) metres: where every part was first seen, the new ones'
        rows are taken). After a push (`action` a part id) a step is appended: the new parts
        exist once it is done (born = T + 1) and are unseen in its row. After a rescan
        (`action` None: the scene changed by hand) no step is logged and the new parts are
        born at T. `observed`: one value per part of the observation (1 moved, 0 still, -1
        not seen), at most n_parts long; parts it does not cover are unseen."""
        n_old, n_new = self.n_parts, int(n_parts)
        if n_new < n_old:
            raise ValueError(f"an observation cannot lose parts ({n_new} < {n_old})")
        row = np.asarray(observed, np.int64).reshape(-1)
        if len(row) > n_new:
            raise ValueError(f"{len(row)} observations for {n_new} parts")
        if row.size and not np.isin(row, (MOVED, STILL, UNSEEN)).all():
            raise ValueError("observations must be 1 (moved), 0 (still) or -1 (not seen)")
        log = self
        if n_new > n_old:
            extra = n_new - n_old
            born_at = self.n_steps + (0 if action is None else 1)
            pos = None
            if self.positions is not None and positions is not None:
                new_pos = np.asarray(positions, float).reshape(-1, 3)
                if len(new_pos) < n_new:
                    raise ValueError(f"positions for {len(new_pos)} parts, {n_new} expected")
                pos = np.concatenate([self.positions, new_pos[n_old:n_new]], axis=0)
            gt = None if self.ground_truth is None else tuple(self.ground_truth) + (None,) * extra
            log = replace(
                self, n_parts=n_new,
                observed=np.concatenate(
                    [self.observed, np.full((self.n_steps, extra), UNSEEN, np.int8)], axis=1),
                born=np.concatenate([self.born, np.full(extra, born_at, np.int64)]),
                positions=pos, ground_truth=gt)
        if action is None:
            return log
        if not 0 <= int(action) < n_old:
            raise ValueError(f"pushed part {action} is not a part of the log (0..{n_old - 1})")
        full = np.full(n_new, UNSEEN, np.int8)
        full[: len(row)] = row
        full[n_old:] = UNSEEN
        return log.append(int(action), full)

    def with_ground_truth(self, labels: list[Label | None] | None) -> InteractionLog:
        return replace(self, ground_truth=None if labels is None else tuple(labels))

    def to_json(self) -> dict[str, Any]:
        """The JSON object of `nudge.interaction-log/1`."""
        out: dict[str, Any] = {"format": FORMAT, "n_parts": self.n_parts}
        if self.positions is not None:
            out["positions"] = self.positions.tolist()
        if np.any(self.born):
            out["born"] = self.born.tolist()
        out["steps"] = [
            {
                "action": int(a),
                "observed": [None if v == UNSEEN else int(v) for v in row],
            }
            for a, row in zip(self.actions, self.observed, strict=True)
        ]
        if self.ground_truth is not None:
            out["ground_truth"] = list(self.ground_truth)
        if self.provenance is not None:
            out["provenance"] = self.provenance
        return out

    @classmethod
    def from_json(cls, obj: Any) -> InteractionLog:
        """Parse the JSON object; raises ValueError with a one-line message if malformed."""
        if not isinstance(obj, dict):
            raise ValueError("interaction log must be a JSON object")
        if obj.get("format") != FORMAT:
            raise ValueError(f"unknown log format {obj.get('format')!r}, expected {FORMAT!r}")
        n = obj.get("n_parts")
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ValueError("n_parts must be a positive integer")
        steps = obj.get("steps")
        if not isinstance(steps, list):
            raise ValueError("steps must be a list")
        actions = np.zeros(len(steps), np.int64)
        observed = np.full((len(steps), n), UNSEEN, np.int8)
        for t, step in enumerate(steps):
            if not isinstance(step, dict):
                raise ValueError(f"step {t} must be an object")
            a = step.get("action")
            if not isinstance(a, int) or isinstance(a, bool):
                raise ValueError(f"step {t}: action must be a part index")
            actions[t] = a
            row = step.get("observed")
            if not isinstance(row, list) or len(row) != n:
                raise ValueError(f"step {t}: observed must be a list of {n} values")
            for j, v in enumerate(row):
                if v is None:
                    continue
                if isinstance(v, bool) or v not in (0, 1):
                    raise ValueError(f"step {t}: observed[{j}] must be 1, 0 or null")
                observed[t, j] = v
        positions = obj.get("positions")
        if positions is not None:
            positions = _number_matrix(positions, n, 3, "positions")
        born = obj.get("born")
        if born is not None:
            if not isinstance(born, list) or len(born) != n:
                raise ValueError(f"born must be a list of {n} step counts")
            if any(not isinstance(b, int) or isinstance(b, bool) or b < 0 for b in born):
                raise ValueError("born must hold non-negative integers")
            born = np.asarray(born, np.int64)
        else:
            born = np.zeros(n, np.int64)
        gt = obj.get("ground_truth")
        if gt is not None:
            if not isinstance(gt, list) or len(gt) != n:
                raise ValueError(f"ground_truth must be a list of {n} labels")
            for v in gt:
                if v is not None and (isinstance(v, bool) or not isinstance(v, int | str)):
                    raise ValueError("ground_truth labels must be integers, strings or null")
            gt = tuple(gt)
        prov = obj.get("provenance")
        if prov is not None and not isinstance(prov, dict):
            raise ValueError("provenance must be an object")
        return cls(n, actions, observed, positions, born, gt, prov)

    @classmethod
    def load(cls, path: str | Path) -> InteractionLog:
        """Read a log file; ValueError (one line) if it is not valid JSON or not a valid log."""
        text = Path(path).read_text(encoding="utf-8")
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
        try:
            return cls.from_json(obj)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def dump(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json()), encoding="utf-8")


def _number_matrix(value: Any, rows: int, cols: int, name: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != rows:
        raise ValueError(f"{name} must be a list of {rows} rows")
    for row in value:
        if not isinstance(row, list) or len(row) != cols:
            raise ValueError(f"{name} rows must hold {cols} numbers")
        for v in row:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name} must hold finite numbers")
    return np.asarray(value, dtype=np.float64)


def _validate(log: InteractionLog) -> None:
    n, t = log.n_parts, log.n_steps
    if log.born.shape != (n,) or np.any(log.born < 0):
        raise ValueError(f"born must hold {n} non-negative step counts")
    if np.any(log.actions < 0) or np.any(log.actions >= n):
        bad = int(np.flatnonzero((log.actions < 0) | (log.actions >= n))[0])
        raise ValueError(f"step {bad}: action {int(log.actions[bad])} is not a part (0..{n - 1})")
    if np.any((log.observed < UNSEEN) | (log.observed > MOVED)):
        raise ValueError("observed values must be 1, 0 or -1/null")
    if t:
        steps = np.arange(t)[:, None]
        unborn = steps < log.born[None, :]
        if np.any(log.observed[unborn] != UNSEEN):
            bad_t, bad_j = np.argwhere(unborn & (log.observed != UNSEEN))[0]
            raise ValueError(f"step {bad_t}: part {bad_j} is observed before it was born")
        pushed_unborn = log.born[log.actions] > np.arange(t)
        if np.any(pushed_unborn):
            bad = int(np.flatnonzero(pushed_unborn)[0])
            raise ValueError(f"step {bad}: pushed part {int(log.actions[bad])} was not born yet")
    if log.ground_truth is not None and len(log.ground_truth) != n:
        raise ValueError(f"ground_truth must hold {n} labels")
