"""Settings of `nudge serve`: flags override environment (NUDGE_*), which overrides defaults.

The operator token comes from NUDGE_OPERATOR_TOKEN; when it is not set a random one is made
at start and printed, so that an act that moves the robot or changes data always needs a
secret that only the person who started the server has seen.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def default_data_dir() -> Path:
    """The user's data folder for Nudge: $XDG_DATA_HOME/nudge or ~/.local/share/nudge."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "nudge"


class Settings(BaseSettings):
    """Everything `nudge serve` needs; each field also reads NUDGE_<FIELD> from the environment."""

    model_config = SettingsConfigDict(env_prefix="NUDGE_", extra="forbid")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    viser_host: str = "127.0.0.1"
    viser_port: int = Field(8080, ge=0, le=65535)
    #: SQLite file; empty means `<data folder>/nudge.sqlite3`.
    db: Path | None = None
    #: "sim" (the pybullet robot), "none" (log-only sessions), or "module:Factory" returning
    #: an episode object (see server.robot_process).
    robot: str = "sim"
    #: the robot for recognition sessions (default: the same name as `robot`, i.e. the
    #: in-hand set-up of that robot; "none": no recognition sessions)
    recognition_robot: str | None = None
    scene: str | None = None
    seed: int = Field(0, ge=0)
    operator_token: str = ""
    max_live_sessions: int = Field(16, ge=1)
    #: posterior samples per sampler run (proposals, quality, the 3-D view).
    samples: int = Field(200, ge=10, le=100_000)
    #: candidate pushes ranked by mutual information (the best, then runners-up).
    alternatives: int = Field(5, ge=1, le=50)
    #: segmentation: the proposal says "done" once no push is expected to gain more than this
    #: (nats, judged by gain + 2 standard errors: `core.segmentation.policy.stop_decision`);
    #: auto mode pauses there. 0 says done only when nothing is left to gain.
    stop_below: float = Field(0.02, ge=0.0, le=100.0, allow_inf_nan=False)
    #: start the viser 3-D view (off in some tests).
    viewer: bool = True
    #: on a database with no sessions, open a segmentation session on the default scene at
    #: start, so the page shows the robot's scene at once (off in tests that count sessions)
    default_session: bool = True
    #: recognition stops proposing below this entropy of P(object), nats, or after this many
    #: rotations (the paper: 0.1 and 15)
    recognition_entropy_stop: float = Field(0.1, ge=0.0, allow_inf_nan=False)
    recognition_max_iterations: int = Field(15, ge=1, le=1000)
    #: where the sampler and mutual information run: a worker "process" (the GIL stays
    #: with the server) or a "thread" (nogil compiled loops; cheaper to start)
    compute: Literal["process", "thread"] = "process"
    #: seconds between the 3-D view's posterior samples when it cycles through them
    viewer_cycle_s: float = Field(0.8, ge=0.02, le=60.0, allow_inf_nan=False)
    #: seconds a robot act may take before it is aborted and the stop latched.
    act_timeout_s: float = Field(120.0, gt=0, allow_inf_nan=False)

    @field_validator("operator_token")
    @classmethod
    def _token_printable(cls, v: str) -> str:
        if v and (len(v) < 8 or not v.isprintable() or " " in v):
            raise ValueError("NUDGE_OPERATOR_TOKEN must be at least 8 printable characters, no spaces")
        return v

    def db_path(self) -> Path:
        """The SQLite file to use (the default one under the data folder if none was given)."""
        return self.db if self.db is not None else default_data_dir() / "nudge.sqlite3"

    def with_token(self) -> tuple[Settings, bool]:
        """These settings with a token; True if it was generated here (so it must be printed)."""
        if self.operator_token:
            return self, False
        return self.model_copy(update={"operator_token": secrets.token_urlsafe(18)}), True


def settings_from_args(args: Any) -> Settings:
    """Settings from the `nudge serve` namespace: flags that were given win over NUDGE_*."""
    overrides = {
        key: getattr(args, key)
        for key in ("host", "port", "viser_port", "db", "robot", "scene", "seed")
        if getattr(args, key, None) is not None
    }
    try:
        return Settings(**overrides)
    except Exception as exc:  # pydantic ValidationError: show the first problem on one line
        errors = getattr(exc, "errors", None)
        if callable(errors):
            first = errors()[0]
            where = ".".join(str(p) for p in first.get("loc", ())) or "settings"
            raise ValueError(f"bad setting {where}: {first.get('msg')}") from None
        raise ValueError(str(exc).splitlines()[0]) from None
