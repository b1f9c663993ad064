"""Sessions and the perception-action loop: one asyncio task per session, one robot for all.

A session is either robot-backed (its episode runs in the robot process, started on first
use) or imported (an interaction log with no robot: it can be inspected, labelled and
scored, not acted on). The loop of a session waits for a change, then

1. thinks: the posterior after the log so far and the candidate pushes ranked by mutual
   information, in a worker thread (the sampler's compiled loops release the GIL);
2. turns the best candidate into a proposal, tied to the session's state version (every
   action or rescan bumps it, so a proposal made before is stale);
3. in auto mode, while an operator page is connected and the stop is not latched, executes
   the proposal itself.

Every act goes through `Session.act` under the session's act lock, and through the robot's
lock, so two approvals at once push once and one session holds the robot at a time.
Errors the caller made are `Refused` (HTTP 4xx at the web edge); robot failures `RobotError`.

Segmentation episode protocol (what the robot process is asked; see
server.synthetic_episode.SyntheticEpisode):
    reset() -> {"n_parts", "positions"}; parts() -> {"centres", "normals", "reachable",
    "clouds"}; push(part, direction) and rescan() -> {"action", "observed", "n_parts",
    "positions"}; ground_truth() -> labels; save_scene() -> JSON; restore_scene(state);
    stop(); reset_stop().

Recognition episode protocol (see server.synthetic_episode.SyntheticRecognitionEpisode;
viewpoints are [elevation, azimuth] in degrees, probabilities are over `objects` in order,
entropies in nats):
    reset() -> {"objects": [name], "viewpoint", "probabilities", "entropy"} (the first look);
    candidates() -> [{"viewpoint", "gain"}] best first (the planner's expected entropy
    reduction); rotate(viewpoint) -> {"viewpoint" (reached), "probabilities", "entropy"};
    particles() -> {"viewpoints" (P, 2), "objects" (P,) indices, "weights" (P,)};
    ground_truth() -> object name; save_scene() -> JSON (the filter included);
    restore_scene(state); stop(); reset_stop().
The session stops proposing once the entropy is below `recognition_entropy_stop` or after
`recognition_max_iterations` rotations (the paper: H < 0.1 or 15 iterations).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import os
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from core.segmentation.gibbs import ShapePrior, VisualPrior
from core.segmentation.interaction_log import UNSEEN, InteractionLog
from server import inference
from server.db import SessionRow, Store
from server.robot_process import RobotError, RobotProcess, RobotRefused
from server.settings import Settings
from server.version import code_version

log = logging.getLogger("nudge.sessions")

#: bounds on imported logs, so that one request cannot exhaust the machine
MAX_IMPORT_PARTS = 500
MAX_IMPORT_STEPS = 5000

ROBOT_FACTORIES = {
    "sim": "server.episode:make_sim_episode",
    "synthetic": "server.synthetic_episode:SyntheticEpisode",
}
#: the same robot names for recognition sessions (the in-hand set-up)
RECOGNITION_FACTORIES = {
    "sim": "server.recognition_episode:RecognitionEpisode",
    "synthetic": "server.synthetic_episode:SyntheticRecognitionEpisode",
}
RECOGNITION_FORMAT = "nudge.recognition-record/1"


#: the worker processes yield the CPU to the server process (reads and the live stream are
#: what an operator waits for; a proposal a few ms later is not noticed)
COMPUTE_NICE = 10


def _lower_priority(increment: int) -> None:
    """Worker-process initializer: lower this process's CPU priority (Unix)."""
    with contextlib.suppress(OSError, AttributeError):
        os.nice(increment)


