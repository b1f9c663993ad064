"""Recognition sessions: turn to recognise (Browatzki et al. 2012).

The filter lives in the robot process with the episode; every act brings back the belief,
the planner's ranked viewpoints and the particles for the 3-D view, and stores them, so a
proposal is made without the robot. Viewpoints are [elevation, azimuth] in degrees with the
elevation the polar angle of `core.recognition.view_sphere` (0..180) everywhere: REST, the
store, the page and the 3-D view. The session stops proposing once the entropy is below
`recognition_entropy_stop` or after `recognition_max_iterations` rotations (the paper: H <
0.1 or 15 iterations).
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np

from core.provenance import code_version
from core.recognition.view_sphere import to_unit
from robots.episodes.types import Particles, RecognitionBelief, ViewCandidate
from server.db import SessionRow
from server.sessions import audit
from server.sessions.base import Proposal, Session, finite_or_none
from server.sessions.errors import Refused, RobotError, RobotRefused

RECOGNITION_FORMAT = "nudge.recognition-record/1"


def check_viewpoint(viewpoint: Any) -> list[float]:
    """[elevation (polar, 0..180), azimuth] degrees, finite; 422 otherwise."""
    try:
        el, az = (float(x) for x in viewpoint)
    except (TypeError, ValueError):
        raise Refused(422, "viewpoint must be [elevation, azimuth] in degrees") from None
    if not (np.isfinite(el) and np.isfinite(az) and 0.0 <= el <= 180.0):
        raise Refused(422, "viewpoint must be [elevation (polar angle) in 0..180, azimuth] in degrees")
    return [el, az % 360.0]


def check_record(obj: Any) -> tuple[list[str], list[dict[str, Any]], str | None]:
    """(objects, iterations, ground truth) of a recognition record, checked: ValueError
    naming the field at fault otherwise."""
    if not isinstance(obj, dict) or obj.get("format") != RECOGNITION_FORMAT:
        raise ValueError(f"format must be {RECOGNITION_FORMAT!r}")
    objects = obj.get("objects")
    if (not isinstance(objects, list) or not objects or len(objects) > 1000
            or not all(isinstance(o, str) and 0 < len(o) <= 64 for o in objects)
            or len(set(objects)) != len(objects)):
        raise ValueError("objects must be a list of distinct names (1..64 characters)")
    its = obj.get("iterations")
    if not isinstance(its, list) or not 1 <= len(its) <= 5000:
        raise ValueError("iterations must be a list of 1..5000 beliefs (the first look first)")
    out = []
    for t, it in enumerate(its):
        if not isinstance(it, dict):
            raise ValueError(f"iterations[{t}] must be an object")
        try:
            vp = check_viewpoint(it.get("viewpoint"))
        except Refused as exc:
            raise ValueError(f"iterations[{t}].viewpoint: {exc.message}") from None
        p = it.get("probabilities")
        if (not isinstance(p, list) or len(p) != len(objects)
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in p)):
            raise ValueError(f"iterations[{t}].probabilities must be {len(objects)} numbers")
        pa = np.asarray(p, float)
        if not np.all(np.isfinite(pa)) or pa.min() < 0 or abs(pa.sum() - 1.0) > 1e-3:
            raise ValueError(f"iterations[{t}].probabilities must be >= 0 and sum to 1")
        h = it.get("entropy")
        if h is not None and (not isinstance(h, int | float) or isinstance(h, bool)
                              or not np.isfinite(h) or h < 0):
            raise ValueError(f"iterations[{t}].entropy must be a finite number >= 0 or null")
        knn = it.get("knn")
        if knn is not None:
            q = knn.get("probability") if isinstance(knn, dict) else None
            if (knn.get("object") not in objects or not isinstance(q, int | float)
                    or isinstance(q, bool) or not 0.0 <= q <= 1.0):
                raise ValueError(f"iterations[{t}].knn must be {{object (one of objects), "
                                 "probability (0..1)}")
            knn = {"object": knn["object"], "probability": float(q)}
        out.append({"viewpoint": vp, "probabilities": pa.tolist(),
                    "entropy": None if h is None else float(h), "knn": knn})
    truth = obj.get("ground_truth")
    if truth is not None and truth not in objects:
        raise ValueError("ground_truth must be one of objects, or null")
    return list(objects), out, truth


class RecognitionSession(Session):
    kind = "recognition"

    def __init__(self, manager: Any, row: SessionRow) -> None:
        super().__init__(manager, row)
        #: {"format", "objects", "initial": {viewpoint, probabilities, entropy},
        #: "provenance"}; the iterations are the steps
        self.record: dict[str, Any] | None = row.log_json
        self.particles_info: dict[str, Any] | None = None
        if self.stored_view is not None:
            self.particles_info = self.stored_view.get("particles")

    # ---------------------------------------------------------------- views

    @property
    def n_steps(self) -> int:
        return sum(1 for st in self.steps if st.get("viewpoint") is not None)

    @property
    def looked(self) -> bool:
        return self.record is not None

    def labelled(self) -> int:
        return int(self.object_label is not None)

    def record_json(self) -> Any:
        return self.record

    def first_look(self, first: RecognitionBelief) -> None:
        if self.record is not None:
            return
        self.record = {
            "format": RECOGNITION_FORMAT,
            "objects": [str(o) for o in first.objects],
            "initial": first.to_json(),
            "provenance": self.provenance(),
        }

    async def _fetch_view(self) -> dict[str, Any]:
        proc = self.manager.robot.process
        cands: list[ViewCandidate] = []
        if self.done_reason() is None:
            cands = await proc.call("candidates", timeout=self.settings.act_timeout_s)
        parts: Particles = await proc.call("particles")
        ranked = [
            {"viewpoint": [float(c.viewpoint[0]), float(c.viewpoint[1])], "gain": float(c.gain)}
            for c in cands
            if np.all(np.isfinite(c.viewpoint)) and np.isfinite(c.gain)
        ]
        particles = {"viewpoints": np.asarray(parts.viewpoints, float).tolist(),
                     "objects": np.asarray(parts.objects, np.int64).tolist(),
                     "weights": np.asarray(parts.weights, float).tolist()}
        return {"candidates": ranked, "particles": particles,
                "display": await self._fetch_display(proc)}

    async def _fetch_display(self, proc: Any) -> dict[str, Any] | None:
        """The episode's in-hand scene for the 3-D view (`InHandScene.to_json`), or None
        when the episode draws none (it has no `display`)."""
        try:
            scene = await proc.call("display", timeout=self.settings.act_timeout_s)
        except RobotRefused:
            return None
        except RobotError as exc:
            if str(exc).startswith("AttributeError"):
                return None
            raise
        return scene.to_json()

    def _view_json(self, view: dict[str, Any]) -> dict[str, Any]:
        return view

    def _adopt_view(self, view: dict[str, Any]) -> None:
        self.particles_info = view["particles"]

    def iterations(self) -> list[dict[str, Any]]:
        """The belief after the first look and after every rotation."""
        if self.record is None:
            return []
        keys = ("viewpoint", "probabilities", "entropy", "knn")
        return [{k: self.record["initial"].get(k) for k in keys}] + [
            {k: st.get(k) for k in keys} for st in self.steps if st.get("viewpoint") is not None
        ]

    def view_particles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Particles for the 3-D view: (P, 3) unit directions in the hand frame
        (`core.recognition.view_sphere.to_unit` of their viewpoints), (P,) object index,
        (P,) weight; None before the first look."""
        info = self.particles_info
        if not info or not info.get("viewpoints"):
            return None
        vp = np.asarray(info["viewpoints"], float).reshape(-1, 2)
        return to_unit(vp), np.asarray(info["objects"], np.int64), np.asarray(info["weights"], float)

    def view_display(self) -> dict[str, Any] | None:
        """For the 3-D view: the in-hand scene stored with the latest act
        (`robots.episodes.types.InHandScene.to_json`: object, hand and camera poses, the
        expected-entropy raster), the planner's candidates [{viewpoint, gain}], and the belief
        (objects, probabilities, entropy, viewpoint); None before the first look."""
        its = self.iterations()
        if not its:
            return None
        view = self.stored_view or {}
        return {"scene": view.get("display"), "candidates": list(view.get("candidates") or []),
                "objects": list((self.record or {}).get("objects") or []),
                "probabilities": its[-1].get("probabilities"), "entropy": its[-1].get("entropy"),
                "viewpoint": its[-1].get("viewpoint")}

    def done_reason(self) -> str | None:
        """Why the session proposes no more rotations (None: it goes on)."""
        its = self.iterations()
        stop_h = self.settings.recognition_entropy_stop
        if its and its[-1]["entropy"] is not None and its[-1]["entropy"] < stop_h:
            return f"recognised: the entropy is below {stop_h:g} nats"
        if self.n_steps >= self.settings.recognition_max_iterations:
            return f"stopped after {self.settings.recognition_max_iterations} rotations"
        return None

    def no_proposal_reason(self) -> str:
        return f"no rotation proposed: {self.done_reason() or 'no candidate viewpoint'}"

    def export_log(self) -> dict[str, Any]:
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

    def belief_json(self) -> dict[str, Any]:
        last = self.steps[self.record_index_at(self.n_steps)] if self.n_steps else (self.record or {}).get("initial")
        return {"t": self.n_steps, "objects": list((self.record or {}).get("objects") or []),
                "iterations": self.iterations()[-1:], "knn": (last or {}).get("knn")}

    # ------------------------------------------------------------- thinking

    async def think(self) -> None:
        """The planner's ranked viewpoints, as the last act brought them back."""
        version = self.version
        ranked: list[dict[str, Any]] = []
        if self.done_reason() is None and self.stored_view is not None:
            ranked = list(self.stored_view.get("candidates") or [])
        await self._offer(ranked, version)
        self.publish_state()
        self.publish({"type": "belief", **self.belief_json()})
        self.publish_proposal()

    # ------------------------------------------------------------- acting

    async def approve(self, proposal_id: str) -> dict[str, Any]:
        self._check_can_act()
        if proposal_id not in self.known_proposals:
            raise Refused(409, f"proposal {proposal_id} is not known to this session")
        return await self._turn("approve", None, proposal_id)

    async def _policy_act(self, prop: Proposal) -> dict[str, Any]:
        return await self._turn("policy", None, prop.id)

    async def override(self, viewpoint: Any) -> dict[str, Any]:
        """Turn the held object to the operator's viewpoint now; logged as an override."""
        return await self._turn("override", check_viewpoint(viewpoint), None)

    async def _turn(self, source: str, viewpoint: list[float] | None,
                    proposal_id: str | None) -> dict[str, Any]:
        """Turn the held object to `viewpoint` (or the proposal's), look, and store the
        iteration (the belief after it). Returns the step once it is durable."""
        self._check_can_act()
        await self._ensure_ready_to_act()
        async with self.act_lock:
            self._check_can_act()
            prop = None
            if proposal_id is not None:
                prop = self._claim(proposal_id)
                viewpoint = check_viewpoint(prop.target["viewpoint"])
            assert viewpoint is not None
            got, view, state = await self._act_on_robot(
                "rotation", "rotate", (np.asarray(viewpoint, float),), prop)
            b = got.to_json()
            record = {
                "t": len(self.steps),
                "source": source,
                "action": None,
                "viewpoint": b["viewpoint"],
                "direction": None,
                "observed": [],
                "new_parts": [],
                "proposal_id": proposal_id,
                "operator": audit.ACTOR.get(),
                "at": time.time(),
                "probabilities": b["probabilities"],
                "entropy": b["entropy"],
                "knn": b.get("knn"),  # the kNN baseline's guess, when the episode makes one
            }
            await asyncio.to_thread(
                self.manager.store.add_step, self.id, record["t"], record,
                log_json=self.record, scene_state={"episode": state, "view": view},
            )
            self._adopt(state, view, view)
            await self._stored(record, prop)
            return record

    # ------------------------------------------------------------- replay

    async def belief_at_json(self, k: int | None, part: int | None) -> dict[str, Any]:
        """GET .../belief?at=K: P(object) after k rotations, the kNN baseline's guess then
        (when the episode gives one) and the proposal made then."""
        if self.record is None:
            raise Refused(409, "nothing observed yet: the object has not been looked at")
        if part is not None:
            raise Refused(422, "recognition sessions have no parts: leave out `part`")
        k = self.check_step(k)
        it = self.iterations()[k]
        rec = self.steps[self.record_index_at(k)] if k > 0 else self.record["initial"]
        return {
            "t": k,
            "current": k == self.n_steps,
            "objects": list(self.record["objects"]),
            "probabilities": [finite_or_none(x) for x in it["probabilities"]],
            "entropy": None if it["entropy"] is None else finite_or_none(it["entropy"]),
            "viewpoint": it["viewpoint"],
            "knn": rec.get("knn"),
            "proposal": await self.proposal_at(k),
            "step": self.action_from(k),
        }

    # --------------------------------------------------------- labels, quality

    async def set_ground_truth(self, labels: dict[str, Any] | None, obj: str | None) -> None:
        if labels is not None:
            raise Refused(422, "recognition ground truth is `object`, not `labels`")
        if obj is None:
            raise Refused(422, "give `object`: the name of the object in the hand")
        known = (self.record or {}).get("objects")
        if known and obj not in known:
            raise Refused(422, f"unknown object {obj!r}; known: {', '.join(known)}")
        async with self.label_lock:
            await asyncio.to_thread(
                self.manager.store.set_labels, self.id, {}, {"object": obj}, obj,
                before={"labels": {}, "object": self.object_label}, act="label",
                operator=audit.ACTOR.get(),
            )
            self.object_label = obj
            await self._labels_changed()

    def ground_truth_json(self) -> dict[str, Any]:
        undo, redo = self.label_history
        return {"labels": {}, "object": self.object_label, "undo": undo, "redo": redo}

    def _restore_labels(self, state: dict[str, Any]) -> None:
        self.object_label = state["object"]

    async def ground_truth_from_scene(self) -> None:
        gt = await self._ground_truth_from_robot()
        await self.set_ground_truth(None, str(gt))

    async def quality(self) -> dict[str, Any]:
        """The true object's probability and the entropy per iteration."""
        its = self.iterations()
        objects = (self.record or {}).get("objects") or []
        k = objects.index(self.object_label) if self.object_label in objects else None
        return {
            "kind": self.kind,
            "steps": list(range(len(its))),
            "true_probability": [None if k is None else finite_or_none(it["probabilities"][k]) for it in its],
            "entropy": [finite_or_none(it["entropy"]) if it["entropy"] is not None else None for it in its],
            "labelled": int(self.object_label is not None),
        }
