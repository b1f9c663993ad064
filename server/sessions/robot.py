"""The robot lease: one robot for all sessions. One session holds it at a time (its scene is
the one the robot process has open); the others wait on the lock."""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, Any

from robots.episodes import RECOGNITION_EPISODES, SEGMENTATION_EPISODES
from server.robot_process import RobotProcess
from server.sessions.errors import Refused
from server.settings import Settings

if TYPE_CHECKING:
    from server.sessions.base import Session


def _factory(spec: str | None, names: dict[str, str]) -> str | None:
    if spec is None or spec == "none":
        return None
    if spec in names:
        return names[spec]
    return spec if ":" in spec else None


class RobotLease:
    """The robot process, its lock, and which session's scene it holds now.

    `attach(session)` (caller holds `lock`) makes the robot hold that session's scene: it
    opens the session's episode, resets it and restores the session's stored scene, or, on
    the session's first look, hands the reset's result to the session."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.factories: dict[str, str | None] = {
            "segmentation": _factory(settings.robot, SEGMENTATION_EPISODES),
            "recognition": _factory(settings.recognition_robot or settings.robot,
                                    RECOGNITION_EPISODES),
        }
        self.process = RobotProcess()
        self.lock = asyncio.Lock()
        self.holder: str | None = None
        self.acting_for: str | None = None

    def factory(self, kind: str) -> str | None:
        return self.factories.get(kind)

    async def attach(self, session: Session) -> None:
        factory = self.factory(session.kind)
        if factory is None:
            raise Refused(409, f"this server has no robot for {session.kind} sessions")
        if self.holder == session.id and self.process.alive:
            return
        self.holder = None
        self.process.clear_stop()
        await self.process.open(factory, session.episode_kwargs(), timeout=300)
        first: Any = await self.process.call("reset", timeout=300)
        if session.episode_state is not None:
            await self.process.call("restore_scene", session.episode_state, timeout=300)
        else:
            session.first_look(first)
        self.holder = session.id

    def release(self, session_id: str) -> None:
        """Forget that `session_id` holds the robot: its next act reopens the episode and
        restores the stored scene (after a failure the episode may be broken)."""
        if self.holder == session_id:
            self.holder = None

    async def close(self) -> None:
        await self.process.close()
