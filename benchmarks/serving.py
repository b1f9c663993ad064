"""A real `nudge serve` in its own process, for the benchmarks that measure the service over
HTTP (`nudge bench server`, `nudge bench operator`). Nothing from `server` is imported: the
service runs as `python -c "from server.cli import main; ..." serve` in a new process group."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

TOKEN = "bench-operator-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def free_ports(n: int) -> list[int]:
    """n distinct free TCP ports on the loopback interface."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _tail(path: Path | None, lines: int = 5) -> str:
    if path is None:
        return ""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def start_server(db: Path, port: int, viser_port: int, *, robot: str, samples: int,
                 env: dict[str, str] | None = None, extra_args: list[str] | None = None,
                 log_path: Path | None = None, timeout: float = 120.0) -> subprocess.Popen:
    """Start `nudge serve` on 127.0.0.1:`port` with the bench token, no default session and
    `samples` posterior samples, and wait until /api/health answers (RuntimeError, with the
    end of `log_path`, if it exits or does not answer within `timeout` s)."""
    import httpx

    full_env = {**os.environ, "NUDGE_OPERATOR_TOKEN": TOKEN, "NUDGE_DEFAULT_SESSION": "false",
                "NUDGE_SAMPLES": str(samples), **(env or {})}
    out = open(log_path, "wb") if log_path is not None else subprocess.DEVNULL  # noqa: SIM115
    try:
        proc = subprocess.Popen(
            [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())",
             "serve", "--host", "127.0.0.1", "--port", str(port), "--viser-port", str(viser_port),
             "--db", str(db), "--robot", robot, *(extra_args or [])],
            env=full_env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    finally:
        if log_path is not None:
            out.close()  # type: ignore[union-attr]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"nudge serve exited during start (status {proc.returncode})"
                               + (f"; the end of {log_path}:\n{_tail(log_path)}" if log_path else ""))
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    stop_server(proc)
    raise RuntimeError(f"nudge serve did not answer /api/health within {timeout:.0f} s")


def stop_server(proc: subprocess.Popen) -> None:
    """SIGTERM the server's process group, then SIGKILL if it has not ended within 15 s."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(5)
