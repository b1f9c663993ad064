"""The sweep store: finished trials and the sweeps that ran them, in one SQLite file.

A trial is keyed by (experiment, config, seed), the config as canonical JSON (sorted keys),
and by the code that computes it (`code_fingerprint`: a hash of the sources of core, robots
and benchmarks), so a sweep that is run again, whole or in part, finds what an earlier run of
the same code finished and runs only the rest, and never reuses what older code computed. A
sweep is keyed by (experiment, spec, code), the spec being the command's settings and its
grid; it keeps the JSON summary of its last run, which `nudge sweeps show ID` prints.

Only the process that runs a sweep writes here (workers send their rows back to it), one
commit per finished trial, so a sweep stopped at any moment keeps every trial it finished.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

DEFAULT_DB = Path("bench-out") / "sweeps.db"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS trials (
    experiment TEXT NOT NULL,
    config TEXT NOT NULL,
    seed INTEGER NOT NULL,
    code TEXT NOT NULL,
    rows TEXT NOT NULL,
    seconds REAL NOT NULL,
    worker TEXT NOT NULL,
    code_version TEXT NOT NULL,
    finished TEXT NOT NULL,
    PRIMARY KEY (experiment, config, seed, code)
);
CREATE TABLE IF NOT EXISTS sweeps (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    experiment TEXT NOT NULL,
    spec TEXT NOT NULL,
    code TEXT NOT NULL,
    n_trials INTEGER NOT NULL,
    created TEXT NOT NULL,
    updated TEXT NOT NULL,
    status TEXT NOT NULL,
    summary TEXT,
    UNIQUE (experiment, spec, code)
);
CREATE TABLE IF NOT EXISTS sweep_trials (
    sweep INTEGER NOT NULL REFERENCES sweeps(id),
    experiment TEXT NOT NULL,
    config TEXT NOT NULL,
    seed INTEGER NOT NULL,
    code TEXT NOT NULL,
    PRIMARY KEY (sweep, config, seed)
);
"""


