"""All sessions, the robot lease, the compute worker and the store."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import logging
import os
import re
import secrets
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from core.segmentation.interaction_log import UNSEEN, InteractionLog
from robots.episodes import check_scene
from server.db import SessionRow, Store
from server.sessions.base import Session
from server.sessions.errors import Refused
from server.sessions.recognition import RecognitionSession
from server.sessions.robot import RobotLease
from server.sessions.segmentation import SegmentationSession
from server.settings import Settings

log = logging.getLogger("nudge.sessions")

#: bounds on imported logs, so that one request cannot exhaust the machine
MAX_IMPORT_PARTS = 500
MAX_IMPORT_STEPS = 5000

#: the worker processes yield the CPU to the server process (reads and the live stream are
#: what an operator waits for; a proposal a few ms later is not noticed)
COMPUTE_NICE = 10

KINDS: dict[str, type[Session]] = {"segmentation": SegmentationSession,
                                   "recognition": RecognitionSession}


def _lower_priority(increment: int) -> None:
    """Worker-process initializer: lower this process's CPU priority (Unix)."""
    with contextlib.suppress(OSError, AttributeError):
        os.nice(increment)


def make_session(manager: SessionManager, row: SessionRow) -> Session:
    cls = KINDS.get(row.kind)
    if cls is None:
        raise ValueError(f"unknown kind of session {row.kind!r}")
    return cls(manager, row)


