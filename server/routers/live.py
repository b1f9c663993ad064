"""Live updates (WebSocket), the page's configuration, the 3-D view's focus, the page."""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse

from core.provenance import code_version
from server.deps import ManagerDep, operator_of
from server.schemas import ConfigOut, HealthOut, SessionOut, ViewFocus
from server.sessions import Refused, SegmentationSession

router = APIRouter(tags=["live"])
WEB_DIR = Path(__file__).resolve().parent.parent.parent / "web"


@router.get("/", include_in_schema=False)
async def page() -> FileResponse:
    return FileResponse(WEB_DIR / "index.html", media_type="text/html")


@router.get("/api/config", response_model=ConfigOut)
async def config(request: Request, manager: ManagerDep) -> dict:
    """What the page needs to know: the 3-D view's address, the kinds of session on offer."""
    settings = request.app.state.settings
    viewer = request.app.state.viewer
    url = None
    if viewer is not None:
        host = settings.viser_host if settings.viser_host not in ("0.0.0.0", "::") else "127.0.0.1"
        url = f"http://{host}:{viewer.port}/"
    return {
        "version": code_version(),
        "viser_url": url,
        "robot": settings.robot,
        "kinds": manager.kinds(),
        "max_live_sessions": settings.max_live_sessions,
    }


@router.get("/api/health", response_model=HealthOut)
async def health(request: Request, manager: ManagerDep) -> dict:
    """Liveness and the event loop's lag over the last ~30 s (how late a 10 ms timer fired)."""
    return {
        "ok": True,
        "sessions": len(manager.sessions),
        "loop_lag": request.app.state.lag.summary(),
    }


@router.put("/api/viewer", response_model=SessionOut)
async def focus_viewer(body: ViewFocus, request: Request, manager: ManagerDep) -> dict:
    """Show this session in the 3-D view (watching changes no data: no token needed)."""
    s = manager.get(body.session_id)
    viewer = request.app.state.viewer
    if viewer is None:
        raise Refused(409, "the 3-D view is off on this server")
    if body.colouring is not None:
        viewer.set_colouring(body.colouring)
    if body.at is None:
        viewer.focus(s)
    elif isinstance(s, SegmentationSession):
        k = s.check_step(body.at)
        if s.log is None:
            raise Refused(409, "nothing observed yet: there is no step to show")
        viewer.focus(s, at=k, view=await s.view_at(k), belief=await s.belief_at(k))
    else:
        viewer.focus(s, at=s.check_step(body.at))
    return s.state()


def snapshot(session: Any) -> list[dict[str, Any]]:
    return [
        {"type": "session", "session": session.state()},
        {"type": "steps", "steps": session.steps[-500:]},
        {"type": "labels", **session.ground_truth_json()},
        {"type": "belief", **session.belief_json()},
        {"type": "proposal", "proposal": session.proposal_json()},
    ]


@router.websocket("/api/sessions/{session_id}/events")
async def events(websocket: WebSocket, session_id: str, token: str | None = None) -> None:
    """The session's updates as JSON messages {"type": ...}. Anyone may watch; a page that
    gives the operator token (`?token=`: browsers cannot set headers on a WebSocket) counts
    as an operator page, and auto mode acts only while one is connected. A wrong token is
    refused (close code 4403)."""
    manager = websocket.app.state.manager
    session = manager.sessions.get(session_id)
    if session is None:
        await websocket.close(code=4404, reason=f"no session {session_id}")
        return
    operator = False
    if token:
        if operator_of(websocket.app, token) is None:
            await websocket.close(code=4403, reason="wrong operator token")
            return
        operator = True
    await websocket.accept()
    queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=256)
    session.subscribers.add(queue)
    if operator:
        session.page_connected()

    async def drain_incoming() -> None:
        # The page sends nothing we act on; reading is how a disconnect is noticed.
        while True:
            await websocket.receive_text()

    reader = asyncio.create_task(drain_incoming())
    try:
        for msg in snapshot(session):
            await websocket.send_json(msg)
        while not reader.done():
            getter = asyncio.create_task(queue.get())
            done, _ = await asyncio.wait({getter, reader}, return_when=asyncio.FIRST_COMPLETED)
            if getter in done:
                await websocket.send_json(getter.result())
            else:
                getter.cancel()
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        reader.cancel()
        with contextlib.suppress(BaseException):
            await reader
        session.subscribers.discard(queue)
        if operator:
            session.page_gone()
