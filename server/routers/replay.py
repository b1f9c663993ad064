"""The timeline (belief at a step), what-if branches, methods side by side, the audit trail,
the labelled part cloud, and who the caller is."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response

from server.deps import ManagerDep, OperatorName, SessionDep
from server.schemas import AuditEntry, Branch, CompareOut, SessionOut, WhoAmI
from server.sessions import Refused, SegmentationSession
from server.sessions.audit import record

router = APIRouter(tags=["replay"])
S = "/api/sessions/{session_id}"
Step = Annotated[int | None, Query(ge=0, le=100_000, description="actions done (default: now)")]
Part = Annotated[int | None, Query(ge=0, le=1_000_000, description="a part id: its pair row")]


@router.get(f"{S}/belief", response_model=dict[str, Any])
async def belief(session: SessionDep, at: Step = None, part: Part = None) -> dict:
    """The belief after `at` actions, as the session had it then (deterministic: the same
    log and seed give the same answer, also after a restart).

    segmentation: {t, n_parts, consensus, uncertainty, pair (P(part and j in one object) for
    every j, with `part`), samples, centres, born, proposal (made then), step (taken from
    there), current}; recognition: {t, objects, probabilities, entropy, viewpoint, knn,
    proposal, step, current}."""
    return await session.belief_at_json(at, part)


@router.get(f"{S}/compare", response_model=CompareOut)
async def compare(session: SessionDep) -> dict:
    """Fowlkes-Mallows per step of gibbs, pairwise and rigid on this session's log, against
    its labels."""
    if not isinstance(session, SegmentationSession):
        raise Refused(409, f"{session.kind} sessions have no segmentation methods to compare")
    return await session.compare()


@router.post(f"{S}/branch", status_code=201, response_model=SessionOut)
async def branch(body: Branch, session: SessionDep, manager: ManagerDep, who: OperatorName) -> dict:
    """A new session that starts as this one was after `at` actions: the first `at` steps,
    log and labels are this one's; in simulation its robot restores the scene stored at that
    step and then acts on its own (manual mode)."""
    s = await manager.branch(session, body.at)
    detail = {"at": body.at, "session": s.id}
    await record(session, "branch", detail=detail)
    await record(s, "create", detail={"branched_from": session.id, "at": body.at})
    return s.state()


@router.get(f"{S}/audit", response_model=list[AuditEntry])
async def audit(session: SessionDep, manager: ManagerDep) -> list[dict]:
    """Every act on the session, oldest first: who, what, which proposal."""
    import asyncio

    return await asyncio.to_thread(manager.store.audit, session.id)


@router.get(f"{S}/parts.ply", response_class=Response,
            responses={200: {"content": {"text/plain": {}}}})
async def parts_ply(session: SessionDep) -> Response:
    """The part cloud as ASCII PLY with a `part` and a `label` field (-1: unlabelled)."""
    if not isinstance(session, SegmentationSession):
        raise Refused(409, f"{session.kind} sessions have no parts")
    return Response(session.parts_ply(), media_type="text/plain",
                    headers={"Content-Disposition": f'attachment; filename="{session.id}.ply"'})


@router.get("/api/whoami", response_model=WhoAmI)
async def whoami(who: OperatorName) -> dict:
    """The operator the token belongs to ("admin" for NUDGE_OPERATOR_TOKEN)."""
    return {"operator": who}
