"""Who acts: named operators, and the audit trail of every act on a session.

The operator of a request is set by the token check (`server.deps.require_operator`) in
`ACTOR`, a context variable, so the sessions record who acted without every method taking a
name. A session's own loop (auto mode) acts as "auto". Tokens of named operators are kept
as SHA-256 hashes (they are random 24-byte strings, so a plain hash is enough: there is
nothing to guess from it); the admin token is `NUDGE_OPERATOR_TOKEN`.
"""

from __future__ import annotations

import asyncio
import hashlib
import secrets
import time
from collections.abc import Awaitable
from contextvars import ContextVar
from typing import TYPE_CHECKING, Any, TypeVar

from server.sessions.errors import Refused

if TYPE_CHECKING:
    from server.sessions.base import Session

#: the operator the current request acts for ("auto": a session's own loop; "anonymous": a
#: stop without a token)
ACTOR: ContextVar[str] = ContextVar("nudge_actor", default="auto")
ADMIN = "admin"

T = TypeVar("T")


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def new_token() -> str:
    return secrets.token_urlsafe(24)


def entry(act: str, proposal_id: str | None = None, detail: Any = None) -> dict[str, Any]:
    return {"at": time.time(), "operator": ACTOR.get(), "act": act,
            "proposal_id": proposal_id, "detail": detail}


async def record(session: Session, act: str, proposal_id: str | None = None,
                 detail: Any = None) -> dict[str, Any]:
    """Store one act of the trail and tell the session's pages."""
    e = entry(act, proposal_id, detail)
    await asyncio.to_thread(session.manager.store.add_audit, session.id, e)
    session.publish({"type": "audit", "entry": e})
    return e


async def audited(session: Session, act: str, work: Awaitable[T], *,
                  proposal_id: str | None = None, detail: Any = None) -> T:
    """Await `work` (an act on `session`) and record it; a refused act is recorded too, with
    its status and reason (then re-raised), so the trail shows a second approval that lost."""
    try:
        out = await work
    except Refused as exc:
        await record(session, act, proposal_id,
                     {**(detail or {}), "refused": exc.status, "reason": exc.message})
        raise
    await record(session, act, proposal_id, detail)
    return out
