"""The application factory: settings in, a FastAPI app out; nothing is built at import time.

The lifespan handler opens the store, brings back the stored sessions, starts the 3-D view
(if enabled) and, on the way out, stops every session loop and the robot process.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from core.provenance import code_version
from server.db import Store
from server.robot_process import RobotError
from server.routers import actions, labels, live, replay, scenes, sessions, visual_prior
from server.sessions import Refused, SessionManager
from server.settings import Settings

log = logging.getLogger("nudge.app")
#: request bodies above this are refused (413) before they are parsed
MAX_BODY_BYTES = 32 * 1024 * 1024


class LoopLag:
    """How late the event loop wakes a task that sleeps `period_s`: the time it was busy
    with something else (a stall here delays every request and the live stream)."""

    def __init__(self, period_s: float = 0.01, keep: int = 3000) -> None:
        self.period_s = period_s
        self.samples: collections.deque[float] = collections.deque(maxlen=keep)

    async def run(self) -> None:
        while True:
            t0 = time.perf_counter()
            await asyncio.sleep(self.period_s)
            self.samples.append(max(0.0, time.perf_counter() - t0 - self.period_s))

    def summary(self) -> dict[str, float | int]:
        a = np.asarray(self.samples) * 1e3
        if a.size == 0:
            return {"samples": 0, "p50_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0}
        return {
            "samples": int(a.size),
            "p50_ms": round(float(np.percentile(a, 50)), 3),
            "p99_ms": round(float(np.percentile(a, 99)), 3),
            "max_ms": round(float(a.max()), 3),
        }


def create_app(settings: Settings) -> FastAPI:
    """The Nudge service for these settings (which must carry an operator token)."""
    if not settings.operator_token:
        raise ValueError("settings need an operator token (Settings.with_token())")

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = Store(settings.db_path())
        manager = SessionManager(settings, store)
        app.state.store = store
        app.state.manager = manager
        app.state.viewer = None
        if settings.viewer:
            from server.viewer import Viewer

            viewer = Viewer(settings.viser_host, settings.viser_port, manager, cycle_s=settings.viewer_cycle_s)
            viewer.start()
            app.state.viewer = viewer
        await manager.restore()
        if settings.default_session and not manager.sessions and manager.robot.factory("segmentation") is not None:
            await manager.create("segmentation", None, None, "manual")
        app.state.lag = LoopLag()
        probe = asyncio.create_task(app.state.lag.run())
        try:
            yield
        finally:
            probe.cancel()
            await manager.close()
            if app.state.viewer is not None:
                app.state.viewer.stop()
            store.close()

    app = FastAPI(
        title="Nudge",
        version=code_version(),
        description="Interactive perception: push to segment, turn to recognise.",
        lifespan=lifespan,
    )
    app.state.settings = settings

    @app.exception_handler(Refused)
    async def refused(_: Request, exc: Refused) -> JSONResponse:
        return JSONResponse({"detail": exc.message}, status_code=exc.status)

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes the input, and an input holding NaN cannot be written
        # as JSON (a 500): answer with the location and message only.
        errors = [
            {"loc": [str(p) for p in e.get("loc", ())], "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        where = ".".join(first["loc"][1:]) or "body"
        return JSONResponse({"detail": f"{where}: {first['msg']}", "errors": errors}, status_code=422)

    @app.exception_handler(RobotError)
    async def robot_error(_: Request, exc: RobotError) -> JSONResponse:
        return JSONResponse({"detail": f"robot: {exc}"}, status_code=503)

    @app.middleware("http")
    async def bound_body(request: Request, call_next):  # type: ignore[no-untyped-def]
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > MAX_BODY_BYTES):
            return JSONResponse({"detail": "request body too large"}, status_code=413)
        return await call_next(request)

    for r in (sessions.router, actions.router, labels.router, replay.router, scenes.router,
              scenes.sets_router, live.router, visual_prior.router):
        app.include_router(r)
    app.mount("/static", StaticFiles(directory=str(live.WEB_DIR)), name="static")
    return app