class Refused(Exception):
    """The request cannot be done in this state or with this input.

    status: the HTTP status the web edge answers with (404, 409, 422, 429)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass
class Proposal:
    """A proposed action and the state version it was made for."""

    id: str
    version: int
    made_at_step: int
    ranked: list[dict[str, Any]]  # candidates best first: {"part", "gain", ...}
    index: int  # the candidate proposed now (after rejections)
    status: str = "open"

    @property
    def target(self) -> dict[str, Any]:
        return self.ranked[self.index]

    def as_json(self, session_id: str, n_alternatives: int) -> dict[str, Any]:
        return {
            "proposal_id": self.id,
            "session_id": session_id,
            "made_at_step": self.made_at_step,
            "target": self.target,
            "alternatives": self.ranked[self.index + 1 : self.index + 1 + n_alternatives],
            "status": self.status,
        }


def _pad_log(log_: InteractionLog, n_new: int, positions: list[list[float]] | None) -> InteractionLog:
    """The log widened to n_new parts; the new parts are born now (after log_.n_steps)."""
    n_old = log_.n_parts
    if n_new <= n_old:
        return log_
    extra = n_new - n_old
    obs = np.concatenate(
        [log_.observed, np.full((log_.n_steps, extra), UNSEEN, np.int8)], axis=1
    )
    born = np.concatenate([log_.born, np.full(extra, log_.n_steps, np.int64)])
    pos = None
    if log_.positions is not None and positions is not None and len(positions) >= n_new:
        pos = np.concatenate([log_.positions, np.asarray(positions[n_old:n_new], float)], axis=0)
    gt = None
    if log_.ground_truth is not None:
        gt = tuple(log_.ground_truth) + (None,) * extra
    return replace(log_, n_parts=n_new, observed=obs, born=born, positions=pos, ground_truth=gt)


class Robot:
    """The one robot: a process, a lock, and which session's scene it holds now."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        spec = settings.robot
        self.factory = ROBOT_FACTORIES.get(spec, spec) if spec != "none" else None
        rspec = settings.recognition_robot or spec
        self.recognition_factory = (
            RECOGNITION_FACTORIES.get(rspec, rspec if ":" in rspec else None) if rspec != "none" else None
        )
        self.process = RobotProcess()
        self.lock = asyncio.Lock()
        self.holder: str | None = None
        self.acting_for: str | None = None

    async def attach(self, session: Session) -> None:
        """Make the robot hold `session`'s scene (caller holds `lock`)."""
        factory = self.factory if session.kind == "segmentation" else self.recognition_factory
        if factory is None:
            raise Refused(409, f"this server has no robot for {session.kind} sessions")
        if self.holder == session.id and self.process.alive:
            return
        self.holder = None
        self.process.clear_stop()
        kwargs: dict[str, Any] = {"scene": session.scene, "seed": session.seed}
        db = self.settings.db_path()
        if session.kind == "segmentation" and str(db) != ":memory:":
            # raw RGB-D and poses of every observation, beside the database, for
            # `nudge reperceive` (episodes that do not record ignore it)
            kwargs["recording_dir"] = str(db.parent / "recordings" / session.id)
        await self.process.open(factory, kwargs, timeout=300)
        first = await self.process.call("reset", timeout=300)
        if session.scene_state is not None:
            await self.process.call("restore_scene", session.scene_state, timeout=300)
        elif session.kind == "recognition":
            if session.record is None:
                session.record = {
                    "format": RECOGNITION_FORMAT,
                    "objects": [str(o) for o in first["objects"]],
                    "initial": {k: first[k] for k in ("viewpoint", "probabilities", "entropy")},
                    "provenance": session.provenance(),
                }
        elif session.log is None:
            n = int(first["n_parts"])
            if n < 1:
                raise RobotError("the robot sees no parts in this scene")
            session.log = InteractionLog(
                n,
                np.zeros(0, np.int64),
                np.zeros((0, n), np.int8),
                positions=np.asarray(first["positions"], float) if first.get("positions") else None,
                provenance=session.provenance(),
            )
        self.holder = session.id

    async def close(self) -> None:
        await self.process.close()