def canonical(value: Any) -> str:
    """The JSON text that keys a config: sorted keys, no spaces (NaN is refused)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def code_fingerprint() -> str:
    """A short hash of every source file of core, robots and benchmarks (paths and bytes):
    what computes a trial. Cheap (milliseconds); changes with any edit, committed or not."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for package in ("core", "robots", "benchmarks"):
        for path in sorted((root / package).rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()[:12]


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class SweepStore:
    """Finished trials and sweeps in the SQLite file at `path` (created with its folder), for
    the code `code` (`code_fingerprint()` by default)."""

    def __init__(self, path: str | Path, code: str | None = None) -> None:
        self.path = Path(path)
        self.code = code_fingerprint() if code is None else code
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, timeout=30.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.executescript(_SCHEMA)
        self._db.commit()

    @classmethod
    def open_existing(cls, path: str | Path) -> SweepStore:
        """The store at `path`; ValueError (a one-line message) when there is none."""
        if not Path(path).is_file():
            raise ValueError(f"no sweep store at {path} (run a benchmark first, or give "
                             "--sweep-db PATH)")
        try:
            return cls(path)
        except sqlite3.DatabaseError as exc:
            raise ValueError(f"{path} is not a sweep store: {exc}") from None

    def close(self) -> None:
        self._db.close()

    # trials

    def finished(self, experiment: str, config: Mapping[str, Any], seed: int
                 ) -> dict[str, Any] | None:
        """The stored result of a trial ({"rows", "seconds", "worker"}), or None."""
        row = self._db.execute(
            "SELECT rows, seconds, worker FROM trials WHERE experiment=? AND config=? AND seed=? "
            "AND code=?", (experiment, canonical(config), int(seed), self.code)).fetchone()
        if row is None:
            return None
        return {"rows": json.loads(row[0]), "seconds": row[1], "worker": row[2]}

    def put(self, experiment: str, config: Mapping[str, Any], seed: int, rows: Any,
            seconds: float, worker: str, code_version: str) -> None:
        """Store (or replace) a finished trial and commit at once."""
        self._db.execute(
            "INSERT OR REPLACE INTO trials VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (experiment, canonical(config), int(seed), self.code, json.dumps(rows),
             float(seconds), worker, code_version, _now()))
        self._db.commit()

    def count_trials(self, experiment: str) -> int:
        """How many trials of `experiment` this code has stored."""
        return self._db.execute("SELECT COUNT(*) FROM trials WHERE experiment=? AND code=?",
                                (experiment, self.code)).fetchone()[0]

    # sweeps

    def open_sweep(self, experiment: str, spec: Mapping[str, Any],
                   trials: list[tuple[Mapping[str, Any], int]]) -> int:
        """The id of the sweep (experiment, spec) of this code, created if new, with its trials
        listed."""
        key = canonical(spec)
        row = self._db.execute("SELECT id FROM sweeps WHERE experiment=? AND spec=? AND code=?",
                               (experiment, key, self.code)).fetchone()
        if row is None:
            cur = self._db.execute(
                "INSERT INTO sweeps (experiment, spec, code, n_trials, created, updated, status)"
                " VALUES (?, ?, ?, ?, ?, ?, 'running')",
                (experiment, key, self.code, len(trials), _now(), _now()))
            sweep_id = int(cur.lastrowid)
        else:
            sweep_id = int(row[0])
            self._db.execute("UPDATE sweeps SET status='running', updated=? WHERE id=?",
                             (_now(), sweep_id))
        self._db.executemany(
            "INSERT OR IGNORE INTO sweep_trials VALUES (?, ?, ?, ?, ?)",
            [(sweep_id, experiment, canonical(c), int(s), self.code) for c, s in trials])
        self._db.commit()
        return sweep_id

    def close_sweep(self, sweep_id: int, status: str, summary: Mapping[str, Any] | None) -> None:
        """Record how a run of the sweep ended ('complete' or 'incomplete') and its summary."""
        self._db.execute(
            "UPDATE sweeps SET status=?, updated=?, summary=COALESCE(?, summary) WHERE id=?",
            (status, _now(), None if summary is None else json.dumps(summary), sweep_id))
        self._db.commit()

    def sweeps(self) -> list[dict[str, Any]]:
        """Every stored sweep (of any code), oldest first: id, experiment, trials done /
        listed, status, code, spec."""
        rows = self._db.execute(
            "SELECT s.id, s.experiment, s.n_trials, s.created, s.updated, s.status, s.spec, "
            "(SELECT COUNT(*) FROM sweep_trials st JOIN trials t ON t.experiment=st.experiment "
            " AND t.config=st.config AND t.seed=st.seed AND t.code=st.code "
            " WHERE st.sweep=s.id), s.code "
            "FROM sweeps s ORDER BY s.id").fetchall()
        return [{"id": r[0], "experiment": r[1], "trials": r[2], "done": r[7], "created": r[3],
                 "updated": r[4], "status": r[5], "spec": json.loads(r[6]), "code": r[8]}
                for r in rows]

    def summary(self, sweep_id: int) -> dict[str, Any]:
        """The stored JSON summary of sweep `sweep_id` (ValueError if unknown or never done)."""
        row = self._db.execute("SELECT summary, status FROM sweeps WHERE id=?",
                               (sweep_id,)).fetchone()
        if row is None:
            raise ValueError(f"no sweep {sweep_id} in {self.path} (see nudge sweeps)")
        if row[0] is None:
            raise ValueError(f"sweep {sweep_id} has no summary yet ({row[1]}): run the same "
                             "command again to finish it")
        return json.loads(row[0])


# `nudge sweeps`


def add_arguments(parser: Any) -> None:
    """The flags of `nudge sweeps [show ID] [--sweep-db PATH]`."""
    parser.add_argument("action", nargs="?", choices=["list", "show"], default="list",
                        help="list the stored sweeps (default) or show one's JSON summary")
    parser.add_argument("id", nargs="?", type=int, default=None, help="the sweep's id (show)")
    parser.add_argument("--sweep-db", type=Path, default=DEFAULT_DB,
                        help=f"the sweep store (default {DEFAULT_DB})")


def command(args: Any) -> int:
    """List the sweeps of the store, or print one's stored summary (one JSON line); runs
    nothing. ValueError (one line) for a missing store or an unknown sweep."""
    import sys

    if args.action == "list" and args.id is not None:
        raise ValueError("an ID goes with 'show': nudge sweeps show ID")
    if args.action == "show" and args.id is None:
        raise ValueError("nudge sweeps show needs a sweep ID (see nudge sweeps)")
    store = SweepStore.open_existing(args.sweep_db)
    try:
        if args.action == "show":
            json.dump(store.summary(args.id), sys.stdout)
            sys.stdout.write("\n")
            return 0
        print("id\texperiment\tdone/trials\tstatus\tupdated\tcode\tgrid")
        for s in store.sweeps():
            grid = " ".join(f"{n}={','.join(map(json.dumps, v))}" for n, v in s["spec"]["grid"])
            print(f"{s['id']}\t{s['experiment']}\t{s['done']}/{s['trials']}\t{s['status']}\t"
                  f"{s['updated']}\t{s['code']}\t{grid or '-'}")
        return 0
    finally:
        store.close()
