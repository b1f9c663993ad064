"""Proposals and acts: approve, reject, override, step, rescan."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import Operator, SessionDep
from server.schemas import Override, ProposalDecision, ProposalOut, StepResult
from server.sessions import RecognitionSession, Refused, SegmentationSession
from server.sessions.audit import audited

router = APIRouter(prefix="/api/sessions/{session_id}", tags=["actions"])


@router.get("/proposal", response_model=ProposalOut)
async def get_proposal(session: SessionDep) -> dict:
    """The proposed action with its ranked alternatives (waits while the sampler runs, and
    while a start of the robot under way finishes). A read: it never starts or moves the
    robot (409 when the robot has not looked yet and no start is under way)."""
    await session.current_proposal()
    out = session.proposal_json()
    assert out is not None
    return out


@router.post("/proposal/approve", response_model=StepResult, dependencies=[Operator])
async def approve(body: ProposalDecision, session: SessionDep) -> dict:
    """Execute exactly that proposal; answers once the step is stored. Used or stale: 409."""
    step = await audited(session, "approve", session.approve(body.proposal_id),
                         proposal_id=body.proposal_id)
    return {"session": session.state(), "step": step}


@router.post("/proposal/reject", response_model=ProposalOut | None, dependencies=[Operator])
async def reject(body: ProposalDecision, session: SessionDep) -> dict | None:
    """Discard it; the next-best candidate becomes the proposal (null when none is left)."""
    await audited(session, "reject", session.reject(body.proposal_id), proposal_id=body.proposal_id)
    return session.proposal_json()


@router.post("/override", response_model=StepResult, dependencies=[Operator])
async def override(body: Override, session: SessionDep) -> dict:
    """The operator's own action, executed now and logged as an override."""
    if isinstance(session, SegmentationSession):
        if body.viewpoint is not None:
            raise Refused(422, "segmentation overrides take `part` (and `direction`), not `viewpoint`")
        if body.part is None:
            raise Refused(422, "give `part`: the id of the part to push")
        direction = None if body.direction is None else list(body.direction)
        step = await audited(session, "override", session.override(body.part, direction),
                             detail={"part": body.part, "direction": direction})
    elif isinstance(session, RecognitionSession):
        if body.part is not None or body.direction is not None:
            raise Refused(422, "recognition overrides take `viewpoint` [elevation, azimuth], not `part`")
        if body.viewpoint is None:
            raise Refused(422, "give `viewpoint`: [elevation (polar, 0..180), azimuth] in degrees")
        step = await audited(session, "override", session.override(list(body.viewpoint)),
                             detail={"viewpoint": list(body.viewpoint)})
    else:
        raise Refused(409, f"{session.kind} sessions cannot be overridden")
    return {"session": session.state(), "step": step}


@router.post("/step", response_model=StepResult, dependencies=[Operator])
async def step(session: SessionDep) -> dict:
    """One cycle with the policy's own choice (auto or paused mode; 409 in manual)."""
    rec = await audited(session, "step", session.step_policy())
    return {"session": session.state(), "step": rec}


@router.post("/rescan", response_model=StepResult, dependencies=[Operator])
async def rescan(session: SessionDep) -> dict:
    """The scene was changed by hand: observe again, log no push (Sec. IV-C)."""
    if not isinstance(session, SegmentationSession):
        raise Refused(409, f"{session.kind} sessions cannot rescan")
    rec = await audited(session, "rescan", session.rescan())
    return {"session": session.state(), "step": rec}
