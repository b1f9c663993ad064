"""The session store: SQLite in WAL mode, one file.

Steps, labels and the session's log are written with `synchronous=FULL` inside one transaction,
so once the API has answered a step it survives `kill -9` (and a power cut). Proposals and
decisions are history, written with `synchronous=NORMAL` (WAL keeps them consistent; the
last few may be lost in a power cut, which is harmless: a proposal is recomputed on restart).

All methods are blocking and thread-safe (one connection behind a lock); the asyncio side calls
them through `asyncio.to_thread` so a fsync never stalls the event loop.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    scene TEXT,
    seed INTEGER NOT NULL,
    mode TEXT NOT NULL,
    stopped INTEGER NOT NULL DEFAULT 0,
    stop_reason TEXT,
    source TEXT NOT NULL,
    created REAL NOT NULL,
    log_json TEXT,
    scene_state TEXT,
    labels_json TEXT NOT NULL DEFAULT '{}',
    object TEXT,
    visual_json TEXT
);
CREATE TABLE IF NOT EXISTS steps (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    t INTEGER NOT NULL,
    record_json TEXT NOT NULL,
    scene_state TEXT,
    PRIMARY KEY (session_id, t)
);
CREATE TABLE IF NOT EXISTS proposals (
    proposal_id TEXT PRIMARY KEY,
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    made_at_step INTEGER NOT NULL,
    record_json TEXT NOT NULL,
    status TEXT NOT NULL,
    at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS decisions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    proposal_id TEXT,
    decision TEXT NOT NULL,
    at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS visual_priors (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    record_json TEXT NOT NULL,
    at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS annotations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    record_json TEXT NOT NULL,
    at REAL NOT NULL
);
"""


def dumps(obj: Any) -> str:
    """JSON for the store; NaN/inf are refused here so that no later read can trip on one."""
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


@dataclass
class SessionRow:
    """A session as stored."""

    id: str
    kind: str
    scene: str | None
    seed: int
    mode: str
    stopped: bool
    stop_reason: str | None
    source: str
    created: float
    log_json: dict[str, Any] | None
    scene_state: Any
    labels: dict[str, Any]
    object: str | None
    steps: list[dict[str, Any]]
    #: the visual prior the session uses ({"sigma", "v", "scenes", "at"}), fixed at creation
    visual: dict[str, Any] | None = None


