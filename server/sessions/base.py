"""What both kinds of session share: mode, the stop latch, proposals tied to state versions,
connected pages, the start of the robot, and the perception-action loop.

The loop of a session waits for a change, then
1. thinks (`think`, the kind's own): a ranked list of candidate actions for the current
   state, turned into a proposal tied to the session's state version (every step bumps it,
   so a proposal made before is stale);
2. in auto mode, while an operator page is connected and the stop is not latched, executes
   the proposal itself.

Reads stay reads: nothing here that a GET calls reaches the robot. The robot is started by
an act (creating the session, `POST .../start`, or any act of the session), and everything
a proposal needs (the part geometry and planned pushes, or the planner's viewpoints) is
fetched by that act and stored with the step, so a proposal is made without the robot, also
after a restart.

Every act goes through `_act_on_robot` under the session's act lock and the robot's lock, so
two approvals at once act once and one session holds the robot at a time. A claimed proposal
whose act fails is never left in use: refused by the robot it is marked failed with the
reason and the next candidate is proposed; a robot failure or a latched stop marks it failed
and proposes the same action again under a new id (nothing was stored, the scene is
restored from the store on the next act).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from core.provenance import code_version
from server.db import SessionRow
from server.robot_process import RobotError, RobotRefused
from server.sessions import audit
from server.sessions.errors import Refused
from server.settings import Settings

if TYPE_CHECKING:
    from server.sessions.manager import SessionManager

log = logging.getLogger("nudge.sessions")

#: how many failed proposals of the current state the proposal JSON lists
FAILED_SHOWN = 5


@dataclass
class Proposal:
    """A proposed action and the state version it was made for.

    ranked: the candidates best first ({"part", "gain", "plan", ...} or {"viewpoint",
    "gain"}); index: the one proposed now (after rejections and refusals); status: open,
    used, rejected, stale or failed (then `reason` says why)."""

    id: str
    version: int
    made_at_step: int
    ranked: list[dict[str, Any]]
    index: int
    status: str = "open"
    reason: str | None = None
    #: segmentation: the stopping rule's verdict for this state ({done, part, gain, se,
    #: bound, threshold}), or None
    done: dict[str, Any] | None = None

    @property
    def target(self) -> dict[str, Any]:
        return self.ranked[self.index]

    def as_json(self, session_id: str, n_alternatives: int,
                failed: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "proposal_id": self.id,
            "session_id": session_id,
            "made_at_step": self.made_at_step,
            "target": self.target,
            "alternatives": self.ranked[self.index + 1 : self.index + 1 + n_alternatives],
            "status": self.status,
            "reason": self.reason,
            "failed": failed,
            "done": self.done,
        }


def finite_or_none(x: Any) -> float | None:
    v = float(x)
    return v if np.isfinite(v) else None


class Session:
    """One session (state in memory, mirrored in the store); subclassed per kind."""

    kind: ClassVar[str]

    def __init__(self, manager: SessionManager, row: SessionRow) -> None:
        self.manager = manager
        self.id = row.id
        self.scene = row.scene
        self.seed = row.seed
        self.mode = row.mode
        self.stopped = row.stopped
        self.stop_reason = row.stop_reason
        self.source = row.source
        self.created = row.created
        #: the stored scene: {"episode": the episode's save_scene, "view": what proposals
        #: need (part geometry and plans, or the planner's viewpoints)}
        self.episode_state: Any = None
        self.stored_view: dict[str, Any] | None = None
        self._load_scene_state(row.scene_state)
        self.labels: dict[int, Any] = {int(k): v for k, v in row.labels.items()}
        self.object_label: str | None = row.object
        #: (acts that can be undone, acts that can be redone) of the label history
        self.label_history: tuple[int, int] = manager.store.label_counts(row.id)
        self.steps: list[dict[str, Any]] = list(row.steps)
        #: {"session", "at"} when this session is a branch of another (POST .../branch)
        self.branched_from: dict[str, Any] | None = (
            ((row.log_json or {}).get("provenance") or {}).get("branched_from")
            if isinstance(row.log_json, dict) else None)
        self.version = len(self.steps)
        self.proposal: Proposal | None = None
        self.known_proposals: dict[str, Proposal] = {}
        self.thought_version: int | None = None
        self.think_failed: int | None = None
        self.status = "idle"
        self.error: str | None = None
        self.pages = 0
        self.act_lock = asyncio.Lock()
        #: labelling acts one at a time: each reads the labels, then stores its result
        self.label_lock = asyncio.Lock()
        self.wake = asyncio.Event()
        self.thought = asyncio.Event()  # set when the proposal is current
        self.subscribers: set[asyncio.Queue[dict[str, Any]]] = set()
        self.task: asyncio.Task[None] | None = None
        self.start_task: asyncio.Task[None] | None = None
        self.closed = False

    def _load_scene_state(self, stored: Any) -> None:
        if isinstance(stored, dict) and set(stored) == {"episode", "view"}:
            self.episode_state, self.stored_view = stored["episode"], stored["view"]
        else:  # a database made before views were stored: the episode's state alone
            self.episode_state, self.stored_view = stored, None

    # ------------------------------------------------------------ kind hooks

    @property
    def settings(self) -> Settings:
        return self.manager.settings

    @property
    def n_steps(self) -> int:
        raise NotImplementedError

    @property
    def n_parts(self) -> int:
        return 0

    @property
    def looked(self) -> bool:
        """The robot has looked at this session's scene (or the log was imported)."""
        raise NotImplementedError

    @property
    def ready(self) -> bool:
        """A proposal can be made without the robot: it looked and what proposals need is
        at hand."""
        return self.looked and self.stored_view is not None

    def episode_kwargs(self) -> dict[str, Any]:
        return {"scene": self.manager.scene_ref(self.kind, self.scene), "seed": self.seed}

    def first_look(self, first: Any) -> None:
        """The robot's first look at the scene (the episode's reset result)."""
        raise NotImplementedError

    async def _fetch_view(self) -> Any:
        """With the robot held: what proposals need, as the episode reports it (the kind's
        own). It becomes the session's only once the act is stored (`_adopt`)."""
        raise NotImplementedError

    def _view_json(self, view: Any) -> dict[str, Any]:
        """The stored form of a fetched view."""
        raise NotImplementedError

    def _adopt_view(self, view: Any) -> None:
        """Take a fetched view as the session's (after the durable write)."""
        raise NotImplementedError

    def _adopt(self, episode_state: Any, view: Any, view_json: dict[str, Any]) -> None:
        """After the durable write: the scene and the view the robot reported become the
        session's (a failed act leaves the stored ones, which the next act restores)."""
        self.episode_state, self.stored_view = episode_state, view_json
        self._adopt_view(view)

    async def think(self) -> None:
        raise NotImplementedError

    def record_json(self) -> Any:
        """The session's log or record, as stored."""
        raise NotImplementedError

    def extra_state(self) -> dict[str, Any]:
        return {}

    def labelled(self) -> int:
        raise NotImplementedError

    async def _policy_act(self, prop: Proposal) -> dict[str, Any]:
        raise NotImplementedError

    async def approve(self, proposal_id: str) -> dict[str, Any]:
        raise NotImplementedError

    def provenance(self) -> dict[str, Any]:
        return {
            "code_version": code_version(),
            "seed": self.seed,
            "session": self.id,
            "scene": self.scene,
            "robot": self.settings.robot if self.source == "robot" else None,
            "time": time.time(),
        }

    # ---------------------------------------------------------------- views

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
            "robot_started": self.looked and self.source == "robot",
            "status": self.status,
            "error": self.error,
            "labelled": self.labelled(),
            "operator_pages": self.pages,
            "created": self.created,
            "branched_from": self.branched_from,
            **self.extra_state(),
        }

    def failed_proposals(self) -> list[dict[str, Any]]:
        """The failed proposals of the current state, newest first, with their reasons."""
        out = [
            {"proposal_id": p.id, "target": p.target, "reason": p.reason}
            for p in self.known_proposals.values()
            if p.status == "failed" and p.made_at_step == self.n_steps
        ]
        return out[::-1][:FAILED_SHOWN]

    def proposal_json(self) -> dict[str, Any] | None:
        if self.proposal is None:
            return None
        return self.proposal.as_json(self.id, self.settings.alternatives, self.failed_proposals())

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

    def publish_proposal(self) -> None:
        self.publish({"type": "proposal", "proposal": self.proposal_json()})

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
        """Start the session's loop (not the robot)."""
        self.task = asyncio.create_task(self._run(), name=f"session-{self.id}")
        self.wake.set()

    def _current(self) -> bool:
        """The proposal (or the finding that there is none) is for the current state."""
        return self.thought_version == self.version

    def _thinking_failed(self) -> None:
        """Wake whoever waits for a proposal: this state has none (see `error`)."""
        if not self._current():
            self.think_failed = self.version
            self.thought.set()

    async def _run(self) -> None:
        audit.ACTOR.set("auto")  # this task's own context: the loop's acts are the policy's
        while not self.closed:
            await self.wake.wait()
            self.wake.clear()
            if self.closed:
                break
            try:
                if self.ready and not self._current():
                    await self.think()
                if (
                    self.mode == "auto"
                    and self.proposal is not None
                    and (self.proposal.done or {}).get("done")
                ):
                    # the stopping rule: no push is expected to pay; the operator decides
                    self.mode = "paused"
                    await asyncio.to_thread(self.manager.store.update_session, self.id, mode="paused")
                    await audit.record(self, "mode", detail={"mode": "paused", "reason": "done",
                                                             **self.proposal.done})
                    self.publish_state()
                elif (
                    self.mode == "auto"
                    and self.pages > 0
                    and not self.stopped
                    and self.source == "robot"
                    and self.proposal is not None
                    and self.proposal.status == "open"
                ):
                    await audit.audited(self, "step", self.step_policy(),
                                        proposal_id=self.proposal.id)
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

    async def _offer(self, ranked: list[dict[str, Any]], version: int,
                     done: dict[str, Any] | None = None) -> None:
        """Make the best of `ranked` the proposal for state `version` (none if empty), with
        the stopping rule's verdict `done`."""
        if ranked:
            self.proposal = Proposal(secrets.token_hex(8), version, self.n_steps, ranked, 0, done=done)
            self.known_proposals[self.proposal.id] = self.proposal
            await asyncio.to_thread(
                self.manager.store.add_proposal, self.id, self.proposal.id, self.n_steps,
                {"target": self.proposal.target, "ranked": ranked[:20]},
            )
        else:
            self.proposal = None
        self.thought_version = version
        self.thought.set()

    async def current_proposal(self, timeout: float = 120.0) -> Proposal:
        """The open proposal for the current state, waiting while it is computed (and while
        a start of the robot that is under way finishes). Never reaches the robot."""
        await self._await_ready(timeout)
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
            raise Refused(409, self.no_proposal_reason())
        return self.proposal

    def no_proposal_reason(self) -> str:
        return "no candidate action"

    # ------------------------------------------------------------- starting

    def request_start(self) -> None:
        """Start the robot for this session in the background (an act: the caller holds
        the token). A start already under way is not doubled."""
        if self.source != "robot" or (self.start_task is not None and not self.start_task.done()):
            return
        self.status = "starting"
        self.start_task = asyncio.create_task(self._start_robot(), name=f"start-{self.id}")
        # a failed start is shown in the session's state; nobody has to await it
        self.start_task.add_done_callback(lambda t: t.cancelled() or t.exception())

    async def start_robot(self) -> None:
        """POST .../start: start (or restart) the robot for this session and wait for it."""
        if self.source != "robot":
            raise Refused(409, "this session was imported from a log: it has no robot")
        self.request_start()
        assert self.start_task is not None
        await asyncio.shield(self.start_task)
        if not self.ready:
            raise Refused(503, self.error or "the robot could not start")

    async def _await_ready(self, timeout: float) -> None:
        if self.ready:
            return
        task = self.start_task
        if task is not None and not task.done():
            try:
                await asyncio.wait_for(asyncio.shield(task), timeout)
            except TimeoutError:
                raise Refused(503, "the robot is still starting; try again") from None
            except Exception:
                pass
        if self.ready:
            return
        if self.source != "robot":
            raise Refused(409, "this session has no log")
        if self.status == "error" and self.error:
            raise Refused(409, f"{self.error}; POST /api/sessions/{self.id}/start to retry")
        raise Refused(409, "the robot has not looked at this scene yet: "
                           f"POST /api/sessions/{self.id}/start")

    async def _start_robot(self) -> None:
        robot = self.manager.robot
        async with robot.lock:
            if self.ready:
                self.status = "idle"
                self.publish_state()
                return
            self.status = "starting"
            self.publish_state()
            try:
                await robot.attach(self)
                view = await self._fetch_view()
                state = await robot.process.call("save_scene")
            except (RobotError, Refused) as exc:
                # e.g. the simulator is not installed: the session shows the error and stays
                # usable (delete it, or POST .../start again once fixed).
                self.status = "error"
                self.error = f"the robot could not start: {exc}"
                robot.release(self.id)
                self.publish_state()
                raise
            view_json = self._view_json(view)
            await asyncio.to_thread(
                self.manager.store.update_session, self.id, log_json=self.record_json(),
                scene_state={"episode": state, "view": view_json},
            )
            self._adopt(state, view, view_json)
            self.status = "idle"
            self.error = None
            self.version += 1  # a proposal thought without this view is discarded
            self.wake.set()
            self.publish_state()

    async def _ensure_ready_to_act(self) -> None:
        """Acts may start the robot themselves (they hold the token)."""
        if self.ready:
            return
        if self.start_task is not None and not self.start_task.done():
            with contextlib.suppress(Exception):
                await asyncio.shield(self.start_task)
        if not self.ready:
            await self.start_robot()

    # ------------------------------------------------------------- acting

    def _check_can_act(self) -> None:
        if self.source != "robot":
            raise Refused(409, "this session was imported from a log: it has no robot to act with")
        if self.stopped:
            raise Refused(409, "the stop is latched: reset it first")

    def _claim(self, proposal_id: str) -> Proposal:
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
        return prop

    async def _fail(self, prop: Proposal, reason: str, *, advance: bool) -> None:
        """The act of a claimed proposal failed: mark it failed with the reason and offer the
        next candidate (`advance`: the robot refused this one) or the same one again under a
        new id (the robot failed or was stopped: nothing was done)."""
        prop.status = "failed"
        prop.reason = reason
        await asyncio.to_thread(self.manager.store.add_decision, self.id, prop.id, "failed")
        if self.proposal is prop and prop.version == self.version:
            nxt = prop.index + 1 if advance else prop.index
            if nxt < len(prop.ranked):
                new = Proposal(secrets.token_hex(8), prop.version, prop.made_at_step, prop.ranked, nxt,
                               done=prop.done)
                self.known_proposals[new.id] = new
                self.proposal = new
                await asyncio.to_thread(
                    self.manager.store.add_proposal, self.id, new.id, new.made_at_step,
                    {"target": new.target, "after_failed": prop.id},
                )
            else:
                self.proposal = None
        self.publish_proposal()
        self.publish_state()

    async def _act_on_robot(self, what: str, op: str, args: tuple[Any, ...],
                            prop: Proposal | None) -> tuple[Any, Any, Any]:
        """One act of the robot for this session (caller holds the act lock): hold the robot,
        give it this session's scene, refuse under a latched stop, call `op(*args)`, then
        fetch the view and the scene state. A refusal by the robot is 422; a failure under
        a latched stop latches this session too (409); any other failure releases the
        episode for reopening and is 503. A claimed `prop` is never left in use."""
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
                view = await self._fetch_view()
                scene_state = await robot.process.call("save_scene")
            except RobotRefused as exc:
                reason = str(exc).split(": ", 1)[-1]
                if prop is not None:
                    await self._fail(prop, reason, advance=True)
                raise Refused(422, reason) from None
            except Refused as exc:
                if prop is not None:
                    await self._fail(prop, exc.message, advance=False)
                raise
            except RobotError as exc:
                robot.release(self.id)  # the episode may be broken: reopen on next use
                if robot.process.stop_latched or self.stopped:
                    await self._latch(f"{what} aborted: {exc}")
                    if prop is not None:
                        await self._fail(prop, f"{what} aborted: the stop was latched", advance=False)
                    raise Refused(409, f"{what} aborted: the stop is latched") from None
                self.error = str(exc)
                if prop is not None:
                    await self._fail(prop, f"the robot failed: {exc}", advance=False)
                raise Refused(503, f"robot: {exc}") from None
            finally:
                robot.acting_for = None
                self.status = "idle"
        return result, view, scene_state

    async def _stored(self, record: dict[str, Any], prop: Proposal | None) -> None:
        """After the step is durable: the proposal's decision, then the state moves on."""
        if prop is not None:
            await asyncio.to_thread(self.manager.store.add_decision, self.id, prop.id, "approve")
        self.steps.append(record)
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
                nxt = Proposal(secrets.token_hex(8), prop.version, prop.made_at_step, prop.ranked,
                               prop.index + 1, done=prop.done)
                self.known_proposals[nxt.id] = nxt
                self.proposal = nxt
                await asyncio.to_thread(
                    self.manager.store.add_proposal, self.id, nxt.id, nxt.made_at_step, {"target": nxt.target}
                )
            else:
                self.proposal = None
            self.publish_proposal()
            return self.proposal

    async def step_policy(self) -> dict[str, Any]:
        """One cycle with the policy's own choice (auto and paused modes)."""
        if self.mode == "manual":
            raise Refused(409, "manual mode: approve the proposal to step")
        self._check_can_act()
        await self._ensure_ready_to_act()
        prop = await self.current_proposal()
        return await self._policy_act(prop)

    # --------------------------------------------------------- stop, mode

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

    # ------------------------------------------------------------- replay

    @staticmethod
    def is_action(record: dict[str, Any]) -> bool:
        """A step record of an action (a push or a rotation), not a rescan."""
        return record.get("action") is not None or record.get("viewpoint") is not None

    def check_step(self, k: int | None) -> int:
        """K, the number of actions done (default: now); 422 outside 0..n_steps."""
        if k is None:
            return self.n_steps
        if not 0 <= k <= self.n_steps:
            raise Refused(422, f"step {k} is outside 0..{self.n_steps}")
        return k

    def record_index_at(self, k: int) -> int:
        """The index of the last step record of the state after k actions (the k-th action or
        a rescan after it); -1 for the state before any record."""
        done, idx = 0, -1
        for i, rec in enumerate(self.steps):
            done += self.is_action(rec)
            if done == k:
                idx = i
            elif done > k:
                break
        return idx

    def action_from(self, k: int) -> dict[str, Any] | None:
        """The record of the action taken from the state after k actions (None: not yet)."""
        for rec in self.steps[self.record_index_at(k) + 1:]:
            if self.is_action(rec):
                return rec
        return None

    async def proposal_at(self, k: int) -> dict[str, Any] | None:
        """The first proposal made for the state after k actions: its target, id, status and
        the ranked candidates (best five), or None."""
        made = await asyncio.to_thread(self.manager.store.proposals_at, self.id, k)
        if not made:
            return None
        first = made[0]
        target = first.get("target") or {}
        return {**target, "proposal_id": first["proposal_id"], "status": first["status"],
                "ranked": (first.get("ranked") or [target])[:5]}

    # ------------------------------------------------------------- labels

    def ground_truth_json(self) -> dict[str, Any]:
        """{labels, object, undo, redo}: the ground truth and how many labelling acts can be
        undone and redone."""
        raise NotImplementedError

    def _restore_labels(self, state: dict[str, Any]) -> None:
        """Take the labels of a label-history state ({"labels", "object"})."""
        raise NotImplementedError

    async def _labels_changed(self) -> None:
        self.label_history = await asyncio.to_thread(self.manager.store.label_counts, self.id)
        self.publish({"type": "labels", **self.ground_truth_json(), "operator": audit.ACTOR.get()})
        self.publish_state()

    async def undo_labels(self, redo: bool = False) -> None:
        """Undo the newest labelling act (or redo the one undone last); 409 when none. The
        history is in the store: a reload or a restart keeps it."""
        async with self.label_lock:
            state = await asyncio.to_thread(self.manager.store.undo_labels, self.id, redo=redo,
                                            operator=audit.ACTOR.get())
            if state is None:
                raise Refused(409, f"nothing to {'redo' if redo else 'undo'}")
            self._restore_labels(state)
            await self._labels_changed()

    async def _ground_truth_from_robot(self) -> Any:
        if self.source != "robot":
            raise Refused(409, "an imported session has no scene to ask")
        await self._ensure_ready_to_act()
        robot = self.manager.robot
        async with robot.lock:
            try:
                await robot.attach(self)
                return await robot.process.call("ground_truth")
            except RobotError as exc:
                robot.release(self.id)
                raise Refused(503, f"robot: {exc}") from None

    async def close(self) -> None:
        self.closed = True
        self.wake.set()
        for task in (self.task, self.start_task):
            if task is not None and not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
