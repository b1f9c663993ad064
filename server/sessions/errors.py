"""The domain errors of sessions; the app's edge (`server.app`) maps them to HTTP answers."""

from __future__ import annotations

from server.robot_process import RobotError, RobotRefused


class Refused(Exception):
    """The request cannot be done in this state or with this input; nothing changed.

    status: the HTTP status the web edge answers with (404, 409, 422, 429, 503)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


__all__ = ["Refused", "RobotError", "RobotRefused"]
