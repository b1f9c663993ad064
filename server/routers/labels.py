"""Ground truth, quality per step, and the interaction log (export and import)."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Body, Query

from server.deps import ManagerDep, Operator, SessionDep
from server.schemas import GroundTruthOut, GroundTruthUpdate, QualityOut, Seed, SessionOut
from server.sessions import Refused

router = APIRouter(tags=["labels"])


def _gt(session: Any) -> dict:
    return {"labels": {str(k): v for k, v in sorted(session.labels.items())}, "object": session.object_label}


@router.get("/api/sessions/{session_id}/ground-truth", response_model=GroundTruthOut)
async def get_ground_truth(session: SessionDep) -> dict:
    return _gt(session)


@router.put("/api/sessions/{session_id}/ground-truth", response_model=GroundTruthOut, dependencies=[Operator])
async def put_ground_truth(body: GroundTruthUpdate, session: SessionDep) -> dict:
    """Merge labels into what is there (null removes); recognition: the object's name."""
    await session.set_ground_truth(body.labels, body.object)
    return _gt(session)


@router.post(
    "/api/sessions/{session_id}/ground-truth/from-scene",
    response_model=GroundTruthOut,
    dependencies=[Operator],
)
async def ground_truth_from_scene(session: SessionDep) -> dict:
    """Label every part with the object the simulator knows it belongs to."""
    await session.ground_truth_from_scene()
    return _gt(session)


@router.get("/api/sessions/{session_id}/quality", response_model=QualityOut)
async def quality(session: SessionDep) -> dict:
    """Per step: Fowlkes-Mallows (Eq. 4) of the posterior after that prefix vs the labels."""
    return await session.quality()


@router.get("/api/sessions/{session_id}/log", response_model=dict[str, Any])
async def export_log(session: SessionDep) -> dict:
    """The interaction log (nudge.interaction-log/1) with the labels as ground truth."""
    return session.export_log()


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