class SessionManager:
    """All sessions, the robot, the compute worker and the store."""

    def __init__(self, settings: Settings, store: Store) -> None:
        self.settings = settings
        self.store = store
        self.sessions: dict[str, Session] = {}
        self.robot = RobotLease(settings)
        self.listeners: list[Callable[[Session, dict[str, Any]], None]] = []
        self._background: set[asyncio.Task[Any]] = set()
        self._compute_lock = asyncio.Lock()
        self._pool: Any = None
        #: the newest learned visual prior; sessions made from now on use it
        self.visual_prior: dict[str, Any] | None = store.latest_visual_prior()
        #: scene files and object sets uploaded over REST (name -> nudge.scene/1 or
        #: nudge.object-set/1 document)
        self.uploaded_scenes: dict[str, dict[str, Any]] = store.scenes()
        self.uploaded_sets: dict[str, dict[str, Any]] = store.scenes("object_sets")

    async def compute(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run blocking inference off the event loop, one job at a time (two cores shared).

        settings.compute "process" (the default): in a worker process, so that not even the
        sampler's Python glue (packing the log, pair probabilities, MI set-up) takes the GIL
        from uvicorn's loop; arguments and results are small (a log; (N, N) arrays).
        "thread": in a worker thread (the compiled loops are nogil); cheaper to start, used
        by tests."""
        async with self._compute_lock:
            if self.settings.compute == "thread":
                return await asyncio.to_thread(fn, *args)
            if self._pool is None:
                import multiprocessing as mp

                self._pool = concurrent.futures.ProcessPoolExecutor(
                    max_workers=1, mp_context=mp.get_context("spawn"), initializer=_lower_priority,
                    initargs=(COMPUTE_NICE,),
                )
            try:
                return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)
            except concurrent.futures.process.BrokenProcessPool:
                self._pool = None  # the worker died (killed, out of memory): a new one next time
                raise RuntimeError("the inference worker died; it is restarted") from None

    def spawn(self, coro: Any) -> None:
        task = asyncio.ensure_future(coro)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    def on_event(self, session: Session, event: dict[str, Any]) -> None:
        for listener in self.listeners:
            try:
                listener(session, event)
            except Exception:
                log.exception("event listener")

    async def restore(self) -> None:
        """Bring back the stored sessions (auto ones paused: no page is connected yet)."""
        for row in await asyncio.to_thread(self.store.load_sessions):
            if row.mode == "auto":
                row.mode = "paused"
            try:
                s = make_session(self, row)
            except ValueError as exc:
                log.error("session %s not restored: %s", row.id, exc)
                continue
            self.sessions[s.id] = s
            s.start()

    async def learn_visual_prior(self, clue: str = "compact", weigh: bool = False
                                 ) -> dict[str, Any]:
        """Learn the spatial clue (sigma, v of the paper's Sec. III-D, or with clue "shape" the
        per-object shape clue) from the operators' labels of every segmentation session by
        maximum marginal likelihood; with `weigh` also the clue's weight on the labelled
        sessions with pushes (`core.segmentation.visual.calibrate_weight`, seeded: the same
        sessions give the same weight). The sessions made from now on use it. Refused (409)
        when no session has two labelled parts with positions, or, to weigh, none has a
        push; nothing changes then."""
        from core.segmentation.visual import calibrate_weight, learn_prior_from_logs, prior_to_dict

        logs, ids = [], []
        for s in self.sessions.values():
            if isinstance(s, SegmentationSession) and s.log is not None and len(s.labels) >= 2:
                logs.append(s.log.with_ground_truth(s.labels_list()))
                ids.append(s.id)
        try:
            prior, used = await asyncio.to_thread(learn_prior_from_logs, logs, clue)
        except ValueError as exc:
            raise Refused(409, f"{exc}: label at least two parts of a session first") from None
        scores: dict[float, float] | None = None
        if weigh:
            pushed = [lg for lg in logs if lg.n_steps > 0]
            if not pushed:
                raise Refused(409, "no labelled session has a push to weigh the clue on")
            prior, scores = await asyncio.to_thread(
                calibrate_weight, prior, pushed, np.random.default_rng(0))
        params = prior_to_dict(prior)
        if scores is not None:
            params["weight_scores"] = {str(w): round(v, 5) for w, v in scores.items()}
        record = {**params, "scenes": used, "sessions": ids, "at": time.time()}
        await asyncio.to_thread(self.store.add_visual_prior, record)
        self.visual_prior = record
        return record

    # ------------------------------------------------------------------ scenes

    def scenes_dir(self) -> Path:
        """Where uploaded scene files are kept for the robot process to read."""
        db = self.settings.db_path()
        base = db.parent if str(db) != ":memory:" else Path(tempfile.gettempdir()) / "nudge"
        return base / "scenes"

    def scene_ref(self, kind: str, scene: str | None) -> str | None:
        """What the episode is given for a session's scene: an uploaded scene's name (or, for
        recognition, an uploaded object set's, optionally "set:object") becomes the path of
        its file (written again from the store if it is gone); built-in names and `--scene
        FILE` paths are given as they are."""
        if scene is None:
            return scene
        if kind == "segmentation":
            name, rest, records, folder = scene, "", self.uploaded_scenes, "scenes"
        else:
            name, sep, obj = scene.partition(":")
            rest, records, folder = (sep + obj), self.uploaded_sets, "object-sets"
        record = records.get(name)
        if record is None:
            return scene
        path = self.scenes_dir().parent / folder / f"{name}.json"
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(record))
        return str(path) + rest

    async def add_upload(self, kind: str, record: dict[str, Any]) -> dict[str, Any]:
        """POST /api/scenes (kind "scene") or /api/object-sets (kind "object-set"): check an
        uploaded scene file or object set in full (422 naming the field at fault; 409 for a
        name taken), keep it, and answer its listing entry. An object set's library is taught
        when the first recognition session on it starts (cached by the set's content hash)."""
        from robots.object_set_file import parse_object_set
        from robots.recognition_objects import SETS
        from robots.scene import SCENES
        from robots.scene_file import parse_scene

        scene = kind == "scene"
        built_in, uploaded = (SCENES, self.uploaded_scenes) if scene else (SETS, self.uploaded_sets)
        what = "a scene" if scene else "an object set"
        name = record.get("name") if isinstance(record, dict) else None
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", name) or name.endswith(".json"):
            raise Refused(422, "name must be 1..64 letters, digits, '.', '_' or '-' (not ending in .json)")
        if name in built_in or name in uploaded:
            raise Refused(409, f"{what} named {name!r} exists")
        try:
            # SceneFileError and ObjectSetError are ValueErrors naming the field at fault
            got = await asyncio.to_thread(parse_scene if scene else parse_object_set, record, None)
        except ValueError as exc:
            raise Refused(422, str(exc)) from None
        try:
            await asyncio.to_thread(self.store.add_scene, name, record,
                                    "scenes" if scene else "object_sets")
        except ValueError as exc:
            raise Refused(409, str(exc)) from None
        uploaded[name] = record
        return {"name": name, "source": "uploaded", "objects": len(got.objects)}

    def list_object_sets(self) -> list[dict[str, Any]]:
        from robots.recognition_objects import SETS

        out: list[dict[str, Any]] = [{"name": n, "source": "built-in", "objects": None} for n in SETS]
        for n, rec in self.uploaded_sets.items():
            out.append({"name": n, "source": "uploaded", "objects": len(rec.get("objects") or [])})
        return out

    def list_scenes(self) -> list[dict[str, Any]]:
        from robots.scene import SCENES

        out: list[dict[str, Any]] = [{"name": n, "source": "built-in", "objects": None} for n in SCENES]
        if self.settings.scene and self.settings.scene not in SCENES:
            out.append({"name": self.settings.scene, "source": "file", "objects": None})
        for n, rec in self.uploaded_scenes.items():
            k = len(rec.get("objects") or []) + len((rec.get("cluster") or {}).get("objects") or [])
            out.append({"name": n, "source": "uploaded", "objects": k})
        return out

    def get(self, session_id: str) -> Session:
        s = self.sessions.get(session_id)
        if s is None:
            raise Refused(404, f"no session {session_id}")
        return s

    def _check_room(self) -> None:
        if len(self.sessions) >= self.settings.max_live_sessions:
            raise Refused(429, f"too many live sessions ({self.settings.max_live_sessions}); delete one first")

    def kinds(self) -> list[str]:
        kinds = ["segmentation"]
        if self.recognition_available():
            kinds.append("recognition")
        return kinds

    def recognition_available(self) -> bool:
        """A recognition episode is configured and its module can be found (not imported:
        that happens in the robot process)."""
        spec = self.robot.factory("recognition")
        if spec is None:
            return False
        import importlib.util

        try:
            return importlib.util.find_spec(spec.partition(":")[0]) is not None
        except (ImportError, ValueError):
            return False

    async def create(self, kind: str, scene: str | None, seed: int | None, mode: str) -> Session:
        """A new robot session. Its scene is checked now (422 for one the episode would not
        build); then the robot starts in the background (the session is "starting" until
        its first look)."""
        self._check_room()
        if kind == "recognition" and not self.recognition_available():
            raise Refused(422, "recognition sessions are not available with this robot")
        factory = self.robot.factory(kind)
        if factory is None:
            raise Refused(409, "this server has no robot (--robot none): import a log instead")
        # --scene names a segmentation scene; a recognition scene is an object set
        scene = scene or (self.settings.scene if kind == "segmentation" else None)
        try:
            await asyncio.to_thread(check_scene, factory, self.scene_ref(kind, scene))
        except ValueError as exc:
            raise Refused(422, str(exc)) from None
        row = SessionRow(
            id=secrets.token_hex(6),
            kind=kind,
            scene=scene,
            seed=self.settings.seed if seed is None else seed,
            mode=mode,
            stopped=False,
            stop_reason=None,
            source="robot",
            created=time.time(),
            log_json=None,
            scene_state=None,
            labels={},
            object=None,
            steps=[],
            visual=self.visual_prior if kind == "segmentation" else None,
        )
        await asyncio.to_thread(
            self.store.create_session,
            id=row.id,
            kind=kind,
            scene=row.scene,
            seed=row.seed,
            mode=mode,
            source="robot",
            visual=row.visual,
        )
        s = make_session(self, row)
        self.sessions[s.id] = s
        s.start()
        s.request_start()
        return s

    async def import_record(self, obj: dict[str, Any], seed: int | None) -> Session:
        """A recognition session from a recognition record (`nudge.recognition-record/1`, as
        `GET .../log` exports it), with no robot: inspect, label, score. Refused (422) with
        the field at fault when the record is malformed."""
        from server.sessions.recognition import check_record

        try:
            objects, iterations, truth = check_record(obj)
        except ValueError as exc:
            raise Refused(422, f"not a valid recognition record: {exc}") from None
        prov = obj.get("provenance") if isinstance(obj.get("provenance"), dict) else {}
        if seed is None:
            seed = prov.get("seed") if isinstance(prov.get("seed"), int) and 0 <= prov["seed"] < 2**32 else self.settings.seed
        record = {"format": obj["format"], "objects": objects, "initial": iterations[0],
                  "provenance": {**prov, "imported": time.time()}}
        now = time.time()
        steps = [{"t": t, "source": "import", "action": None, "viewpoint": it["viewpoint"],
                  "direction": None, "observed": [], "new_parts": [], "proposal_id": None,
                  "at": now, "probabilities": it["probabilities"], "entropy": it["entropy"],
                  "knn": it.get("knn")}
                 for t, it in enumerate(iterations[1:])]
        sid = secrets.token_hex(6)
        await asyncio.to_thread(
            self.store.create_session, id=sid, kind="recognition", scene=None, seed=int(seed),
            mode="manual", source="import", log_json=record, steps=steps, obj=truth,
        )
        row = SessionRow(id=sid, kind="recognition", scene=None, seed=int(seed), mode="manual",
                         stopped=False, stop_reason=None, source="import", created=now,
                         log_json=record, scene_state=None, labels={}, object=truth, steps=steps)
        s = make_session(self, row)
        self.sessions[sid] = s
        s.start()
        return s

    async def import_log(self, obj: Any, seed: int | None) -> Session:
        self._check_room()
        if isinstance(obj, dict) and obj.get("format") == "nudge.recognition-record/1":
            return await self.import_record(obj, seed)
        if isinstance(obj, dict):
            n = obj.get("n_parts")
            steps = obj.get("steps")
            if isinstance(n, int) and n > MAX_IMPORT_PARTS:
                raise Refused(422, f"at most {MAX_IMPORT_PARTS} parts can be imported")
            if isinstance(steps, list) and len(steps) > MAX_IMPORT_STEPS:
                raise Refused(422, f"at most {MAX_IMPORT_STEPS} steps can be imported")
        try:
            log_ = InteractionLog.from_json(obj)
        except (ValueError, TypeError) as exc:
            raise Refused(422, f"not a valid interaction log: {exc}") from None
        labels = {}
        if log_.ground_truth is not None:
            labels = {i: v for i, v in enumerate(log_.ground_truth) if v is not None}
            if len({type(v) for v in labels.values()}) > 1:
                raise Refused(422, "ground_truth labels must be all integers or all strings")
        prov = log_.provenance or {}
        if seed is None:
            seed = prov.get("seed") if isinstance(prov.get("seed"), int) and 0 <= prov.get("seed") < 2**32 else self.settings.seed
        log_ = log_.with_ground_truth(None)
        steps = [
            {
                "t": t,
                "source": "import",
                "action": int(a),
                "viewpoint": None,
                "direction": None,
                "observed": [None if v == UNSEEN else int(v) for v in row],
                "new_parts": [int(j) for j in np.flatnonzero(log_.born == t)] if t else [],
                "proposal_id": None,
                "at": time.time(),
            }
            for t, (a, row) in enumerate(zip(log_.actions, log_.observed, strict=True))
        ]
        sid = secrets.token_hex(6)
        await asyncio.to_thread(
            self.store.create_session,
            id=sid,
            kind="segmentation",
            scene=None,
            seed=int(seed),
            mode="manual",
            source="import",
            log_json=log_.to_json(),
            labels={str(k): v for k, v in labels.items()},
            steps=steps,
            visual=self.visual_prior,
        )
        row = SessionRow(
            id=sid,
            kind="segmentation",
            scene=None,
            seed=int(seed),
            mode="manual",
            stopped=False,
            stop_reason=None,
            source="import",
            created=time.time(),
            log_json=log_.to_json(),
            scene_state=None,
            labels={str(k): v for k, v in labels.items()},
            object=None,
            steps=steps,
            visual=self.visual_prior,
        )
        s = make_session(self, row)
        self.sessions[sid] = s
        s.start()
        return s

    async def branch(self, src: Session, k: int) -> Session:
        """A new session that starts as `src` was after k actions (POST .../branch): its first
        k steps, log and labels are the original's, its robot restores the scene stored at
        step k (a branch at 0 builds the scene anew from its name and seed), then it acts on
        its own, in manual mode. A branch of an imported session is an imported session."""
        self._check_room()
        k = src.check_step(k)
        idx = src.record_index_at(k)
        steps = [dict(r) for r in src.steps[: idx + 1]]
        states = [await asyncio.to_thread(self.store.step_scene_state, src.id, i)
                  for i in range(len(steps))]
        scene_state = states[-1] if states else None
        if src.source == "robot" and k > 0 and scene_state is None:
            raise Refused(409, f"no scene is stored with step {k} of this session: "
                               "it cannot be restored")
        log_json: Any = None
        labels: dict[str, Any] = {}
        if isinstance(src, SegmentationSession):
            if src.log is not None and (k > 0 or idx >= 0 or src.source != "robot"):
                log_ = src.log.at(k)
                prov = dict(log_.provenance or {})
                prov["branched_from"] = {"session": src.id, "at": k}
                log_json = log_.with_ground_truth(None).to_json() | {"provenance": prov}
                labels = {str(i): v for i, v in src.labels.items() if i < log_.n_parts}
        elif isinstance(src, RecognitionSession) and src.record is not None and (k > 0 or idx >= 0):
            log_json = dict(src.record)
            log_json["provenance"] = {**(log_json.get("provenance") or {}),
                                      "branched_from": {"session": src.id, "at": k}}
        row = SessionRow(
            id=secrets.token_hex(6), kind=src.kind, scene=src.scene, seed=src.seed, mode="manual",
            stopped=False, stop_reason=None, source=src.source, created=time.time(),
            log_json=log_json, scene_state=scene_state, labels=labels,
            object=src.object_label if isinstance(src, RecognitionSession) else None,
            steps=steps, visual=getattr(src, "visual_info", None),
        )
        await asyncio.to_thread(
            self.store.create_session, id=row.id, kind=row.kind, scene=row.scene, seed=row.seed,
            mode=row.mode, source=row.source, log_json=log_json, labels=labels, steps=steps,
            visual=row.visual, scene_state=scene_state, step_states=states, obj=row.object,
        )
        s = make_session(self, row)
        s.branched_from = {"session": src.id, "at": k}  # a branch at 0 has no log to say so yet
        self.sessions[s.id] = s
        s.start()
        if s.source == "robot":
            s.request_start()
        return s

    async def delete(self, session_id: str) -> None:
        s = self.get(session_id)
        if self.robot.acting_for == s.id:
            self.robot.process.stop()
        del self.sessions[session_id]
        await s.close()
        self.robot.release(s.id)
        await asyncio.to_thread(self.store.delete_session, session_id)
        self.on_event(s, {"type": "deleted"})

    async def close(self) -> None:
        for s in list(self.sessions.values()):
            await s.close()
        for task in list(self._background):
            task.cancel()
        await self.robot.close()
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
