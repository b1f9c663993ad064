"""FastAPI dependencies: the session manager, the session of a path, the operator token."""

from __future__ import annotations

import secrets
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.sessions import Session, SessionManager
from server.sessions.audit import ACTOR, ADMIN, token_hash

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


def operator_of(app: Any, token: str) -> str | None:
    """The operator a token belongs to: "admin" for NUDGE_OPERATOR_TOKEN (constant-time
    comparison), a named operator's name (`nudge operators add`), or None."""
    expected = app.state.settings.operator_token
    if secrets.compare_digest(token.encode(), expected.encode()):
        return ADMIN
    return app.state.manager.store.operator_of(token_hash(token))


async def require_operator(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> str:
    """The operator's name; 401 without a bearer token, 403 with a wrong or revoked one. The
    name is also set in `ACTOR` for the acts of this request (the audit trail)."""
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise HTTPException(
            401, "this act needs the operator token: Authorization: Bearer <token>",
            headers={"WWW-Authenticate": "Bearer"},
        )
    name = operator_of(request.app, credentials.credentials)
    if name is None:
        raise HTTPException(403, "wrong operator token")
    ACTOR.set(name)
    return name


async def optional_operator(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> str:
    """Who asks, for acts anyone may do (stop): the operator of a valid token, else
    "anonymous"."""
    name = None
    if credentials is not None and credentials.scheme.lower() == "bearer":
        name = operator_of(request.app, credentials.credentials)
    ACTOR.set(name or "anonymous")
    return name or "anonymous"


Operator = Depends(require_operator)
OperatorName = Annotated[str, Depends(require_operator)]
Anyone = Annotated[str, Depends(optional_operator)]