class Session:
    """One segmentation or recognition session (state in memory, mirrored in the store)."""

    def __init__(self, manager: SessionManager, row: SessionRow) -> None:
        self.manager = manager
        self.id = row.id
        self.kind = row.kind
        self.scene = row.scene
        self.seed = row.seed
        self.mode = row.mode
        self.stopped = row.stopped
        self.stop_reason = row.stop_reason
        self.source = row.source
        self.created = row.created
        self.scene_state = row.scene_state
        self.log: InteractionLog | None = None
        #: recognition: {"format", "objects", "initial": {viewpoint, probabilities, entropy},
        #: "provenance"}; the iterations are the steps
        self.record: dict[str, Any] | None = None
        if row.log_json is not None:
            if self.kind == "recognition":
                self.record = row.log_json
            else:
                self.log = InteractionLog.from_json(row.log_json)
        self.particles_info: dict[str, Any] | None = None
        self.thought_version: int | None = None
        self.think_failed: int | None = None
        self.labels: dict[int, Any] = {int(k): v for k, v in row.labels.items()}
        #: the visual prior this session uses (fixed when it was made), or None
        self.visual_info: dict[str, Any] | None = row.visual
        self.object_label: str | None = row.object
        self.steps: list[dict[str, Any]] = list(row.steps)
        self.version = len(self.steps)
        self.parts_info: dict[str, Any] | None = None
        self.belief: inference.Belief | None = None
        self.proposal: Proposal | None = None
        self.known_proposals: dict[str, Proposal] = {}
        self.quality_cache: dict[int, tuple[np.ndarray, float]] = {}
        self.status = "idle"
        self.error: str | None = None
        self.pages = 0
        self.act_lock = asyncio.Lock()
        self.wake = asyncio.Event()
        self.thought = asyncio.Event()  # set when the belief/proposal is current
        self.subscribers: set[asyncio.Queue[dict[str, Any]]] = set()
        self.task: asyncio.Task[None] | None = None
        self.closed = False

    # ---------------------------------------------------------------- views

    @property
    def settings(self) -> Settings:
        return self.manager.settings

    @property
    def n_steps(self) -> int:
        if self.kind == "recognition":
            return sum(1 for st in self.steps if st.get("viewpoint") is not None)
        return 0 if self.log is None else self.log.n_steps

    @property
    def started(self) -> bool:
        """The robot has looked at this session's scene (or the log was imported)."""
        return (self.record if self.kind == "recognition" else self.log) is not None

    def iterations(self) -> list[dict[str, Any]]:
        """Recognition: the belief after the first look and after every rotation."""
        if self.record is None:
            return []
        return [self.record["initial"]] + [
            {k: st.get(k) for k in ("viewpoint", "probabilities", "entropy")}
            for st in self.steps
            if st.get("viewpoint") is not None
        ]

    def view_particles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Recognition particles for the 3-D view: (P, 3) unit directions (x towards azimuth
        0, z up), (P,) object index, (P,) weight; None before the first look."""
        info = self.particles_info
        if not info or not info.get("viewpoints"):
            return None
        vp = np.radians(np.asarray(info["viewpoints"], float).reshape(-1, 2))
        el, az = vp[:, 0], vp[:, 1]
        dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
        return dirs, np.asarray(info["objects"], np.int64), np.asarray(info["weights"], float)

    @property
    def n_parts(self) -> int:
        return 0 if self.log is None else self.log.n_parts

    def provenance(self) -> dict[str, Any]:
        return {
            "code_version": code_version(),
            "seed": self.seed,
            "session": self.id,
            "scene": self.scene,
            "robot": self.settings.robot if self.source == "robot" else None,
            "settings": {"samples": self.settings.samples, "alpha": inference.gibbs_config(10).alpha,
                         "visual_prior": self.visual_info},
            "time": time.time(),
        }

    def state(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "scene": self.scene,
            "seed": self.seed,
            "mode": self.mode,
            "stopped": self.stopped,
            "stop_reason": self.stop_reason,
            "n_steps": self.n_steps,
            "n_parts": self.n_parts,
            "source": self.source,
            "robot_started": self.started and self.source == "robot",
            "status": self.status,
            "error": self.error,
            "labelled": len(self.labels) if self.kind == "segmentation" else int(self.object_label is not None),
            "operator_pages": self.pages,
            "created": self.created,
            "visual_prior": self.visual_info,
        }

    def visual_prior(self, log_: InteractionLog) -> VisualPrior | ShapePrior | None:
        """The spatial clue for this session's sampler: its prior, if it has one and the log
        has part positions (records learned before the shape clue are the paper's)."""
        info = self.visual_info
        if info is None or log_.positions is None:
            return None
        weight = float(info.get("weight", 1.0))
        if info.get("clue") == "shape":
            return ShapePrior(k0=float(info["k0"]), nu0=float(info["nu0"]),
                              psi=float(info["psi"]), weight=weight)
        return VisualPrior(sigma=float(info["sigma"]), v=float(info["v"]), weight=weight)

    def labels_list(self) -> list[Any] | None:
        if not self.labels or self.log is None:
            return None
        return [self.labels.get(i) for i in range(self.log.n_parts)]

    def export_log(self) -> dict[str, Any]:
        if self.kind == "recognition":
            if self.record is None:
                raise Refused(409, "nothing observed yet: the object has not been looked at")
            prov = dict(self.record.get("provenance") or {})
            prov.update({"exported": time.time(), "session": self.id, "code_version": code_version()})
            return {
                "format": RECOGNITION_FORMAT,
                "objects": self.record["objects"],
                "iterations": self.iterations(),
                "ground_truth": self.object_label,
                "provenance": prov,
            }
        if self.log is None:
            raise Refused(409, "nothing observed yet: the robot has not looked at the scene")
        out = self.log.with_ground_truth(self.labels_list()).to_json()
        prov = dict(self.log.provenance or {})
        prov.update({"exported": time.time(), "session": self.id, "code_version": code_version()})
        out["provenance"] = prov
        return out

    def parts(self) -> list[dict[str, Any]]:
        if self.log is None:
            return []
        info = self.parts_info or {}
        centres = info.get("centres")
        normals = info.get("normals")
        reachable = info.get("reachable")
        found = info.get("found")
        b = self.belief if self.belief is not None and self.belief.t == self.n_steps else None
        out = []
        for i in range(self.log.n_parts):
            centre = None
            if centres is not None and i < len(centres):
                centre = [float(x) for x in centres[i]]
            elif self.log.positions is not None:
                centre = self.log.positions[i].tolist()
            out.append(
                {
                    "id": i,
                    "centre": centre,
                    "normal": None if normals is None or i >= len(normals) else [float(x) for x in normals[i]],
                    "reachable": bool(reachable[i]) if reachable is not None and i < len(reachable) else self.source == "robot",
                    "found": bool(found[i]) if found is not None and i < len(found) else True,
                    "born": int(self.log.born[i]),
                    "label": self.labels.get(i),
                    "consensus": None if b is None or i >= len(b.consensus) else int(b.consensus[i]),
                    "uncertainty": None if b is None or i >= len(b.uncertainty) else inference_float(b.uncertainty[i]),
                }
            )
        return out

    # ------------------------------------------------------------ live updates

    def publish(self, event: dict[str, Any]) -> None:
        for q in list(self.subscribers):
            if q.full():  # a slow page loses the oldest update, never blocks the loop
                with contextlib.suppress(asyncio.QueueEmpty):
                    q.get_nowait()
            q.put_nowait(event)
        self.manager.on_event(self, event)

    def publish_state(self) -> None:
        self.publish({"type": "session", "session": self.state()})

    def page_connected(self) -> None:
        self.pages += 1
        self.publish_state()
        self.wake.set()

    def page_gone(self) -> None:
        self.pages = max(0, self.pages - 1)
        if self.pages == 0 and self.mode == "auto":
            # Auto acts only while someone watches: the last page going pauses the session.
            self.mode = "paused"
            self.manager.spawn(asyncio.to_thread(self.manager.store.update_session, self.id, mode="paused"))
        self.publish_state()

    # -------------------------------------------------------------- the loop

    def start(self) -> None:
        self.task = asyncio.create_task(self._run(), name=f"session-{self.id}")
        self.wake.set()

    async def _run(self) -> None:
        while not self.closed:
            await self.wake.wait()
            self.wake.clear()
            if self.closed:
                break
            try:
                if self.started and self.source == "robot" and self.kind == "recognition" and not self._current():
                    await self.think_recognition()
                elif self.kind == "segmentation" and self.log is not None and not self._current():
                    await self.think()
                if (
                    self.mode == "auto"
                    and self.pages > 0
                    and not self.stopped
                    and self.source == "robot"
                    and self.proposal is not None
                    and self.proposal.status == "open"
                ):
                    await self.step_policy()
                    self.wake.set()
            except (Refused, RobotError) as exc:
                self.error = str(exc)
                if self.mode == "auto":
                    self.mode = "paused"
                self._thinking_failed()
                self.publish_state()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # keep the loop alive; the page shows the error
                log.exception("session %s loop", self.id)
                self.status = "error"
                self.error = f"{type(exc).__name__}: {exc}"
                self._thinking_failed()
                self.publish_state()

    def _thinking_failed(self) -> None:
        """Wake whoever waits for a proposal: this state has none (see `error`)."""
        if not self._current():
            self.think_failed = self.version
            self.thought.set()

    def _current(self) -> bool:
        """The proposal (or the finding that there is none) is for the current state."""
        return self.thought_version == self.version

    def candidates(self) -> list[int]:
        """Parts the robot may push now: born, and reachable when the robot said so."""
        if self.log is None:
            return []
        born = self.log.born_by(self.log.n_steps)
        reach = (self.parts_info or {}).get("reachable")
        return [
            i
            for i in range(self.log.n_parts)
            if born[i] and (reach is None or (i < len(reach) and reach[i]))
        ]

    async def think(self) -> None:
        """Belief and proposal for the current state (the sampler in the worker thread)."""
        assert self.log is not None
        version, log_ = self.version, self.log
        self.thought.clear()
        self.status = "thinking"
        self.publish_state()
        try:
            b = await self.manager.compute(
                inference.belief, log_, self.seed, self.settings.samples, self.candidates(),
                self.visual_prior(log_),
            )
        finally:
            self.status = "idle"
        if version != self.version or self.closed:
            return  # the state moved on while sampling: the loop thinks again
        self.belief = b
        self.quality_cache[b.t] = (b.coassignment, float(np.mean(b.uncertainty)) if len(b.uncertainty) else 0.0)
        ranked = [{"part": p, "gain": g, "direction": self._normal(p)} for p, g in b.gains]
        if ranked:
            self.proposal = Proposal(secrets.token_hex(8), version, self.n_steps, ranked, 0)
            self.known_proposals[self.proposal.id] = self.proposal
            await asyncio.to_thread(
                self.manager.store.add_proposal,
                self.id,
                self.proposal.id,
                self.n_steps,
                {"target": self.proposal.target, "ranked": ranked[:20]},
            )
        else:
            self.proposal = None
        self.thought_version = version
        self.thought.set()
        self.publish_state()
        self.publish({"type": "belief", **self.belief_json()})
        self.publish({"type": "proposal", "proposal": self.proposal_json()})

    def recognition_done(self) -> str | None:
        """Why a recognition session proposes no more rotations (None: it goes on)."""
        its = self.iterations()
        if its and its[-1]["entropy"] is not None and its[-1]["entropy"] < self.settings.recognition_entropy_stop:
            return f"recognised: the entropy is below {self.settings.recognition_entropy_stop:g} nats"
        if self.n_steps >= self.settings.recognition_max_iterations:
            return f"stopped after {self.settings.recognition_max_iterations} rotations"
        return None

    async def think_recognition(self) -> None:
        """The planner's ranked viewpoints (in the robot process, where the filter lives)."""
        version = self.version
        self.thought.clear()
        self.status = "thinking"
        self.publish_state()
        try:
            ranked: list[dict[str, Any]] = []
            if self.recognition_done() is None:
                robot = self.manager.robot
                async with robot.lock:
                    await robot.attach(self)
                    got = await robot.process.call("candidates", timeout=self.settings.act_timeout_s)
                    if self.particles_info is None:
                        self.particles_info = await robot.process.call("particles")
                ranked = [
                    {"viewpoint": [float(c["viewpoint"][0]), float(c["viewpoint"][1])], "gain": float(c["gain"])}
                    for c in got
                    if np.all(np.isfinite(c["viewpoint"])) and np.isfinite(c["gain"])
                ]
        finally:
            self.status = "idle"
        if version != self.version or self.closed:
            return
        if ranked:
            self.proposal = Proposal(secrets.token_hex(8), version, self.n_steps, ranked, 0)
            self.known_proposals[self.proposal.id] = self.proposal
            await asyncio.to_thread(
                self.manager.store.add_proposal, self.id, self.proposal.id, self.n_steps,
                {"target": self.proposal.target, "ranked": ranked[:20]},
            )
        else:
            self.proposal = None
        self.thought_version = version
        self.thought.set()
        self.publish_state()
        self.publish({"type": "belief", "t": self.n_steps, "iterations": self.iterations()[-1:]})
        self.publish({"type": "proposal", "proposal": self.proposal_json()})

    def _normal(self, part: int) -> list[float] | None:
        normals = (self.parts_info or {}).get("normals")
        if normals is None or part >= len(normals):
            return None
        return [float(x) for x in normals[part]]

    def belief_json(self) -> dict[str, Any]:
        b = self.belief
        if b is None:
            return {"t": None, "consensus": [], "uncertainty": [], "samples": []}
        return {
            "t": b.t,
            "consensus": b.consensus.tolist(),
            "uncertainty": [inference_float(u) for u in b.uncertainty],
            "samples": b.samples.tolist(),
            "seconds": b.seconds,
        }

    def proposal_json(self) -> dict[str, Any] | None:
        if self.proposal is None:
            return None
        return self.proposal.as_json(self.id, self.settings.alternatives)

    async def current_proposal(self, timeout: float = 120.0) -> Proposal:
        """The open proposal for the current state, waiting while the sampler runs."""
        await self.ensure_started()
        if self.kind == "segmentation" and self.source == "robot" and self.parts_info is None:
            await self._fetch_parts()
        deadline = time.monotonic() + timeout
        while not self._current():
            self.wake.set()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise Refused(503, "the proposal is still being computed; try again")
            try:
                await asyncio.wait_for(self.thought.wait(), remaining)
            except TimeoutError:
                continue
            if self.think_failed == self.version and not self._current():
                self.think_failed = None
                self.thought.clear()
                raise Refused(503, f"the proposal could not be made: {self.error}")
        if self.proposal is None:
            if self.kind == "recognition":
                raise Refused(409, f"no rotation proposed: {self.recognition_done() or 'no candidate viewpoint'}")
            raise Refused(409, "no candidate push: no part is reachable")
        return self.proposal

    # ------------------------------------------------------------- acting

    async def ensure_started(self) -> None:
        """Start the robot for this session if it never looked (creation stays cheap)."""
        if self.started:
            return
        if self.source != "robot":
            raise Refused(409, "this session has no log")
        async with self.manager.robot.lock:
            if self.started:
                return
            self.status = "acting"
            self.publish_state()
            robot = self.manager.robot
            try:
                await robot.attach(self)
                if self.kind == "segmentation":
                    self.parts_info = await robot.process.call("parts")
                else:
                    self.particles_info = await robot.process.call("particles")
                state = await robot.process.call("save_scene")
            except RobotError as exc:
                # e.g. the simulator is not installed or the scene is unknown: the session
                # shows the error and stays usable (delete it, or retry once fixed).
                self.status = "error"
                self.error = f"the robot could not start: {exc}"
                robot.holder = None
                self.record = None if self.kind == "recognition" else self.record
                self.publish_state()
                raise Refused(503, self.error) from None
            self.status = "idle"
            self.error = None
            self.scene_state = state
            record = self.record if self.kind == "recognition" else self.log.to_json()  # type: ignore[union-attr]
            await asyncio.to_thread(
                self.manager.store.update_session, self.id, log_json=record, scene_state=state
            )
            self.wake.set()
            self.publish_state()

    async def _fetch_parts(self) -> None:
        """Part geometry (normals, reachability) from the robot, after a restart: the scene is
        restored from the store and the candidates are recomputed with it."""
        robot = self.manager.robot
        async with robot.lock:
            if self.parts_info is not None:
                return
            await robot.attach(self)
            self.parts_info = await robot.process.call("parts")
        self.version += 1  # a belief being computed without this geometry is discarded
        if self.proposal is not None and self.proposal.status == "open":
            self.proposal.status = "stale"
        self.proposal = None
        self.belief = None
        self.thought.clear()
        self.wake.set()

    def _check_can_act(self, kind: str = "segmentation") -> None:
        if self.source != "robot":
            raise Refused(409, "this session was imported from a log: it has no robot to act with")
        if self.kind != kind:
            what = "push parts" if kind == "segmentation" else "turn the object"
            raise Refused(409, f"{self.kind} sessions cannot {what}")
        if self.stopped:
            raise Refused(409, "the stop is latched: reset it first")

    async def act(
        self,
        source: str,
        part: int,
        direction: list[float] | None = None,
        proposal_id: str | None = None,
    ) -> dict[str, Any]:
        """Push `part` (the operator's or the policy's choice) and store the step.

        Returns the step record once it is durable in the store."""
        self._check_can_act()
        await self.ensure_started()
        async with self.act_lock:
            if proposal_id is not None:
                self._claim(proposal_id)
            self._check_can_act()
            assert self.log is not None
            if not 0 <= part < self.log.n_parts:
                raise Refused(422, f"part {part} is not a part of this session (0..{self.log.n_parts - 1})")
            if not self.log.born_by(self.log.n_steps)[part]:
                raise Refused(422, f"part {part} is not born yet")
            reach = (self.parts_info or {}).get("reachable")
            found = (self.parts_info or {}).get("found")
            if found is not None and part < len(found) and not found[part]:
                raise Refused(422, f"part {part} was not found in the latest observation: "
                                   "where it is now is not known")
            if reach is not None and part < len(reach) and not reach[part]:
                raise Refused(422, f"part {part} is outside the workspace")
            if direction is not None:
                d = np.asarray(direction, float)
                norm = float(np.linalg.norm(d))
                if not np.all(np.isfinite(d)) or norm < 1e-6:
                    raise Refused(422, "direction must be a non-zero finite 3-vector")
                direction = (d / norm).tolist()
            result, parts_info, scene_state = await self._on_robot(
                "push", "push", (int(part), direction), "parts")
            return await self._record(source, result, parts_info, scene_state, proposal_id, direction)

    async def _on_robot(self, what: str, op: str, args: tuple[Any, ...], info_op: str
                        ) -> tuple[Any, Any, Any]:
        """One act of the robot for this session: hold the robot, give it this session's scene,
        refuse under a latched stop, call `op(*args)`, then read `info_op` and the scene state.
        A refusal by the robot is 422; a failure under a latched stop latches this session too
        (409); any other failure marks the episode for reopening and propagates."""
        robot = self.manager.robot
        async with robot.lock:
            self.status = "acting"
            self.publish_state()
            robot.acting_for = self.id
            try:
                await robot.attach(self)
                if self.stopped:
                    raise Refused(409, "the stop is latched: reset it first")
                result = await robot.process.call(op, *args, timeout=self.settings.act_timeout_s)
                info = await robot.process.call(info_op)
                scene_state = await robot.process.call("save_scene")
            except RobotRefused as exc:
                raise Refused(422, str(exc).split(": ", 1)[-1]) from None
            except RobotError as exc:
                if robot.process.stop_latched or self.stopped:
                    await self._latch(f"{what} aborted: {exc}")
                    raise Refused(409, f"{what} aborted: the stop is latched") from None
                self.error = str(exc)
                robot.holder = None  # the episode may be broken: reopen on next use
                raise
            finally:
                robot.acting_for = None
                self.status = "idle"
        return result, info, scene_state

    def _claim(self, proposal_id: str) -> None:
        """Mark the proposal used, or refuse (409) if it is unknown to this state."""
        prop = self.known_proposals.get(proposal_id)
        if prop is None:
            raise Refused(409, f"proposal {proposal_id} is not known to this session")
        if prop.status == "stale" or (prop.status == "open" and prop.version != self.version):
            prop.status = "stale"
            raise Refused(409, f"proposal {proposal_id} was made before the last step")
        if prop.status != "open":
            raise Refused(409, f"proposal {proposal_id} was already {prop.status}")
        prop.status = "used"

    async def _record(
        self,
        source: str,
        result: dict[str, Any],
        parts_info: dict[str, Any] | None,
        scene_state: Any,
        proposal_id: str | None,
        direction: list[float] | None,
    ) -> dict[str, Any]:
        assert self.log is not None
        n_old = self.log.n_parts
        n_new = int(result.get("n_parts", n_old))
        positions = result.get("positions")
        new_log = _pad_log(self.log, n_new, positions)
        observed = np.full(new_log.n_parts, UNSEEN, np.int8)
        row = np.asarray(result["observed"], np.int64)
        observed[: len(row)] = row
        action = result.get("action")
        if action is not None:
            if new_log.n_parts > n_old:
                # Parts revealed by this push first exist once it is done (born = T + 1), so
                # they are unseen in its own row; a rescan's new parts are born at T.
                new_born = np.where(
                    np.arange(new_log.n_parts) >= n_old, new_log.n_steps + 1, new_log.born
                )
                new_log = replace(new_log, born=new_born)
                observed[n_old:] = UNSEEN
            new_log = new_log.append(int(action), observed)
        record = {
            "t": len(self.steps),
            "source": source,
            "action": None if action is None else int(action),
            "viewpoint": None,
            "direction": direction,
            "observed": [None if v == UNSEEN else int(v) for v in observed],
            "new_parts": list(range(n_old, new_log.n_parts)),
            "proposal_id": proposal_id,
            "at": time.time(),
        }
        await asyncio.to_thread(
            self.manager.store.add_step,
            self.id,
            record["t"],
            record,
            log_json=new_log.to_json(),
            scene_state=scene_state,
        )
        if proposal_id is not None:
            await asyncio.to_thread(self.manager.store.add_decision, self.id, proposal_id, "approve")
        # Acknowledged only now, after the durable write.
        self.log = new_log
        self.parts_info = parts_info
        self.scene_state = scene_state
        self.steps.append(record)
        self._after_step(record)
        return record

    async def approve(self, proposal_id: str) -> dict[str, Any]:
        self._check_can_act(self.kind)
        prop = self.known_proposals.get(proposal_id)
        if prop is None:
            raise Refused(409, f"proposal {proposal_id} is not known to this session")
        if self.kind == "recognition":
            return await self.turn("approve", prop.target["viewpoint"], proposal_id)
        return await self.act("approve", int(prop.target["part"]), prop.target.get("direction"), proposal_id)

    async def turn(self, source: str, viewpoint: list[float], proposal_id: str | None = None) -> dict[str, Any]:
        """Recognition: turn the held object to `viewpoint` [elevation, azimuth] degrees, look,
        and store the iteration (the belief after it). Returns the step once it is durable."""
        self._check_can_act("recognition")
        el, az = float(viewpoint[0]), float(viewpoint[1])
        if not (np.isfinite(el) and np.isfinite(az) and -90.0 <= el <= 90.0):
            raise Refused(422, "viewpoint must be [elevation in -90..90, azimuth] in degrees")
        await self.ensure_started()
        async with self.act_lock:
            if proposal_id is not None:
                self._claim(proposal_id)
            self._check_can_act("recognition")
            got, particles, scene_state = await self._on_robot(
                "rotation", "rotate", ([el, az],), "particles")
            probs = [float(p) for p in got["probabilities"]]
            record = {
                "t": len(self.steps),
                "source": source,
                "action": None,
                "viewpoint": [float(got["viewpoint"][0]), float(got["viewpoint"][1])],
                "direction": None,
                "observed": [],
                "new_parts": [],
                "proposal_id": proposal_id,
                "at": time.time(),
                "probabilities": [p if np.isfinite(p) else 0.0 for p in probs],
                "entropy": inference_float(got["entropy"]),
            }
            await asyncio.to_thread(
                self.manager.store.add_step, self.id, record["t"], record,
                log_json=self.record, scene_state=scene_state,
            )
            if proposal_id is not None:
                await asyncio.to_thread(self.manager.store.add_decision, self.id, proposal_id, "approve")
            self.particles_info = particles
            self.scene_state = scene_state
            self.steps.append(record)
            self._after_step(record)
            return record

    def _after_step(self, record: dict[str, Any]) -> None:
        """The state moved: proposals made before are stale; think again; tell the pages."""
        self.version += 1
        self.error = None
        if self.proposal is not None and self.proposal.status == "open":
            self.proposal.status = "stale"
        self.proposal = None
        self.thought.clear()
        self.wake.set()
        self.publish({"type": "step", "step": record})
        self.publish_state()

    async def reject(self, proposal_id: str) -> Proposal | None:
        async with self.act_lock:
            prop = self.known_proposals.get(proposal_id)
            if prop is None:
                raise Refused(409, f"proposal {proposal_id} is not known to this session")
            if prop is not self.proposal or prop.status != "open" or prop.version != self.version:
                raise Refused(409, f"proposal {proposal_id} is no longer the open proposal")
            prop.status = "rejected"
            await asyncio.to_thread(self.manager.store.add_decision, self.id, proposal_id, "reject")
            if prop.index + 1 < len(prop.ranked):
                nxt = Proposal(secrets.token_hex(8), prop.version, prop.made_at_step, prop.ranked, prop.index + 1)
                self.known_proposals[nxt.id] = nxt
                self.proposal = nxt
                await asyncio.to_thread(
                    self.manager.store.add_proposal, self.id, nxt.id, nxt.made_at_step, {"target": nxt.target}
                )
            else:
                self.proposal = None
            self.publish({"type": "proposal", "proposal": self.proposal_json()})
            return self.proposal

    async def step_policy(self) -> dict[str, Any]:
        """One cycle with the policy's own choice (auto and paused modes)."""
        if self.mode == "manual":
            raise Refused(409, "manual mode: approve the proposal to step")
        self._check_can_act(self.kind)
        prop = await self.current_proposal()
        if self.kind == "recognition":
            return await self.turn("policy", prop.target["viewpoint"], prop.id)
        return await self.act("policy", int(prop.target["part"]), prop.target.get("direction"), prop.id)

    async def rescan(self) -> dict[str, Any]:
        self._check_can_act()
        await self.ensure_started()
        async with self.act_lock:
            result, parts_info, scene_state = await self._on_robot("rescan", "rescan", (), "parts")
            result = {**result, "action": None}
            return await self._record("rescan", result, parts_info, scene_state, None, None)

    # --------------------------------------------------------- stop, mode, labels

    async def _latch(self, reason: str) -> None:
        self.stopped = True
        self.stop_reason = reason
        if self.mode == "auto":
            self.mode = "paused"
        await asyncio.to_thread(
            self.manager.store.update_session, self.id, stopped=True, stop_reason=reason, mode=self.mode
        )
        self.publish_state()

    async def stop(self, reason: str = "operator stop") -> None:
        """Latch the stop at once. The robot halts whatever it is doing: a Stop pressed on
        any session's page must stop the one robot, so a session acting at that moment is
        latched too (its operator resets it explicitly)."""
        robot = self.manager.robot
        # Latch first, persist after: the robot must not wait for a fsync.
        self.stopped = True
        acting = robot.acting_for
        if acting is not None or robot.holder == self.id:
            robot.process.stop()
        await self._latch(reason)
        other = self.manager.sessions.get(acting) if acting not in (None, self.id) else None
        if other is not None and not other.stopped:
            other.stopped = True
            await other._latch(f"stopped from session {self.id}")

    async def reset_stop(self) -> None:
        robot = self.manager.robot
        async with self.act_lock:
            if robot.holder == self.id and robot.process.alive:
                async with robot.lock:
                    robot.process.clear_stop()
                    await robot.process.call("reset_stop")
            self.stopped = False
            self.stop_reason = None
            await asyncio.to_thread(self.manager.store.update_session, self.id, stopped=False, stop_reason=None)
        self.wake.set()
        self.publish_state()

    async def set_mode(self, mode: str) -> None:
        if mode == "auto" and self.source != "robot":
            raise Refused(409, "an imported session has no robot: it cannot run in auto mode")
        self.mode = mode
        await asyncio.to_thread(self.manager.store.update_session, self.id, mode=mode)
        self.wake.set()
        self.publish_state()

    async def set_ground_truth(self, labels: dict[str, Any] | None, obj: str | None) -> None:
        if self.kind == "segmentation":
            if obj is not None:
                raise Refused(422, "segmentation ground truth is `labels`, not `object`")
            if labels is None:
                raise Refused(422, "give `labels`: {part id: label or null}")
            n = self.n_parts
            merged = dict(self.labels)
            for key, value in labels.items():
                part = int(key)
                if not 0 <= part < n:
                    raise Refused(422, f"part {part} is not a part of this session ({n} parts)")
                if value is None:
                    merged.pop(part, None)
                else:
                    merged[part] = value
            kinds = {type(v) for v in merged.values()}
            if len(kinds) > 1:
                raise Refused(422, "labels must be all integers or all strings")
            await asyncio.to_thread(
                self.manager.store.set_labels,
                self.id,
                {str(k): v for k, v in merged.items()},
                {"labels": labels},
                None,
            )
            self.labels = merged
        else:
            if labels is not None:
                raise Refused(422, "recognition ground truth is `object`, not `labels`")
            if obj is None:
                raise Refused(422, "give `object`: the name of the object in the hand")
            known = (self.record or {}).get("objects")
            if known and obj not in known:
                raise Refused(422, f"unknown object {obj!r}; known: {', '.join(known)}")
            await asyncio.to_thread(self.manager.store.set_labels, self.id, {}, {"object": obj}, obj)
            self.object_label = obj
        self.publish({"type": "labels", "labels": {str(k): v for k, v in self.labels.items()}, "object": self.object_label})
        self.publish_state()

    async def ground_truth_from_scene(self) -> None:
        """Take the labels the simulator knows (a robot session's objects)."""
        if self.source != "robot":
            raise Refused(409, "an imported session has no scene to ask")
        await self.ensure_started()
        robot = self.manager.robot
        async with robot.lock:
            await robot.attach(self)
            gt = await robot.process.call("ground_truth")
        if self.kind == "recognition":
            await self.set_ground_truth(None, str(gt))
            return
        await self.set_ground_truth({str(i): v for i, v in enumerate(gt[: self.n_parts])}, None)

    async def quality(self) -> dict[str, Any]:
        """Fowlkes-Mallows per log prefix (index 0: before any action) and mean uncertainty."""
        if self.kind != "segmentation":
            its = self.iterations()
            objects = (self.record or {}).get("objects") or []
            k = objects.index(self.object_label) if self.object_label in objects else None
            return {
                "kind": self.kind,
                "steps": list(range(len(its))),
                "true_probability": [None if k is None else inference_float(it["probabilities"][k]) for it in its],
                "entropy": [inference_float(it["entropy"]) if it["entropy"] is not None else None for it in its],
                "labelled": int(self.object_label is not None),
            }
        if self.log is None:
            return {"kind": self.kind, "steps": [], "fowlkes_mallows": [], "entropy": [], "labelled": len(self.labels)}
        log_ = self.log
        fms: list[float | None] = []
        ents: list[float | None] = []
        for t in range(log_.n_steps + 1):
            if t not in self.quality_cache:
                self.quality_cache[t] = await self.manager.compute(
                    inference.prefix_coassignment, log_, self.seed, self.settings.samples, t,
                    self.visual_prior(log_),
                )
            co, ent = self.quality_cache[t]
            fms.append(inference.fowlkes_mallows_at(co, self.labels, log_.born_by(t)))
            ents.append(inference_float(ent))
        return {
            "kind": self.kind,
            "steps": list(range(log_.n_steps + 1)),
            "fowlkes_mallows": fms,
            "entropy": ents,
            "labelled": len(self.labels),
        }

    async def close(self) -> None:
        self.closed = True
        self.wake.set()
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self.task


def inference_float(x: Any) -> float | None:
    v = float(x)
    return v if np.isfinite(v) else None


class SessionManager:
    """All sessions, the robot, the compute worker and the store."""

    def __init__(self, settings: Settings, store: Store) -> None:
        self.settings = settings
        self.store = store
        self.sessions: dict[str, Session] = {}
        self.robot = Robot(settings)
        self.listeners: list[Callable[[Session, dict[str, Any]], None]] = []
        self._background: set[asyncio.Task[Any]] = set()
        self._compute_lock = asyncio.Lock()
        self._pool: Any = None
        #: the newest learned visual prior; sessions made from now on use it
        self.visual_prior: dict[str, Any] | None = store.latest_visual_prior()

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
                s = Session(self, row)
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
        from core.segmentation.visual import calibrate_weight, learn_prior_from_logs

        logs, ids = [], []
        for s in self.sessions.values():
            if s.kind == "segmentation" and s.log is not None and len(s.labels) >= 2:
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
        params = ({"clue": "shape", "k0": prior.k0, "nu0": prior.nu0, "psi": prior.psi}
                  if isinstance(prior, ShapePrior) else
                  {"clue": "compact", "sigma": prior.sigma, "v": prior.v})
        params["weight"] = prior.weight
        if scores is not None:
            params["weight_scores"] = {str(w): round(v, 5) for w, v in scores.items()}
        record = {**params, "scenes": used, "sessions": ids, "at": time.time()}
        await asyncio.to_thread(self.store.add_visual_prior, record)
        self.visual_prior = record
        return record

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
        spec = self.robot.recognition_factory
        if spec is None:
            return False
        import importlib.util

        try:
            return importlib.util.find_spec(spec.partition(":")[0]) is not None
        except (ImportError, ValueError):
            return False

    async def create(self, kind: str, scene: str | None, seed: int | None, mode: str) -> Session:
        self._check_room()
        if kind == "recognition" and not self.recognition_available():
            raise Refused(422, "recognition sessions are not available with this robot")
        if kind == "segmentation" and self.robot.factory is None:
            raise Refused(409, "this server has no robot (--robot none): import a log instead")
        row = SessionRow(
            id=secrets.token_hex(6),
            kind=kind,
            # --scene names a segmentation scene; a recognition scene is an object set
            scene=scene or (self.settings.scene if kind == "segmentation" else None),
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
        s = Session(self, row)
        self.sessions[s.id] = s
        s.start()
        return s

    async def import_log(self, obj: Any, seed: int | None) -> Session:
        self._check_room()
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
        s = Session(self, row)
        self.sessions[sid] = s
        s.start()
        return s

    async def delete(self, session_id: str) -> None:
        s = self.get(session_id)
        if self.robot.acting_for == s.id:
            self.robot.process.stop()
        del self.sessions[session_id]
        await s.close()
        if self.robot.holder == s.id:
            self.robot.holder = None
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
