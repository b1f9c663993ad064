"""`nudge serve`: the REST API and dashboard (uvicorn) plus the 3-D view (viser)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from server.settings import Settings, settings_from_args


def serve(args: Any) -> int:
    """Run until interrupted. args: host, port, viser_port, db, robot, scene, seed (None =
    not given). Bad settings raise ValueError (exit status 2)."""
    import uvicorn

    from robots.episodes import SEGMENTATION_EPISODES, check_scene
    from server.app import create_app

    settings: Settings = settings_from_args(args)
    if settings.scene and settings.scene.lower().endswith(".json"):
        # a scene file: the robot process reads it, wherever it runs from
        settings = settings.model_copy(update={"scene": str(Path(settings.scene).resolve())})
    if settings.robot not in SEGMENTATION_EPISODES and settings.robot != "none" and ":" not in settings.robot:
        raise ValueError(
            f"unknown robot {settings.robot!r}: use 'sim', 'synthetic', 'none' or 'module:Factory'"
        )
    if settings.robot != "none":
        # an unknown --scene is refused now, not when the first session starts the robot
        check_scene(SEGMENTATION_EPISODES.get(settings.robot, settings.robot), settings.scene)
    settings, generated = settings.with_token()
    app = create_app(settings)
    host = settings.host
    shown = f"[{host}]" if ":" in host else host
    print(f"Nudge dashboard: http://{shown}:{settings.port}/", file=sys.stderr, flush=True)
    if settings.viewer:
        print(f"3-D view: http://{settings.viser_host}:{settings.viser_port}/", file=sys.stderr, flush=True)
    print(f"database: {settings.db_path()}", file=sys.stderr, flush=True)
    if generated:
        print(f"operator token: {settings.operator_token}", file=sys.stderr, flush=True)
    else:
        print("operator token: from NUDGE_OPERATOR_TOKEN", file=sys.stderr, flush=True)
    uvicorn.run(app, host=host, port=settings.port, log_level="warning", ws="websockets-sansio")
    return 0
