"""Ground truth, quality per step, and the interaction log (export and import)."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated, Any

from fastapi import APIRouter, Body, Query

from server.deps import ManagerDep, Operator, SessionDep
from server.schemas import GroundTruthOut, GroundTruthUpdate, QualityOut, Seed, SessionOut
from server.sessions import Refused, SegmentationSession
from server.sessions.audit import audited

router = APIRouter(tags=["labels"])
GT = "/api/sessions/{session_id}/ground-truth"


@router.get(GT, response_model=GroundTruthOut)
async def get_ground_truth(session: SessionDep) -> dict:
    """The labels (recognition: the object), and how many labelling acts can be undone and
    redone."""
    return session.ground_truth_json()


@router.put(GT, response_model=GroundTruthOut, dependencies=[Operator])
async def put_ground_truth(body: GroundTruthUpdate, session: SessionDep) -> dict:
    """Merge labels into what is there (null removes); recognition: the object's name. One
    undoable act."""
    detail = {"labels": body.labels} if body.labels is not None else {"object": body.object}
    await audited(session, "label", session.set_ground_truth(body.labels, body.object), detail=detail)
    return session.ground_truth_json()


@router.post(f"{GT}/from-scene", response_model=GroundTruthOut, dependencies=[Operator])
async def ground_truth_from_scene(session: SessionDep) -> dict:
    """Label every part with the object the simulator knows it belongs to (one act)."""
    await audited(session, "from-scene", session.ground_truth_from_scene())
    return session.ground_truth_json()


@router.post(f"{GT}/from-consensus", response_model=GroundTruthOut, dependencies=[Operator])
async def ground_truth_from_consensus(session: SessionDep) -> dict:
    """Label every part by the robot's current consensus, so that only its mistakes need
    correcting (one act; 409 before the sampler's first belief of this step)."""
    if not isinstance(session, SegmentationSession):
        raise Refused(409, f"{session.kind} sessions have no consensus to label from")
    await audited(session, "from-consensus", session.ground_truth_from_consensus())
    return session.ground_truth_json()


@router.post(f"{GT}/undo", response_model=GroundTruthOut, dependencies=[Operator])
async def undo(session: SessionDep) -> dict:
    """Undo the newest labelling act; 409 when there is none."""
    await audited(session, "undo", session.undo_labels())
    return session.ground_truth_json()


@router.post(f"{GT}/redo", response_model=GroundTruthOut, dependencies=[Operator])
async def redo(session: SessionDep) -> dict:
    """Redo the labelling act undone last; 409 when there is none (a new act ends the list)."""
    await audited(session, "redo", session.undo_labels(redo=True))
    return session.ground_truth_json()


@router.get("/api/sessions/{session_id}/quality", response_model=QualityOut)
async def quality(session: SessionDep) -> dict:
    """Per step: Fowlkes-Mallows (Eq. 4) of the posterior after that prefix vs the labels."""
    return await session.quality()


@router.get("/api/sessions/{session_id}/log", response_model=dict[str, Any])
async def export_log(session: SessionDep, manager: ManagerDep) -> dict:
    """The interaction log (nudge.interaction-log/1) with the labels as ground truth; its
    provenance carries the audit trail (who did what)."""
    out = session.export_log()
    out["provenance"]["audit"] = await asyncio.to_thread(manager.store.audit, session.id)
    return out


@router.post("/api/sessions/import", status_code=201, response_model=SessionOut, dependencies=[Operator])
async def import_log(
    manager: ManagerDep,
    log: Annotated[dict[str, Any], Body(description="an interaction log, nudge.interaction-log/1")],
    seed: Annotated[Seed | None, Query(description="the session's seed (default: the log's)")] = None,
) -> dict:
    """A session from a log, with no robot: inspect, label, score; it cannot act."""
    try:
        json.dumps(log, allow_nan=False)
    except ValueError:
        raise Refused(422, "the log holds NaN or infinity") from None
    s = await manager.import_log(log, seed)
    return s.state()
