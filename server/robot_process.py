"""The process boundary around an episode (the robot and its perception).

pybullet holds the GIL while it renders, so an episode in a thread of the server would stall
the event loop; it runs in its own process instead (multiprocessing, spawn context: no forked
copy of uvicorn's or viser's threads). The protocol is small and plain:

    parent -> child   ("open", req_id, factory, kwargs)   make the episode: factory(**kwargs)
                      ("call", req_id, method, args, kwargs)
                      ("close", req_id)
    child -> parent   (req_id, True, result) | (req_id, False, "ExcType: message")

Every argument and result must pickle. The latched stop does not go through the pipe (the
child is busy with the very push it must halt): it is a shared `multiprocessing.Event` that a
watcher thread in the child turns into `episode.stop()`; the episode's motion loop checks its
own latch between simulation steps, and the GIL is released between pybullet calls so the
watcher gets to run.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import itertools
import multiprocessing as mp
import os
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any


class RobotError(RuntimeError):
    """The episode raised, the process died, or an act timed out."""


class RobotRefused(RobotError):
    """The episode refused the request (ValueError in the child: bad part, outside workspace)."""


def resolve_factory(spec: str) -> Callable[..., Any]:
    """'module:attr' -> the callable (run in the child; also used to check a spec early)."""
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ValueError(f"robot factory must be 'module:callable', got {spec!r}")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"{spec} is not callable")
    return obj


def call_factory(factory: Callable[..., Any], kwargs: dict[str, Any]) -> Any:
    """factory(**kwargs), leaving out the optional keywords (those after scene and seed, e.g.
    recording_dir) that the factory does not take, so a driver need not know every one."""
    import inspect

    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return factory(**kwargs)
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return factory(**kwargs)
    return factory(**{k: v for k, v in kwargs.items() if k in params or k in ("scene", "seed")})


def _stop_watcher(stop: Any, holder: dict[str, Any]) -> None:
    """Child thread: turn the shared stop event into episode.stop(), once per latch."""
    while True:
        stop.wait()
        episode = holder.get("episode")
        if episode is not None and hasattr(episode, "stop"):
            try:
                episode.stop()
            except Exception:  # the latch is also checked by the parent; never kill the child
                traceback.print_exc()
        while stop.is_set():
            time.sleep(0.02)


#: the robot process yields the CPU to the server process (rendering and perception are
#: heavy; the operator's page must stay responsive meanwhile)
ROBOT_NICE = 5


def _child_main(conn: Any, stop: Any) -> None:
    with contextlib.suppress(OSError, AttributeError):
        os.nice(ROBOT_NICE)
    holder: dict[str, Any] = {"episode": None}
    threading.Thread(target=_stop_watcher, args=(stop, holder), daemon=True).start()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break
        op, req_id = msg[0], msg[1]
        try:
            if op == "open":
                old = holder["episode"]
                if old is not None and hasattr(old, "close"):
                    old.close()
                holder["episode"] = None
                episode = call_factory(resolve_factory(msg[2]), msg[3])
                holder["episode"] = episode
                if stop.is_set() and hasattr(episode, "stop"):
                    episode.stop()
                result: Any = None
            elif op == "call":
                episode = holder["episode"]
                if episode is None:
                    raise RuntimeError("no episode open")
                result = getattr(episode, msg[2])(*msg[3], **msg[4])
            elif op == "close":
                episode = holder["episode"]
                if episode is not None and hasattr(episode, "close"):
                    episode.close()
                conn.send((req_id, True, None))
                break
            else:
                raise RuntimeError(f"unknown op {op!r}")
            conn.send((req_id, True, result))
        except Exception as exc:
            kind = "refused" if isinstance(exc, ValueError) else "error"
            conn.send((req_id, False, (kind, f"{type(exc).__name__}: {exc}")))
    conn.close()


class RobotProcess:
    """An episode in a child process, driven from asyncio.

    `await call(method, *args)` runs `episode.method(*args)` in the child; calls are answered
    in order. A reader thread turns replies into results of asyncio futures with
    `loop.call_soon_threadsafe`, so the event loop never blocks on the pipe.
    """

    def __init__(self) -> None:
        self._ctx = mp.get_context("spawn")
        self._stop = self._ctx.Event()
        self._proc: Any = None
        self._conn: Any = None
        self._pending: dict[int, asyncio.Future[Any]] = {}
        self._ids = itertools.count()
        self._send_lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reader: threading.Thread | None = None

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def _start(self) -> None:
        self._loop = asyncio.get_running_loop()
        parent, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(
            target=_child_main, args=(child, self._stop), daemon=True, name="nudge-robot"
        )
        self._proc.start()
        child.close()
        self._conn = parent
        self._reader = threading.Thread(target=self._read, args=(parent,), daemon=True)
        self._reader.start()

    def _read(self, conn: Any) -> None:
        while True:
            try:
                req_id, ok, payload = conn.recv()
            except (EOFError, OSError):
                break
            self._resolve(req_id, ok, payload)
        self._fail_all("the robot process ended")

    def _resolve(self, req_id: int, ok: bool, payload: Any) -> None:
        assert self._loop is not None

        def settle() -> None:
            fut = self._pending.pop(req_id, None)
            if fut is None or fut.done():
                return
            if ok:
                fut.set_result(payload)
            else:
                kind, message = payload
                fut.set_exception((RobotRefused if kind == "refused" else RobotError)(message))

        try:
            self._loop.call_soon_threadsafe(settle)
        except RuntimeError:  # loop closed during shutdown
            pass

    def _fail_all(self, why: str) -> None:
        loop = self._loop
        if loop is None:
            return

        def fail() -> None:
            for fut in self._pending.values():
                if not fut.done():
                    fut.set_exception(RobotError(why))
            self._pending.clear()

        try:
            loop.call_soon_threadsafe(fail)
        except RuntimeError:
            pass

    async def _request(self, msg: tuple[Any, ...], timeout: float | None) -> Any:
        if not self.alive:
            self._start()
        assert self._loop is not None
        req_id = next(self._ids)
        fut: asyncio.Future[Any] = self._loop.create_future()
        self._pending[req_id] = fut
        with self._send_lock:
            self._conn.send((msg[0], req_id, *msg[1:]))
        try:
            return await asyncio.wait_for(asyncio.shield(fut), timeout)
        except TimeoutError:
            # The act overran: latch the stop so the motion halts, and report it.
            self._stop.set()
            raise RobotError(f"the robot did not answer within {timeout:g} s; stop latched") from None

    async def open(self, factory: str, kwargs: dict[str, Any], timeout: float = 300.0) -> None:
        """Make the episode in the child (replacing any open one)."""
        await self._request(("open", factory, kwargs), timeout)

    async def call(self, method: str, *args: Any, timeout: float | None = 300.0, **kwargs: Any) -> Any:
        """episode.method(*args, **kwargs) in the child; RobotRefused for its ValueErrors."""
        return await self._request(("call", method, args, kwargs), timeout)

    def stop(self) -> None:
        """Latch the stop now (thread-safe, no round trip): the push under way halts."""
        self._stop.set()

    def clear_stop(self) -> None:
        self._stop.clear()

    @property
    def stop_latched(self) -> bool:
        return self._stop.is_set()

    async def close(self, timeout: float = 10.0) -> None:
        if self._proc is None:
            return
        if self.alive:
            try:
                await self._request(("close",), timeout)
            except RobotError:
                pass
        await asyncio.to_thread(self._proc.join, timeout)
        if self._proc.is_alive():
            self._proc.kill()
            await asyncio.to_thread(self._proc.join, 5)
        self._proc = None
