"""`nudge bench server`: is the service responsive while a session steps continuously?

A real `nudge serve` process (uvicorn, the robot process, viser) runs a session in auto mode
(one operator page connected over the events WebSocket, so auto acts), on a synthetic scene
of 20 parts x 1000 points = 20k points. Meanwhile
- `--readers` concurrent clients (20) read the session's state (`GET /api/sessions/{id}`),
  each `--rate` times a second (10: 200 reads/s in all, pages that refresh often); the
  latency of every request is kept (p50 / p99 / max, ms; target p99 <= 50 ms). `--rate 0`
  reads back to back: then latency is readers / throughput (Little's law), a throughput test;
- a client of the 3-D view (viser's WebSocket, decoded as viser's own page does) counts the
  updates of the 20k-point cloud it receives per second (target >= 10/s). The view re-colours
  the cloud on every belief, proposal and step, and between them cycles through posterior
  samples every `--cycle` seconds; each update carries the cloud's colours (20k x 3 bytes).
  An unchanged colouring is not re-sent and the samples agree once the posterior is sure, so
  the benchmark also switches the colouring (consensus <-> uncertainty) `--drive` times a
  second over REST (15): the figure is the rate of 20k-point updates the client received.

The readers run in `--reader-procs` processes of their own and speak HTTP/1.1 on kept-alive
connections with a minimal client: a general-purpose Python client (httpx) serving 20
connections costs so much CPU on a 2-core machine that it, not the server, made the tail
(p99 ~100-250 ms with httpx against ~10 ms with this client, same server, same load). Everything
still shares this machine's cores with the benchmark's own processes, as in real use; the
load average is recorded in the provenance.
Figures: p50_ms, p99_ms, max_ms, requests, requests_per_s, steps, steps_per_s,
stream_updates_per_s, stream_points, stream_mbytes_per_s. Plots: latency histogram and the
stream's update intervals. Raw: latencies and update times as JSON in --out.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import json
import multiprocessing as mp
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from benchmarks.serving import AUTH, TOKEN, free_ports, start_server, stop_server


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=20.0, help="measured time")
    parser.add_argument("--readers", type=int, default=20, help="concurrent state readers")
    parser.add_argument("--rate", type=float, default=10.0,
                        help="reads per second per reader (0: back to back, a throughput test)")
    parser.add_argument("--reader-procs", type=int, default=2, help="processes the readers run in")
    parser.add_argument("--samples", type=int, default=200, help="posterior samples per belief")
    parser.add_argument("--cycle", type=float, default=0.05, help="3-D view sample cycling, s")
    parser.add_argument("--drive", type=float, default=15.0,
                        help="changes of the view's colouring per second requested over REST (0: none)")
    parser.add_argument("--robot", default="robots.episodes.synthetic:dense_episode")
    parser.add_argument("--mode", choices=["auto", "paused"], default="auto",
                        help="paused: the same readers with the session idle (a baseline)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/server"))


def _decode_viser(frame: bytes) -> tuple[list[dict[str, Any]], list[int]]:
    """The messages of one viser WebSocket frame and the byte lengths of its binary buffers
    (viser's wire format: two little-endian uint64 sizes, zstd-compressed msgpack, then the
    raw buffers that messages refer to as {"__binary_index": i})."""
    import msgspec
    import zstandard

    size = int.from_bytes(frame[0:8], "little")
    csize = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + csize], max_output_size=size)
    body = msgspec.msgpack.decode(inner)
    return list(body["messages"]), list(body.get("binaryBufferLengths", ()))


def _cloud_points(m: dict[str, Any], lengths: list[int]) -> int:
    """Points whose positions or colours a point-cloud message carries (0: neither)."""
    props = m.get("props") if m.get("type") == "PointCloudMessage" else m.get("updates")
    for key, bytes_per_point in (("colors", 3), ("points", 6)):  # uint8 RGB; float16 xyz
        ref = (props or {}).get(key)
        if isinstance(ref, dict) and "__binary_index" in ref and ref["__binary_index"] < len(lengths):
            return lengths[ref["__binary_index"]] // bytes_per_point
    return 0


async def _measure(base: str, viser_port: int, sid: str, args: argparse.Namespace) -> dict[str, Any]:
    import httpx
    import viser
    import websockets

    ws_base = base.replace("http://", "ws://")
    stop = asyncio.Event()
    steps: list[float] = []
    updates: list[float] = []
    points = {"n": 0}

    async def operator_page() -> None:
        async with websockets.connect(f"{ws_base}/api/sessions/{sid}/events?token={TOKEN}", max_size=None) as ws:
            while not stop.is_set():
                try:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                except TimeoutError:
                    continue
                if msg.get("type") == "step":
                    steps.append(time.perf_counter())

    async def view_client() -> None:
        async with websockets.connect(
            f"ws://127.0.0.1:{viser_port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        ) as ws:
            while not stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if not isinstance(frame, bytes):
                    continue
                messages, lengths = _decode_viser(frame)
                for m in messages:
                    if m.get("name") != "/parts/cloud":
                        continue
                    n = _cloud_points(m, lengths)
                    if n:
                        points["n"] = n
                        updates.append(time.perf_counter())

    async def driver() -> None:
        """Change what the view shows `--drive` times a second (consensus <-> uncertainty
        colouring, over REST): the stream must deliver changes at that rate, whatever the
        sampler's samples do (a colouring that does not change is not re-sent)."""
        if args.drive <= 0:
            return
        modes = ("consensus", "uncertainty")
        async with httpx.AsyncClient(base_url=base, timeout=30) as c:
            k = 0
            next_t = time.perf_counter()
            while not stop.is_set():
                await c.put("/api/viewer", json={"session_id": sid, "colouring": modes[k % 2]})
                k += 1
                next_t += 1.0 / args.drive
                await asyncio.sleep(max(0.0, next_t - time.perf_counter()))

    page = asyncio.create_task(operator_page())
    view = asyncio.create_task(view_client())
    drive = asyncio.create_task(driver())
    # the session starts stepping once the page is connected; wait for the first step
    t_wait = time.perf_counter() + 120
    while args.mode == "auto" and not steps and time.perf_counter() < t_wait:
        await asyncio.sleep(0.1)
    if args.mode == "auto" and not steps:
        raise RuntimeError("the session did not start stepping within 120 s")
    n_steps0, n_updates0 = len(steps), len(updates)
    # the readers run in their own processes (a Python client serving 20 connections would
    # itself be the bottleneck), all starting at one wall-clock time
    procs = max(1, min(args.reader_procs, args.readers))
    share = [args.readers // procs + (i < args.readers % procs) for i in range(procs)]
    start_at = time.time() + 3.0
    loop = asyncio.get_running_loop()
    with concurrent.futures.ProcessPoolExecutor(procs, mp_context=mp.get_context("spawn")) as pool:
        jobs = [
            loop.run_in_executor(pool, _reader_process, base, sid, n, args.rate, start_at, args.seconds)
            for n in share
        ]
        await asyncio.sleep(max(0.0, start_at - time.time()))
        t0 = time.perf_counter()
        with tqdm(total=int(args.seconds), desc="measuring", unit="s", file=sys.stderr) as bar:
            for _ in range(int(args.seconds)):
                await asyncio.sleep(1.0)
                bar.update(1)
                bar.set_postfix(steps=len(steps) - n_steps0)
        t1 = time.perf_counter()
        latencies = [x for job in await asyncio.gather(*jobs) for x in job]
    async with httpx.AsyncClient(base_url=base, timeout=30) as c:
        lag = (await c.get("/api/health")).json()["loop_lag"]
    stop.set()
    await asyncio.gather(page, view, drive)
    window = [u for u in updates if t0 <= u <= t1]
    return {
        "latencies_s": latencies,
        "loop_lag": lag,
        "elapsed_s": t1 - t0,
        "steps": len([s for s in steps if t0 <= s <= t1]),
        "updates_t": [u - t0 for u in window],
        "points": points["n"],
        "warmup_steps": n_steps0,
        "warmup_updates": n_updates0,
    }


async def _http_get(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, request: bytes) -> tuple[int, bytes]:
    """One GET on a kept-alive HTTP/1.1 connection: (status, body). A minimal client, so that
    the measuring side costs little CPU next to the server it measures."""
    writer.write(request)
    await writer.drain()
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    length = next(int(h.split(":", 1)[1]) for h in lines[1:] if h.lower().startswith("content-length:"))
    return status, await reader.readexactly(length)


def _reader_process(base: str, sid: str, n: int, rate: float, start_at: float, seconds: float) -> list[float]:
    """n readers of the session's state in this process, each on its own connection, `rate`
    reads/s each (0: back to back) from wall-clock `start_at` for `seconds`; returns every
    latency (request written to response read) in seconds."""
    host, port = base.removeprefix("http://").split(":")
    request = f"GET /api/sessions/{sid} HTTP/1.1\r\nHost: {host}\r\nAccept: application/json\r\n\r\n".encode()

    async def main() -> list[float]:
        out: list[float] = []
        await asyncio.sleep(max(0.0, start_at - time.time()))
        end = time.perf_counter() + seconds
        period = 1.0 / rate if rate > 0 else 0.0
        rng = np.random.default_rng()

        async def one_reader() -> None:
            r, w = await asyncio.open_connection(host, int(port))
            try:
                # readers start spread over one period, as pages opened at different times
                next_t = time.perf_counter() + period * rng.random()
                while time.perf_counter() < end:
                    if period:
                        await asyncio.sleep(max(0.0, next_t - time.perf_counter()))
                        next_t += period
                    t0 = time.perf_counter()
                    status, body = await _http_get(r, w, request)
                    out.append(time.perf_counter() - t0)
                    if status != 200:
                        raise RuntimeError(f"state read failed: {status} {body[:200]!r}")
            finally:
                w.close()

        await asyncio.gather(*(one_reader() for _ in range(n)))
        return out

    return asyncio.run(main())




def _plots(out: Path, lat_ms: np.ndarray, upd_t: np.ndarray) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    ax.hist(lat_ms, bins=60, color="#1f77b4")
    for q, style in ((50, "--"), (99, ":")):
        ax.axvline(np.percentile(lat_ms, q), color="k", linestyle=style, label=f"p{q}")
    ax.axvline(50, color="#d62728", label="target p99")
    ax.set_xlabel("GET /api/sessions/{id} latency, ms")
    ax.set_ylabel("requests")
    ax.set_title("state reads while the session steps")
    ax.legend()
    fig.tight_layout()
    p = out / "latency.png"
    fig.savefig(p)
    plt.close(fig)
    paths.append(str(p))
    if len(upd_t) > 1:
        fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
        ax.plot(upd_t[1:], np.diff(upd_t) * 1e3, ".", ms=3)
        ax.axhline(100, color="#d62728", label="10 updates/s")
        ax.set_xlabel("time, s")
        ax.set_ylabel("interval between 20k-point updates, ms")
        ax.set_title("3-D stream as received by a client")
        ax.legend()
        fig.tight_layout()
        p = out / "stream.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(str(p))
    return paths


def run(args: argparse.Namespace) -> dict[str, Any]:
    import httpx

    from core.provenance import code_version

    if args.seconds < 1 or args.readers < 1:
        raise ValueError("--seconds and --readers must be at least 1")
    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    port, viser_port = free_ports(2)
    with tempfile.TemporaryDirectory(prefix="nudge-bench-") as tmp:
        print("starting nudge serve", file=sys.stderr)
        proc = start_server(Path(tmp) / "bench.sqlite3", port, viser_port, robot=args.robot,
                            samples=args.samples, env={"NUDGE_VIEWER_CYCLE_S": str(args.cycle)},
                            extra_args=["--seed", str(args.seed)], timeout=60.0)
        base = f"http://127.0.0.1:{port}"
        try:
            with httpx.Client(base_url=base, timeout=120) as c:
                sid = c.post("/api/sessions", json={"seed": args.seed}, headers=AUTH).json()["id"]
                c.put("/api/viewer", json={"session_id": sid, "colouring": "samples"})  # 409: no view
                c.get(f"/api/sessions/{sid}/proposal").raise_for_status()  # waits for the start
                c.put(f"/api/sessions/{sid}/mode", json={"mode": args.mode}, headers=AUTH).raise_for_status()
            raw = asyncio.run(_measure(base, viser_port, sid, args))
        finally:
            stop_server(proc)
    lat_ms = np.asarray(raw["latencies_s"]) * 1e3
    upd_t = np.asarray(raw["updates_t"])
    el = raw["elapsed_s"]
    figures = {
        "p50_ms": round(float(np.percentile(lat_ms, 50)), 2),
        "p99_ms": round(float(np.percentile(lat_ms, 99)), 2),
        "max_ms": round(float(lat_ms.max()), 2),
        "requests": int(len(lat_ms)),
        "requests_per_s": round(len(lat_ms) / el, 1),
        "steps": raw["steps"],
        "steps_per_s": round(raw["steps"] / el, 2),
        "stream_updates_per_s": round(len(upd_t) / el, 2),
        "stream_points": raw["points"],
        "stream_mbytes_per_s": round(len(upd_t) * raw["points"] * 3 / el / 1e6, 2),
        "loop_lag_p50_ms": raw["loop_lag"]["p50_ms"],
        "loop_lag_p99_ms": raw["loop_lag"]["p99_ms"],
        "loop_lag_max_ms": raw["loop_lag"]["max_ms"],
        "p99_target_met": bool(np.percentile(lat_ms, 99) <= 50.0),
        "stream_target_met": bool(len(upd_t) / el >= 10.0),
    }
    (out / "raw.json").write_text(json.dumps({"latencies_ms": lat_ms.round(3).tolist(), "updates_t": upd_t.round(4).tolist(), **{k: v for k, v in raw.items() if k not in ("latencies_s", "updates_t")}}))
    plots = _plots(out, lat_ms, upd_t)
    config = {"seconds": args.seconds, "readers": args.readers, "rate_per_reader": args.rate,
              "reader_procs": args.reader_procs, "samples": args.samples,
              "cycle_s": args.cycle, "drive_per_s": args.drive, "mode": args.mode, "robot": args.robot, "seed": args.seed}
    return {
        "experiment": "server",
        "config": config,
        "curves": {},
        "figures": figures,
        "plots": plots,
        "seconds": round(time.perf_counter() - t_start, 1),
        "provenance": {
            "code_version": code_version(),
            "seed": args.seed,
            "settings": config,
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            # the machine is shared: its load says how far the latencies are this code's
            "load_average_1min_after": round(os.getloadavg()[0], 2),
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
    }
