"""/api/sessions: create, list, read, delete; the mode; the latched stop."""

from __future__ import annotations

from fastapi import APIRouter, Response

from server.deps import Anyone, ManagerDep, Operator, SessionDep
from server.schemas import ModeChange, PartsOut, SessionCreate, SessionOut
from server.sessions import Refused, SegmentationSession
from server.sessions.audit import audited, record

router = APIRouter(prefix="/api/sessions", tags=["sessions"])


@router.post("", status_code=201, response_model=SessionOut, dependencies=[Operator])
async def create_session(body: SessionCreate, manager: ManagerDep) -> dict:
    """A new session: its scene is checked (422 for an unknown one), then the robot starts in
    the background (`status` "starting" until its first look); 429 past the live limit."""
    if body.objects is not None and (body.kind != "recognition" or body.scene is not None):
        raise Refused(422, "`objects` names a recognition session's object set; give it "
                           "instead of `scene`, with kind recognition")
    s = await manager.create(body.kind, body.objects or body.scene, body.seed, body.mode)
    await record(s, "create", detail={"kind": body.kind, "scene": s.scene, "seed": s.seed})
    return s.state()


@router.get("", response_model=list[SessionOut])
async def list_sessions(manager: ManagerDep) -> list[dict]:
    return [s.state() for s in manager.sessions.values()]


@router.get("/{session_id}", response_model=SessionOut)
async def get_session(session: SessionDep) -> dict:
    return session.state()


@router.delete("/{session_id}", status_code=204, dependencies=[Operator])
async def delete_session(session: SessionDep, manager: ManagerDep) -> Response:
    await manager.delete(session.id)
    return Response(status_code=204)


@router.post("/{session_id}/start", response_model=SessionOut, dependencies=[Operator])
async def start(session: SessionDep) -> dict:
    """Start the robot for this session (again, e.g. after a failed start or a restart of the
    server) and answer once it has looked: the parts and planned pushes, or the planner's
    viewpoints, are then current."""
    await audited(session, "start", session.start_robot())
    return session.state()


@router.put("/{session_id}/mode", response_model=SessionOut, dependencies=[Operator])
async def set_mode(body: ModeChange, session: SessionDep) -> dict:
    """manual (each proposal waits), auto (acts while an operator page is connected), paused."""
    await audited(session, "mode", session.set_mode(body.mode), detail={"mode": body.mode})
    return session.state()


@router.post("/{session_id}/stop", response_model=SessionOut)
async def stop(session: SessionDep, who: Anyone) -> dict:
    """Latch the stop (anyone may; the trail names the operator when a token is given): the
    push under way halts; nothing moves until reset."""
    await audited(session, "stop", session.stop(f"stopped by {who}"))
    return session.state()


@router.post("/{session_id}/stop/reset", response_model=SessionOut, dependencies=[Operator])
async def reset_stop(session: SessionDep) -> dict:
    await audited(session, "reset-stop", session.reset_stop())
    return session.state()


@router.get("/{session_id}/parts", response_model=PartsOut)
async def parts(session: SessionDep) -> dict:
    """The parts known so far, with label, consensus object and uncertainty."""
    ps = session.parts() if isinstance(session, SegmentationSession) else []
    return {"parts": ps, "unlabelled": sum(1 for p in ps if p["label"] is None)}


@router.get("/{session_id}/steps", response_model=list[dict])
async def steps(session: SessionDep) -> list[dict]:
    """The step log: every action and rescan, oldest first."""
    return session.steps
