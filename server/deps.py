"""FastAPI dependencies: the session manager, the session of a path, the operator token."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.sessions import Session, SessionManager

_bearer = HTTPBearer(auto_error=False, description="the operator token (NUDGE_OPERATOR_TOKEN)")


async def get_manager(request: Request) -> SessionManager:
    # async: FastAPI runs plain `def` dependencies in a thread pool, a hand-off per request
    return request.app.state.manager


ManagerDep = Annotated[SessionManager, Depends(get_manager)]


async def get_session(
    manager: ManagerDep,
    session_id: Annotated[str, Path(min_length=1, max_length=64, description="session id")],
) -> Session:
    s = manager.sessions.get(session_id)
    if s is None:
        raise HTTPException(404, f"no session {session_id}")
    return s


SessionDep = Annotated[Session, Depends(get_session)]


async def require_operator(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 without a bearer token, 403 with a wrong one (constant-time comparison)."""
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise HTTPException(
            401, "this act needs the operator token: Authorization: Bearer <token>",
            headers={"WWW-Authenticate": "Bearer"},
        )
    expected = request.app.state.settings.operator_token
    if not secrets.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise HTTPException(403, "wrong operator token")


Operator = Depends(require_operator)
