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
-- every labelling act with the labels before and after it: undo sets `before` and marks it
-- undone, redo sets `after` again; a new act drops the undone ones (the redo list)
CREATE TABLE IF NOT EXISTS label_history (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    act TEXT NOT NULL,
    operator TEXT,
    before_json TEXT NOT NULL,
    after_json TEXT NOT NULL,
    undone INTEGER NOT NULL DEFAULT 0,
    at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    at REAL NOT NULL,
    operator TEXT,
    act TEXT NOT NULL,
    proposal_id TEXT,
    detail_json TEXT
);
-- scene files uploaded over REST (nudge.scene/1), by name
CREATE TABLE IF NOT EXISTS scenes (
    name TEXT PRIMARY KEY,
    record_json TEXT NOT NULL,
    created REAL NOT NULL
);
-- object sets uploaded over REST (nudge.object-set/1), by name
CREATE TABLE IF NOT EXISTS object_sets (
    name TEXT PRIMARY KEY,
    record_json TEXT NOT NULL,
    created REAL NOT NULL
);
-- named operators: only a hash of each token is kept
CREATE TABLE IF NOT EXISTS operators (
    name TEXT PRIMARY KEY,
    token_sha256 TEXT NOT NULL UNIQUE,
    created REAL NOT NULL,
    revoked REAL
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
        scene_state: Any = None,
        step_states: list[Any] | None = None,
        obj: str | None = None,
    ) -> None:
        """A new session (with `steps`, and their `step_states`, for imports and branches)."""
        stmts: list[tuple[str, tuple[Any, ...]]] = [
            (
                "INSERT INTO sessions (id, kind, scene, seed, mode, source, created, log_json,"
                " labels_json, visual_json, scene_state, object) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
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
                    None if scene_state is None else dumps(scene_state),
                    obj,
                ),
            )
        ]
        for t, record in enumerate(steps or []):
            st = None if step_states is None or step_states[t] is None else dumps(step_states[t])
            stmts.append(
                ("INSERT INTO steps (session_id, t, record_json, scene_state) VALUES (?,?,?,?)",
                 (id, t, dumps(record), st))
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

    def step_scene_state(self, session_id: str, t: int) -> Any:
        """The scene stored with step record t ({"episode", "view"}), or None."""
        with self._lock:
            row = self._conn.execute(
                "SELECT scene_state FROM steps WHERE session_id=? AND t=?", (session_id, t)).fetchone()
        return None if row is None or row[0] is None else json.loads(row[0])

    def proposals_at(self, session_id: str, made_at_step: int) -> list[dict[str, Any]]:
        """The proposals made for the state after `made_at_step` actions, oldest first."""
        with self._lock:
            rows = self._conn.execute(
                "SELECT proposal_id, status, record_json FROM proposals"
                " WHERE session_id=? AND made_at_step=? ORDER BY at", (session_id, made_at_step),
            ).fetchall()
        return [{"proposal_id": p, "status": st, **json.loads(r)} for p, st, r in rows]

    # ------------------------------------------------------------ labels, history

    def set_labels(
        self,
        session_id: str,
        labels: dict[str, Any],
        change: dict[str, Any],
        obj: str | None,
        *,
        before: dict[str, Any] | None = None,
        act: str = "label",
        operator: str | None = None,
    ) -> None:
        """The merged labels (and recognition object), the annotation that made them and, with
        `before` ({"labels", "object"} as they were), an undoable entry in the label history
        (which drops what was undone: a new act ends the redo list); one transaction."""
        now = time.time()
        stmts: list[tuple[str, tuple[Any, ...]]] = [
            ("UPDATE sessions SET labels_json=?, object=? WHERE id=?", (dumps(labels), obj, session_id)),
            ("INSERT INTO annotations (session_id, record_json, at) VALUES (?,?,?)",
             (session_id, dumps({**change, "act": act, "operator": operator}), now)),
        ]
        if before is not None:
            stmts += [
                ("DELETE FROM label_history WHERE session_id=? AND undone=1", (session_id,)),
                ("INSERT INTO label_history (session_id, act, operator, before_json, after_json, at)"
                 " VALUES (?,?,?,?,?,?)",
                 (session_id, act, operator, dumps(before), dumps({"labels": labels, "object": obj}), now)),
            ]
        self._tx(stmts, durable=True)

    def label_counts(self, session_id: str) -> tuple[int, int]:
        """(acts that can be undone, acts that can be redone)."""
        with self._lock:
            rows = dict(self._conn.execute(
                "SELECT undone, COUNT(*) FROM label_history WHERE session_id=? GROUP BY undone",
                (session_id,)).fetchall())
        return int(rows.get(0, 0)), int(rows.get(1, 0))

    def undo_labels(self, session_id: str, *, redo: bool = False,
                    operator: str | None = None) -> dict[str, Any] | None:
        """Undo the newest labelling act (or, `redo`, redo the oldest undone one): the labels
        and object it leaves ({"labels", "object", "act"}), stored in one transaction; None
        when there is nothing to undo (redo)."""
        with self._lock:
            self._conn.execute("PRAGMA synchronous=FULL")
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                if redo:
                    row = self._conn.execute(
                        "SELECT id, after_json, act FROM label_history WHERE session_id=? AND undone=1"
                        " ORDER BY id LIMIT 1", (session_id,)).fetchone()
                else:
                    row = self._conn.execute(
                        "SELECT id, before_json, act FROM label_history WHERE session_id=? AND undone=0"
                        " ORDER BY id DESC LIMIT 1", (session_id,)).fetchone()
                if row is None:
                    self._conn.execute("ROLLBACK")
                    return None
                entry_id, state_json, act = row
                state = json.loads(state_json)
                self._conn.execute("UPDATE label_history SET undone=? WHERE id=?",
                                   (0 if redo else 1, entry_id))
                self._conn.execute("UPDATE sessions SET labels_json=?, object=? WHERE id=?",
                                   (dumps(state["labels"]), state["object"], session_id))
                self._conn.execute(
                    "INSERT INTO annotations (session_id, record_json, at) VALUES (?,?,?)",
                    (session_id, dumps({"act": "redo" if redo else "undo", "of": act,
                                        "operator": operator, "labels": state["labels"]}),
                     time.time()))
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")
        return {**state, "act": act}

    # ------------------------------------------------------------------- audit

    def add_audit(self, session_id: str, entry: dict[str, Any]) -> None:
        """One act of the audit trail (durable: it is written once the act is done)."""
        self._tx([("INSERT INTO audit (session_id, at, operator, act, proposal_id, detail_json)"
                   " VALUES (?,?,?,?,?,?)",
                   (session_id, entry["at"], entry.get("operator"), entry["act"],
                    entry.get("proposal_id"), dumps(entry.get("detail"))))], durable=True)

    def audit(self, session_id: str) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._conn.execute(
                "SELECT at, operator, act, proposal_id, detail_json FROM audit WHERE session_id=?"
                " ORDER BY id", (session_id,)).fetchall()
        return [{"at": a, "operator": o, "act": act, "proposal_id": p,
                 "detail": None if d is None else json.loads(d)} for a, o, act, p, d in rows]

    # ------------------------------------------------------------------ scenes

    def add_scene(self, name: str, record: dict[str, Any], table: str = "scenes") -> None:
        """Keep an uploaded scene file (or, table "object_sets", an object set); ValueError if
        the name is taken."""
        if table not in ("scenes", "object_sets"):
            raise ValueError(f"no table {table!r}")
        with self._lock:
            taken = self._conn.execute(f"SELECT 1 FROM {table} WHERE name=?", (name,)).fetchone()
        if taken:
            raise ValueError(f"{'a scene' if table == 'scenes' else 'an object set'} named {name!r} exists")
        self._tx([(f"INSERT INTO {table} (name, record_json, created) VALUES (?,?,?)",
                   (name, dumps(record), time.time()))], durable=True)

    def scenes(self, table: str = "scenes") -> dict[str, dict[str, Any]]:
        """Uploaded scene files (or object sets) by name, oldest first."""
        if table not in ("scenes", "object_sets"):
            raise ValueError(f"no table {table!r}")
        with self._lock:
            rows = self._conn.execute(f"SELECT name, record_json FROM {table} ORDER BY created").fetchall()
        return {n: json.loads(r) for n, r in rows}

    # --------------------------------------------------------------- operators

    def add_operator(self, name: str, token_sha256: str) -> None:
        """A named operator (a revoked name may be given a new token)."""
        with self._lock:
            row = self._conn.execute("SELECT revoked FROM operators WHERE name=?", (name,)).fetchone()
        if row is not None and row[0] is None:
            raise ValueError(f"operator {name!r} exists; revoke it first to give a new token")
        self._tx([("INSERT OR REPLACE INTO operators (name, token_sha256, created, revoked)"
                   " VALUES (?,?,?,NULL)", (name, token_sha256, time.time()))], durable=True)

    def revoke_operator(self, name: str) -> None:
        with self._lock:
            row = self._conn.execute("SELECT revoked FROM operators WHERE name=?", (name,)).fetchone()
        if row is None or row[0] is not None:
            raise ValueError(f"no operator {name!r} to revoke")
        self._tx([("UPDATE operators SET revoked=? WHERE name=?", (time.time(), name))], durable=True)

    def operator_of(self, token_sha256: str) -> str | None:
        """The name whose live token has this hash, or None."""
        with self._lock:
            row = self._conn.execute(
                "SELECT name FROM operators WHERE token_sha256=? AND revoked IS NULL",
                (token_sha256,)).fetchone()
        return None if row is None else str(row[0])

    def operators(self) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._conn.execute(
                "SELECT name, created, revoked FROM operators ORDER BY name").fetchall()
        return [{"name": n, "created": c, "revoked": r} for n, c, r in rows]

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