class Store:
    """SQLite persistence of sessions, steps, proposals, decisions and annotations."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if str(path) != ":memory:":
            path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.Lock()
        self._conn = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA foreign_keys=ON")
        self._conn.execute("PRAGMA busy_timeout=5000")
        self._conn.executescript(SCHEMA)
        columns = {r[1] for r in self._conn.execute("PRAGMA table_info(sessions)")}
        if "visual_json" not in columns:  # a database made before sessions had a visual prior
            self._conn.execute("ALTER TABLE sessions ADD COLUMN visual_json TEXT")

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def _tx(self, statements: list[tuple[str, tuple[Any, ...]]], *, durable: bool) -> None:
        with self._lock:
            # synchronous is a per-connection setting; it can only change outside a transaction.
            self._conn.execute(f"PRAGMA synchronous={'FULL' if durable else 'NORMAL'}")
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                for sql, params in statements:
                    self._conn.execute(sql, params)
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    # ------------------------------------------------------------------ sessions

    def create_session(
        self,
        *,
        id: str,
        kind: str,
        scene: str | None,
        seed: int,
        mode: str,
        source: str,
        log_json: dict[str, Any] | None = None,
        labels: dict[str, Any] | None = None,
        steps: list[dict[str, Any]] | None = None,
        visual: dict[str, Any] | None = None,
    ) -> None:
        stmts: list[tuple[str, tuple[Any, ...]]] = [
            (
                "INSERT INTO sessions (id, kind, scene, seed, mode, source, created, log_json,"
                " labels_json, visual_json) VALUES (?,?,?,?,?,?,?,?,?,?)",
                (
                    id,
                    kind,
                    scene,
                    seed,
                    mode,
                    source,
                    time.time(),
                    None if log_json is None else dumps(log_json),
                    dumps(labels or {}),
                    None if visual is None else dumps(visual),
                ),
            )
        ]
        for t, record in enumerate(steps or []):
            stmts.append(
                ("INSERT INTO steps (session_id, t, record_json) VALUES (?,?,?)", (id, t, dumps(record)))
            )
        self._tx(stmts, durable=True)

    def update_session(self, session_id: str, **fields: Any) -> None:
        """Set columns: mode, stopped, stop_reason, scene_state, object, log_json."""
        allowed = {"mode", "stopped", "stop_reason", "scene_state", "object", "log_json"}
        if not fields or not set(fields) <= allowed:
            raise ValueError(f"cannot update {sorted(set(fields) - allowed)}")
        cols, vals = [], []
        for k, v in fields.items():
            cols.append(f"{k}=?")
            if k in ("scene_state", "log_json") and v is not None:
                v = dumps(v)
            elif k == "stopped":
                v = int(bool(v))
            vals.append(v)
        self._tx(
            [(f"UPDATE sessions SET {', '.join(cols)} WHERE id=?", (*vals, session_id))],
            durable=True,
        )

    def delete_session(self, session_id: str) -> None:
        self._tx([("DELETE FROM sessions WHERE id=?", (session_id,))], durable=True)

    def load_sessions(self) -> list[SessionRow]:
        with self._lock:
            rows = self._conn.execute(
                "SELECT id, kind, scene, seed, mode, stopped, stop_reason, source, created,"
                " log_json, scene_state, labels_json, object, visual_json FROM sessions ORDER BY created"
            ).fetchall()
            out = []
            for r in rows:
                steps = [
                    json.loads(s)
                    for (s,) in self._conn.execute(
                        "SELECT record_json FROM steps WHERE session_id=? ORDER BY t", (r[0],)
                    )
                ]
                out.append(
                    SessionRow(
                        id=r[0],
                        kind=r[1],
                        scene=r[2],
                        seed=int(r[3]),
                        mode=r[4],
                        stopped=bool(r[5]),
                        stop_reason=r[6],
                        source=r[7],
                        created=float(r[8]),
                        log_json=None if r[9] is None else json.loads(r[9]),
                        scene_state=None if r[10] is None else json.loads(r[10]),
                        labels=json.loads(r[11]),
                        object=r[12],
                        steps=steps,
                        visual=None if r[13] is None else json.loads(r[13]),
                    )
                )
        return out

    # ----------------------------------------------------------- visual priors

    def add_visual_prior(self, record: dict[str, Any]) -> None:
        """Keep a learned visual prior (the newest is the one new sessions use)."""
        self._tx([("INSERT INTO visual_priors (record_json, at) VALUES (?,?)",
                   (dumps(record), time.time()))], durable=True)

    def latest_visual_prior(self) -> dict[str, Any] | None:
        with self._lock:
            row = self._conn.execute(
                "SELECT record_json FROM visual_priors ORDER BY id DESC LIMIT 1").fetchone()
        return None if row is None else json.loads(row[0])

    # ------------------------------------------------------------------- steps

    def add_step(
        self,
        session_id: str,
        t: int,
        record: dict[str, Any],
        *,
        log_json: dict[str, Any] | None,
        scene_state: Any = None,
    ) -> None:
        """One step, the session's log after it and the scene, in one durable transaction."""
        state = None if scene_state is None else dumps(scene_state)
        stmts: list[tuple[str, tuple[Any, ...]]] = [
            (
                "INSERT INTO steps (session_id, t, record_json, scene_state) VALUES (?,?,?,?)",
                (session_id, t, dumps(record), state),
            ),
            (
                "UPDATE sessions SET log_json=?, scene_state=COALESCE(?, scene_state) WHERE id=?",
                (None if log_json is None else dumps(log_json), state, session_id),
            ),
        ]
        self._tx(stmts, durable=True)

    # ------------------------------------------------------------ labels, history

    def set_labels(
        self, session_id: str, labels: dict[str, Any], change: dict[str, Any], obj: str | None
    ) -> None:
        """The merged labels (and recognition object) plus the annotation that made them."""
        self._tx(
            [
                (
                    "UPDATE sessions SET labels_json=?, object=? WHERE id=?",
                    (dumps(labels), obj, session_id),
                ),
                (
                    "INSERT INTO annotations (session_id, record_json, at) VALUES (?,?,?)",
                    (session_id, dumps(change), time.time()),
                ),
            ],
            durable=True,
        )

    def add_proposal(self, session_id: str, proposal_id: str, made_at_step: int, record: dict) -> None:
        self._tx(
            [
                (
                    "INSERT OR REPLACE INTO proposals (proposal_id, session_id, made_at_step,"
                    " record_json, status, at) VALUES (?,?,?,?,?,?)",
                    (proposal_id, session_id, made_at_step, dumps(record), "open", time.time()),
                )
            ],
            durable=False,
        )

    def add_decision(self, session_id: str, proposal_id: str | None, decision: str) -> None:
        stmts: list[tuple[str, tuple[Any, ...]]] = [
            (
                "INSERT INTO decisions (session_id, proposal_id, decision, at) VALUES (?,?,?,?)",
                (session_id, proposal_id, decision, time.time()),
            )
        ]
        if proposal_id is not None:
            status = {"approve": "used", "reject": "rejected"}.get(decision, decision)
            stmts.append(
                ("UPDATE proposals SET status=? WHERE proposal_id=?", (status, proposal_id))
            )
        self._tx(stmts, durable=False)

    def history(self, session_id: str) -> dict[str, list[dict[str, Any]]]:
        """Proposals, decisions and annotations of a session (for audits and tests)."""
        with self._lock:
            props = [
                {"proposal_id": p, "made_at_step": m, "status": s, **json.loads(r)}
                for p, m, s, r in self._conn.execute(
                    "SELECT proposal_id, made_at_step, status, record_json FROM proposals"
                    " WHERE session_id=? ORDER BY at",
                    (session_id,),
                )
            ]
            decs = [
                {"proposal_id": p, "decision": d, "at": a}
                for p, d, a in self._conn.execute(
                    "SELECT proposal_id, decision, at FROM decisions WHERE session_id=? ORDER BY id",
                    (session_id,),
                )
            ]
            anns = [
                json.loads(r)
                for (r,) in self._conn.execute(
                    "SELECT record_json FROM annotations WHERE session_id=? ORDER BY id",
                    (session_id,),
                )
            ]
        return {"proposals": props, "decisions": decs, "annotations": anns}
