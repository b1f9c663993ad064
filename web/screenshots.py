"""Screenshots of the operator's workbench, for the README.

    .venv/bin/python -m web.screenshots --out docs/

Starts `nudge serve` on free ports with a temporary database, makes a segmentation session
(approves a few proposals, takes the simulator's labels and leaves a few parts unlabelled), and
a recognition session (a few rotations, labelled), and saves `dashboard.png` and
`recognition.png` of the page in headless Chromium. Needs /usr/bin/chromium and playwright.
"""

from __future__ import annotations

import argparse
import io
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

CHROMIUM = "/usr/bin/chromium"
VIEWPORT = {"width": 1600, "height": 1000}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Serve:
    """`nudge serve` in its own process group on free ports, with a database in `folder`."""

    def __init__(self, folder: Path, robot: str, samples: int) -> None:
        self.token = secrets.token_hex(16)
        port, vport = free_port(), free_port()
        self.base = f"http://127.0.0.1:{port}"
        env = {**os.environ, "NUDGE_DEFAULT_SESSION": "false", "NUDGE_OPERATOR_TOKEN": self.token,
               "NUDGE_SAMPLES": str(samples)}
        self.log = open(folder / "serve.log", "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())",
             "serve", "--port", str(port), "--viser-port", str(vport), "--db", str(folder / "nudge.db"),
             "--robot", robot],
            env=env, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True,
        )
        deadline = time.monotonic() + 120
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"nudge serve exited: see {folder / 'serve.log'}")
            try:
                if httpx.get(f"{self.base}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("nudge serve did not start within 120 s")
            time.sleep(0.3)

    def stop(self) -> None:
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self.log.close()

    def call(self, method: str, path: str, body: Any = None) -> Any:
        r = httpx.request(method, f"{self.base}{path}", json=body, timeout=300,
                          headers={"Authorization": f"Bearer {self.token}"})
        if r.status_code >= 400:
            raise RuntimeError(f"{method} {path}: {r.status_code} {r.text[:200]}")
        return r.json() if r.content else None

    def session(self, kind: str, seed: int, actions: int) -> str:
        """A new session with `actions` approved proposals."""
        sid = self.call("POST", "/api/sessions", {"kind": kind, "seed": seed})["id"]
        for _ in range(actions):
            deadline = time.monotonic() + 300
            while True:
                n = self.call("GET", f"/api/sessions/{sid}")["n_steps"]
                r = httpx.get(f"{self.base}/api/sessions/{sid}/proposal", timeout=300)
                if r.status_code == 200 and r.json()["status"] == "open" and r.json()["made_at_step"] == n:
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"no proposal for session {sid}: {r.text[:200]}")
                time.sleep(0.3)
            self.call("POST", f"/api/sessions/{sid}/proposal/approve", {"proposal_id": r.json()["proposal_id"]})
        return sid


def wait_for_view(page: Any, timeout_s: float = 90.0) -> None:
    """Until the embedded 3-D view shows a scene (not a blank canvas)."""
    import numpy as np
    from PIL import Image

    page.frame_locator("#view3d").locator("canvas").first.wait_for(timeout=timeout_s * 1000)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        shot = np.asarray(Image.open(io.BytesIO(page.locator("#view3d").screenshot())).convert("RGB"))
        if shot.std() > 10 and len(np.unique(shot.reshape(-1, 3)[::7], axis=0)) > 50:
            return
        time.sleep(0.5)
    raise RuntimeError("the 3-D view stayed blank")


def dismiss_viewer_notices(page: Any) -> None:
    """Close the 3-D view's own notifications (software rendering) so they hide nothing."""
    frame = next((f for f in page.frames if f != page.main_frame), None)
    if frame is None:
        return
    close = ("() => { const bs = [...document.querySelectorAll('.mantine-Notification-closeButton')];"
             " bs.forEach(b => b.click()); return bs.length; }")
    for _ in range(10):
        if frame.evaluate(close) == 0:
            return
        time.sleep(0.5)


def shoot(serve: Serve, sid: str, path: Path, ready: str, settle_s: float) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--enable-unsafe-swiftshader"])
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(f"{serve.base}/?token={serve.token}&session={sid}")
            page.wait_for_selector("#proposal-part", timeout=120_000)
            page.wait_for_selector(ready, timeout=60_000)
            wait_for_view(page)
            time.sleep(settle_s)
            dismiss_viewer_notices(page)
            time.sleep(1.0)
            page.screenshot(path=str(path))
        finally:
            browser.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m web.screenshots", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("docs"), help="folder for the PNG files (default docs/)")
    ap.add_argument("--robot", default="sim", help="the robot nudge serve drives (default: sim)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pushes", type=int, default=4)
    ap.add_argument("--rotations", type=int, default=3)
    ap.add_argument("--samples", type=int, default=100, help="posterior samples per sampler run")
    args = ap.parse_args(argv)
    if args.pushes < 0 or args.rotations < 0 or not Path(CHROMIUM).exists():
        print("error: --pushes and --rotations must be >= 0, and /usr/bin/chromium must exist", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="nudge-shots-") as tmp:
        try:
            serve = Serve(Path(tmp), args.robot, args.samples)
        except RuntimeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        try:
            sid = serve.session("segmentation", args.seed, args.pushes)
            serve.call("POST", f"/api/sessions/{sid}/ground-truth/from-scene")
            # leave a few parts for the operator: the map rings them in red
            parts = [p["id"] for p in serve.call("GET", f"/api/sessions/{sid}/parts")["parts"]]
            serve.call("PUT", f"/api/sessions/{sid}/ground-truth", {"labels": {str(p): None for p in parts[-3:]}})
            shoot(serve, sid, args.out / "dashboard.png", "#compare-plot:not([hidden])", 4.0)
            rid = serve.session("recognition", args.seed, args.rotations)
            serve.call("POST", f"/api/sessions/{rid}/ground-truth/from-scene")
            shoot(serve, rid, args.out / "recognition.png", "#prob-bars .bar-row.true", 4.0)
        except RuntimeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        finally:
            serve.stop()
    print(f"saved {args.out / 'dashboard.png'} and {args.out / 'recognition.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
