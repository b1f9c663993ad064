"""Segmentation sessions: push to segment (van Hoof et al. 2014).

The session's state is its interaction log, the latest parts view of the episode (centres,
normals, found, one planned push per part; `robots.episodes.types.PartsView`) and the
belief after the log. Candidates are the born parts the episode planned a push for; the
proposal carries that plan and approving executes exactly it. Overrides plan a push for
the operator's part (and direction) in the episode, which refuses (422) what it cannot do.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import asdict
from typing import Any

import numpy as np

from core.provenance import code_version
from core.segmentation import belief as beliefs
from core.segmentation.gibbs import ShapePrior, VisualPrior
from core.segmentation.interaction_log import UNSEEN, InteractionLog
from core.segmentation.policy import RankedPush, stop_decision
from core.segmentation.visual import prior_from_dict
from robots.episodes.types import FirstLook, PartsView, PlannedPush, PushOutcome
from server.db import SessionRow
from server.sessions import audit
from server.sessions.base import Proposal, Session, finite_or_none
from server.sessions.errors import Refused, RobotError, RobotRefused


class SegmentationSession(Session):
    kind = "segmentation"

    def __init__(self, manager: Any, row: SessionRow) -> None:
        super().__init__(manager, row)
        self.log: InteractionLog | None = None
        if row.log_json is not None:
            self.log = InteractionLog.from_json(row.log_json)
        #: the visual prior this session uses (fixed when it was made), or None
        self.visual_info: dict[str, Any] | None = row.visual
        self.view: PartsView | None = None
        self.clouds: tuple[np.ndarray, ...] = ()  # display only, not stored
        if self.stored_view is not None:
            self.view = PartsView.from_geometry_json(self.stored_view)
        self.belief: beliefs.Belief | None = None
        self.quality_cache: dict[int, tuple[np.ndarray, float]] = {}
        #: beliefs after k actions asked for by the timeline ((k, parts) -> Belief), the last 64
        self.belief_cache: dict[tuple[int, int], beliefs.Belief] = {}

    # ---------------------------------------------------------------- views

    @property
    def n_steps(self) -> int:
        return 0 if self.log is None else self.log.n_steps

    @property
    def n_parts(self) -> int:
        return 0 if self.log is None else self.log.n_parts

    @property
    def looked(self) -> bool:
        return self.log is not None

    @property
    def ready(self) -> bool:
        # an imported log has no robot: its belief is shown, it proposes nothing
        return self.log is not None and (self.source != "robot" or self.view is not None)

    def labelled(self) -> int:
        return len(self.labels)

    def extra_state(self) -> dict[str, Any]:
        return {"visual_prior": self.visual_info}

    def record_json(self) -> Any:
        return None if self.log is None else self.log.to_json()

    def episode_kwargs(self) -> dict[str, Any]:
        kwargs = super().episode_kwargs()
        db = self.settings.db_path()
        if str(db) != ":memory:":
            # raw RGB-D and poses of every observation, beside the database, for
            # `nudge reperceive` (episodes that do not record ignore it)
            kwargs["recording_dir"] = str(db.parent / "recordings" / self.id)
        return kwargs

    def provenance(self) -> dict[str, Any]:
        return {**super().provenance(),
                "settings": {"samples": self.settings.samples,
                             "alpha": beliefs.gibbs_config(10).alpha,
                             "visual_prior": self.visual_info}}

    def first_look(self, first: FirstLook) -> None:
        if self.log is not None:
            return
        n = int(first.n_parts)
        if n < 1:
            raise RobotError("the robot sees no parts in this scene")
        self.log = InteractionLog(n, np.zeros(0, np.int64), np.zeros((0, n), np.int8),
                                  positions=np.asarray(first.positions, float).reshape(n, 3),
                                  provenance=self.provenance())

    async def _fetch_view(self) -> PartsView:
        return await self.manager.robot.process.call("parts")

    def _view_json(self, view: PartsView) -> dict[str, Any]:
        return view.geometry_json()

    def _adopt_view(self, view: PartsView) -> None:
        self.view = view
        self.clouds = tuple(view.clouds)

    def visual_prior(self, log_: InteractionLog) -> VisualPrior | ShapePrior | None:
        """The spatial clue for this session's sampler: its prior, if it has one and the log
        has part positions (records learned before the shape clue are the paper's)."""
        info = self.visual_info
        if info is None or log_.positions is None:
            return None
        return prior_from_dict(info)

    def labels_list(self) -> list[Any] | None:
        if not self.labels or self.log is None:
            return None
        return [self.labels.get(i) for i in range(self.log.n_parts)]

    def export_log(self) -> dict[str, Any]:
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
        v = self.view
        b = self.belief if self.belief is not None and self.belief.t == self.n_steps else None
        out = []
        for i in range(self.log.n_parts):
            known = v is not None and i < v.n_parts
            centre = (v.centres[i].tolist() if known else
                      self.log.positions[i].tolist() if self.log.positions is not None else None)
            plan = v.plans[i] if known else None
            out.append({
                "id": i,
                "centre": centre,
                "normal": v.normals[i].tolist() if known else None,
                "reachable": plan is not None,
                "plan": None if plan is None else plan.to_json(),
                "found": bool(v.found[i]) if known else self.source != "robot",
                "born": int(self.log.born[i]),
                "label": self.labels.get(i),
                "consensus": None if b is None or i >= len(b.consensus) else int(b.consensus[i]),
                "uncertainty": None if b is None or i >= len(b.uncertainty) else finite_or_none(b.uncertainty[i]),
            })
        return out

    def belief_json(self) -> dict[str, Any]:
        b = self.belief
        if b is None:
            return {"t": None, "consensus": [], "uncertainty": [], "samples": []}
        return {
            "t": b.t,
            "consensus": b.consensus.tolist(),
            "uncertainty": [finite_or_none(u) for u in b.uncertainty],
            "samples": b.samples.tolist(),
            "seconds": b.seconds,
        }

    # ------------------------------------------------------------- thinking

    def candidates(self) -> list[int]:
        """Parts the robot may push now: born, with a planned push (a robot session)."""
        if self.log is None or self.source != "robot" or self.view is None:
            return []
        born = self.log.born_by(self.log.n_steps)
        plans = self.view.plans
        return [i for i in range(self.log.n_parts) if born[i] and i < len(plans) and plans[i] is not None]

    def no_proposal_reason(self) -> str:
        if self.source != "robot":
            return "an imported session proposes no pushes: it has no robot"
        if self.proposal is None and self.failed_proposals():
            return "no candidate push left: the robot refused every one (rescan, or override)"
        return "no candidate push: no part is reachable"

    async def think(self) -> None:
        """Belief and proposal for the current state (the sampler in the compute worker)."""
        assert self.log is not None
        version, log_ = self.version, self.log
        self.thought.clear()
        self.status = "thinking"
        self.publish_state()
        try:
            b = await self.manager.compute(
                beliefs.belief, log_, self.seed, self.settings.samples, self.candidates(),
                self.visual_prior(log_), None if self.view is None else self.view.found,
            )
        finally:
            self.status = "idle"
        if version != self.version or self.closed:
            return  # the state moved on while sampling: the loop thinks again
        self.belief = b
        self.quality_cache[b.t] = (b.coassignment, float(np.mean(b.uncertainty)) if len(b.uncertainty) else 0.0)
        assert self.view is not None or not b.gains
        ranked = []
        for part, gain in b.gains:
            plan = self.view.plans[part] if self.view is not None else None
            if plan is None:
                continue
            pj = plan.to_json()
            ranked.append({"part": int(part), "gain": float(gain),
                           "gain_se": float(b.gain_se.get(part, 0.0)), "plan": pj,
                           "direction": pj["direction"]})
        done = None
        if ranked:
            decision = stop_decision([RankedPush(r["part"], r["gain"], r["gain_se"]) for r in ranked],
                                     self.settings.stop_below)
            done = asdict(decision)
        await self._offer(ranked, version, done)
        self.publish_state()
        self.publish({"type": "belief", **self.belief_json()})
        self.publish_proposal()

    # ------------------------------------------------------------- acting

    def _check_part(self, part: int) -> None:
        assert self.log is not None
        if not 0 <= part < self.log.n_parts:
            raise Refused(422, f"part {part} is not a part of this session (0..{self.log.n_parts - 1})")
        if not self.log.born_by(self.log.n_steps)[part]:
            raise Refused(422, f"part {part} is not born yet")
        v = self.view
        if v is not None and part < v.n_parts and not v.found[part]:
            raise Refused(422, f"part {part} was not found in the latest observation: "
                               "where it is now is not known")

    async def approve(self, proposal_id: str) -> dict[str, Any]:
        """Execute exactly the proposal's planned push; answers once the step is stored."""
        self._check_can_act()
        if proposal_id not in self.known_proposals:
            raise Refused(409, f"proposal {proposal_id} is not known to this session")
        return await self._push_proposal("approve", proposal_id)

    async def _policy_act(self, prop: Proposal) -> dict[str, Any]:
        return await self._push_proposal("policy", prop.id)

    async def _push_proposal(self, source: str, proposal_id: str) -> dict[str, Any]:
        await self._ensure_ready_to_act()
        async with self.act_lock:
            self._check_can_act()
            prop = self._claim(proposal_id)
            target = prop.target
            plan = PlannedPush.from_json(int(target["part"]), target["plan"])
            try:
                self._check_part(plan.part)
            except Refused as exc:
                await self._fail(prop, exc.message, advance=True)
                raise
            outcome, view, state = await self._act_on_robot("push", "push", (plan,), prop)
            return await self._record(source, outcome, view, state, prop, plan)

    async def override(self, part: int, direction: list[float] | None) -> dict[str, Any]:
        """The operator's push of `part` (along `direction`, default into its visible
        surface), planned by the episode and executed now; logged as an override."""
        self._check_can_act()
        await self._ensure_ready_to_act()
        async with self.act_lock:
            self._check_can_act()
            self._check_part(part)
            if direction is not None:
                d = np.asarray(direction, float)
                norm = float(np.linalg.norm(d))
                if not np.all(np.isfinite(d)) or norm < 1e-6:
                    raise Refused(422, "direction must be a non-zero finite 3-vector")
                direction = (d / norm).tolist()
            plan = await self._plan(part, direction)
            outcome, view, state = await self._act_on_robot("push", "push", (plan,), None)
            return await self._record("override", outcome, view, state, None, plan)

    async def _plan(self, part: int, direction: list[float] | None) -> PlannedPush:
        robot = self.manager.robot
        async with robot.lock:
            try:
                await robot.attach(self)
                d = None if direction is None else np.asarray(direction, float)
                return await robot.process.call("plan", int(part), d)
            except RobotRefused as exc:
                raise Refused(422, str(exc).split(": ", 1)[-1]) from None
            except RobotError as exc:
                robot.release(self.id)
                raise Refused(503, f"robot: {exc}") from None

    async def rescan(self) -> dict[str, Any]:
        """The scene was changed by hand: observe again, log no push."""
        self._check_can_act()
        await self._ensure_ready_to_act()
        async with self.act_lock:
            self._check_can_act()
            outcome, view, state = await self._act_on_robot("rescan", "rescan", (), None)
            return await self._record("rescan", outcome, view, state, None, None)

    async def _record(self, source: str, outcome: PushOutcome, view: PartsView,
                      episode_state: Any, prop: Proposal | None,
                      plan: PlannedPush | None) -> dict[str, Any]:
        assert self.log is not None
        n_old = self.log.n_parts
        new_log = self.log.extend(outcome.action, outcome.observed, outcome.n_parts,
                                  outcome.positions)
        row = (new_log.observed[-1] if outcome.action is not None
               else np.full(new_log.n_parts, UNSEEN, np.int8))
        record = {
            "t": len(self.steps),
            "source": source,
            "action": None if outcome.action is None else int(outcome.action),
            "viewpoint": None,
            "direction": None if plan is None else plan.direction.tolist(),
            "plan": None if plan is None else plan.to_json(),
            "observed": [None if v == UNSEEN else int(v) for v in row],
            "new_parts": list(range(n_old, new_log.n_parts)),
            "proposal_id": None if prop is None else prop.id,
            "operator": audit.ACTOR.get(),
            "at": time.time(),
        }
        view_json = view.geometry_json()
        await asyncio.to_thread(
            self.manager.store.add_step, self.id, record["t"], record,
            log_json=new_log.to_json(), scene_state={"episode": episode_state, "view": view_json},
        )
        # Acknowledged only now, after the durable write.
        self.log = new_log
        self._adopt(episode_state, view, view_json)
        await self._stored(record, prop)
        return record

    # ------------------------------------------------------------- replay

    async def belief_at(self, k: int) -> beliefs.Belief:
        """The belief after k actions: the posterior of the log as it was then
        (`InteractionLog.at`) with the session's seed stream for step k, so it is the one the
        session showed then, and the same after a restart. Computed in the compute worker,
        kept for the last few steps asked."""
        assert self.log is not None
        log_k = self.log.at(k)
        if (self.belief is not None and self.belief.t == k == self.n_steps
                and len(self.belief.consensus) == log_k.n_parts):
            return self.belief
        key = (k, log_k.n_parts)  # a rescan adds parts without a step
        cached = self.belief_cache.get(key)
        if cached is not None:
            return cached
        b = await self.manager.compute(beliefs.belief, log_k, self.seed, self.settings.samples,
                                       None, self.visual_prior(log_k))
        if len(self.belief_cache) >= 64:
            self.belief_cache.pop(next(iter(self.belief_cache)))
        self.belief_cache[key] = b
        return b

    async def view_at(self, k: int) -> PartsView | None:
        """The parts view stored with the state after k actions (None before any record)."""
        if k == self.n_steps:
            return self.view
        idx = self.record_index_at(k)
        if idx < 0:
            return None
        stored = await asyncio.to_thread(self.manager.store.step_scene_state, self.id, idx)
        if not isinstance(stored, dict) or not stored.get("view"):
            return None
        return PartsView.from_geometry_json(stored["view"])

    async def belief_at_json(self, k: int, part: int | None) -> dict[str, Any]:
        """GET .../belief?at=K&part=i: the belief, scene and proposal after k actions."""
        if self.log is None:
            raise Refused(409, "nothing observed yet: the robot has not looked at the scene")
        k = self.check_step(k)
        n_k = int(np.count_nonzero(self.log.born <= k))
        if part is not None and not 0 <= part < n_k:
            raise Refused(422, f"part {part} is not a part of this session after {k} steps "
                               f"(0..{n_k - 1})")
        b = await self.belief_at(k)
        view = await self.view_at(k)
        if view is not None and view.n_parts >= n_k:
            centres = np.asarray(view.centres, float)[:n_k].tolist()
        elif self.log.positions is not None:
            centres = self.log.positions[:n_k].tolist()
        else:
            centres = None
        n = min(n_k, len(b.consensus))
        return {
            "t": k,
            "n_parts": n,
            "current": k == self.n_steps,
            "consensus": b.consensus[:n].tolist(),
            "uncertainty": [finite_or_none(u) for u in b.uncertainty[:n]],
            "pair": None if part is None else [float(x) for x in b.coassignment[part, :n]],
            "samples": b.samples[:20, :n].tolist(),
            "centres": centres,
            "born": [bool(x) for x in self.log.born[:n] <= k],
            "proposal": await self.proposal_at(k),
            "step": self.action_from(k),
        }

    async def compare(self) -> dict[str, Any]:
        """Fowlkes-Mallows per step of gibbs (as /quality), pairwise and rigid on this log,
        against the labels."""
        from core.segmentation import baselines

        q = await self.quality()
        out: dict[str, list[float | None]] = {"gibbs": q["fowlkes_mallows"], "pairwise": [], "rigid": []}
        if self.log is not None:
            for t in range(self.log.n_steps + 1):
                prefix, born = self.log.prefix(t), self.log.born_by(t)
                for name, fn in (("pairwise", baselines.pairwise), ("rigid", baselines.rigid)):
                    out[name].append(beliefs.fowlkes_mallows_at(fn(prefix), self.labels, born))
        return {"steps": q["steps"], "methods": out, "labelled": len(self.labels)}

    def parts_ply(self) -> str:
        """The part cloud as ASCII PLY: x y z (m, robot frame), part, label (-1: unlabelled;
        string labels numbered in sorted order, named in `comment label` lines). After a
        restart the clouds (display only, not stored) are gone: then one vertex per part at
        its centre."""
        if self.log is None:
            raise Refused(409, "nothing observed yet: the robot has not looked at the scene")
        names = sorted({v for v in self.labels.values() if isinstance(v, str)})
        code = {name: i for i, name in enumerate(names)}

        def label_of(i: int) -> int:
            v = self.labels.get(i)
            return -1 if v is None else code[v] if isinstance(v, str) else int(v)

        rows: list[str] = []
        clouds = list(self.clouds)[: self.n_parts]
        if clouds and any(len(c) for c in clouds):
            for i, c in enumerate(clouds):
                lab = label_of(i)
                rows += [f"{x:.5f} {y:.5f} {z:.5f} {i} {lab}" for x, y, z in np.asarray(c, float).reshape(-1, 3)]
            kind = "part clouds"
        else:
            centres = self.view.centres if self.view is not None else self.log.positions
            for i, (x, y, z) in enumerate(np.asarray(centres, float).reshape(-1, 3)[: self.n_parts]):
                rows.append(f"{x:.5f} {y:.5f} {z:.5f} {i} {label_of(i)}")
            kind = "part centres (the clouds are not kept across a restart)"
        head = ["ply", "format ascii 1.0", f"comment nudge session {self.id}: {kind}",
                *[f"comment label {i} {name}" for name, i in code.items()],
                f"element vertex {len(rows)}", "property float x", "property float y",
                "property float z", "property int part", "property int label", "end_header"]
        return "\n".join(head + rows) + "\n"

    # --------------------------------------------------------- labels, quality

    async def set_ground_truth(self, labels: dict[str, Any] | None, obj: str | None) -> None:
        """Merge `labels` ({part id: label or null}) into the labels: one undoable act."""
        if obj is not None:
            raise Refused(422, "segmentation ground truth is `labels`, not `object`")
        if labels is None:
            raise Refused(422, "give `labels`: {part id: label or null}")
        async with self.label_lock:
            merged = dict(self.labels)
            for key, value in labels.items():
                part = self._label_part(key)
                if value is None:
                    merged.pop(part, None)
                else:
                    merged[part] = value
            await self._label_act("label", merged, {"labels": labels})

    def _label_part(self, key: Any) -> int:
        n = self.n_parts
        part = int(key)
        if not 0 <= part < n:
            raise Refused(422, f"part {part} is not a part of this session ({n} parts)")
        return part

    async def _label_act(self, act: str, merged: dict[int, Any], change: dict[str, Any]) -> None:
        """Store `merged` as the labels (one undoable act of the label history) and tell the
        pages (caller holds the label lock). Refused (422) if it mixes integer and string
        labels; nothing changes then."""
        if len({type(v) for v in merged.values()}) > 1:
            raise Refused(422, "labels must be all integers or all strings")
        before = {"labels": {str(k): v for k, v in sorted(self.labels.items())}, "object": None}
        await asyncio.to_thread(
            self.manager.store.set_labels, self.id,
            {str(k): v for k, v in sorted(merged.items())}, change, None,
            before=before, act=act, operator=audit.ACTOR.get(),
        )
        self.labels = merged
        await self._labels_changed()

    def ground_truth_json(self) -> dict[str, Any]:
        undo, redo = self.label_history
        return {"labels": {str(k): v for k, v in sorted(self.labels.items())},
                "object": None, "undo": undo, "redo": redo}

    async def ground_truth_from_scene(self) -> None:
        """Take the labels the simulator knows (a robot session's objects): one act."""
        gt = await self._ground_truth_from_robot()
        merged = {i: v for i, v in enumerate(gt[: self.n_parts]) if v is not None}
        async with self.label_lock:
            await self._label_act("from-scene", merged, {"from": "scene"})

    async def ground_truth_from_consensus(self) -> None:
        """Label every part by the robot's current consensus (integer labels: the consensus
        object index), so the operator only corrects its mistakes: one act. 409 before the
        first belief of the current state."""
        b = self.belief
        if b is None or b.t != self.n_steps or len(b.consensus) != self.n_parts:
            raise Refused(409, "the sampler has no belief for the current step yet; try again "
                               "once the proposal is shown")
        merged = {i: int(c) for i, c in enumerate(b.consensus)}
        async with self.label_lock:
            await self._label_act("from-consensus", merged, {"from": "consensus", "t": b.t})

    def _restore_labels(self, state: dict[str, Any]) -> None:
        self.labels = {int(k): v for k, v in state["labels"].items()}

    async def quality(self) -> dict[str, Any]:
        """Fowlkes-Mallows per log prefix (index 0: before any action) and mean uncertainty."""
        if self.log is None:
            return {"kind": self.kind, "steps": [], "fowlkes_mallows": [], "entropy": [],
                    "labelled": len(self.labels)}
        log_ = self.log
        fms: list[float | None] = []
        ents: list[float | None] = []
        for t in range(log_.n_steps + 1):
            if t not in self.quality_cache:
                self.quality_cache[t] = await self.manager.compute(
                    beliefs.prefix_coassignment, log_, self.seed, self.settings.samples, t,
                    self.visual_prior(log_),
                )
            co, ent = self.quality_cache[t]
            fms.append(beliefs.fowlkes_mallows_at(co, self.labels, log_.born_by(t)))
            ents.append(finite_or_none(ent))
        return {
            "kind": self.kind,
            "steps": list(range(log_.n_steps + 1)),
            "fowlkes_mallows": fms,
            "entropy": ents,
            "labelled": len(self.labels),
        }
