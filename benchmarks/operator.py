"""`nudge bench operator`: the dashboard's loop driven over HTTP exactly as an operator would.

A real `nudge serve` process on the simulated pybullet robot (`--robot sim`) is started; for
each of `--scenes` scenes ("cluster4", session seed = seed*1000 + s, the scene seed of
`nudge bench pipeline`) a manual-mode segmentation session is created and its proposals are
approved one after another until `--pushes` steps are stored:

    GET /api/sessions/{id}/proposal            (503 "still being computed": retry)
    POST /api/sessions/{id}/proposal/approve   (200: a step is stored; 422: the robot
                                                refused it; 409: stale or used; 503: the
                                                robot failed -- then GET the proposal again)

Then the parts are labelled from the simulator (`POST .../ground-truth/from-scene`) and the
quality per step is read back (`GET .../quality`, Fowlkes-Mallows, index 0 before any push).
The session's log is saved to `<out>/logs/operator_scene_XX.json` and the session deleted.

Unless `--no-pipeline`, `nudge bench pipeline --policy mi` runs in-process on the same scenes
(the same episodes, pushes ranked by mutual information as the dashboard ranks them), and its
Gibbs curve is the `pipeline` curve. The two take one path (the same episode, plans, belief
and ranking with the same seed streams, the same `/quality` computation), so they agree
exactly; a difference is a seam between the service and the benchmarks.

Figures: approvals, refused (422), conflicts (409), robot_failures (5xx), stuck sessions (no
candidate, 5 attempts in a row without a step, or over `--scene-timeout`), latencies
approve_to_step_s (the approve's round trip when it stored a step) and step_to_proposal_s
(from that answer until the next proposal, retries included) as p50/p90, the final quality of
both curves and their largest difference. Every answer other than 200/201/204 (and the 503
"still being computed" of a waiting proposal) is kept verbatim in `anomalies` of the raw file.
Plots: quality.png, latency.png. The server's own output goes to `<out>/server.log`.

The benchmark reaches the server only over HTTP: nothing from `server` is imported here (the
server runs as `python -c "from server.cli import main; ..." serve` in a subprocess).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from benchmarks import report
from benchmarks.serving import AUTH, free_ports, start_server, stop_server
from core.provenance import code_version

SCENE = "cluster4"
#: attempts in a row without a stored step before a session counts as stuck
MAX_MISSES = 5
#: the 503 of a proposal the sampler has not finished yet (retried, not an anomaly)
COMPUTING = "still being computed"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--pushes", type=int, default=15, help="approved pushes per scene")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--samples", type=int, default=200,
                        help="posterior samples per belief (the server's NUDGE_SAMPLES)")
    parser.add_argument("--no-pipeline", action="store_true",
                        help="skip the comparison run of the pipeline benchmark")
    parser.add_argument("--scene-timeout", type=float, default=1200.0,
                        help="wall-clock cap per scene, s (then the session counts as stuck)")
    parser.add_argument("--out", type=Path, default=Path("bench-out/operator"))


def _body(r: Any) -> Any:
    try:
        return r.json()
    except ValueError:
        return r.text[:500]


def _detail(r: Any) -> str:
    b = _body(r)
    return str(b.get("detail", b)) if isinstance(b, dict) else str(b)


class _Scene:
    """One scene driven through one manual session: the operator's clicks and their timings."""

    def __init__(self, client: Any, s: int, session_seed: int, args: argparse.Namespace,
                 bar: tqdm, tally: dict[str, int], anomalies: list[dict[str, Any]]) -> None:
        self.c, self.s, self.seed, self.args = client, s, session_seed, args
        self.bar, self.tally, self.anomalies = bar, tally, anomalies
        self.approve_s: list[float] = []
        self.to_proposal_s: list[float] = []
        self.first_proposal_s: float | None = None
        self.steps = 0
        self.stuck_reason: str | None = None

    def _note(self, what: str, r: Any, **extra: Any) -> None:
        self.anomalies.append({"scene": self.s, "steps": self.steps, "request": what,
                               "status": r.status_code, "body": _body(r), **extra})

    def _proposal(self, sid: str, deadline: float) -> tuple[dict[str, Any] | None, str | None]:
        """The open proposal, waiting through "still being computed"; (None, why) if there is
        none: 'none' for a 409 (no candidate), 'timeout', or 'failed' (another error)."""
        while True:
            r = self.c.get(f"/api/sessions/{sid}/proposal")
            if r.status_code == 200:
                return r.json(), None
            if r.status_code == 503 and COMPUTING in _detail(r):
                if time.monotonic() > deadline:
                    self._note("GET proposal", r)
                    return None, "timeout"
                time.sleep(0.5)
                continue
            self._note("GET proposal", r)
            if r.status_code == 409:
                return None, "none"
            if r.status_code >= 500:
                self.tally["robot_failures"] += 1
            time.sleep(0.5)
            return None, "failed"

    def run(self) -> dict[str, Any]:
        c, args = self.c, self.args
        t_scene = time.monotonic()
        deadline = t_scene + args.scene_timeout
        r = c.post("/api/sessions", headers=AUTH,
                   json={"kind": "segmentation", "scene": SCENE, "seed": self.seed, "mode": "manual"})
        if r.status_code != 201:
            self._note("POST /api/sessions", r)
            raise RuntimeError(f"session creation failed: {r.status_code} {_detail(r)}")
        sid = r.json()["id"]
        try:
            return self._drive(sid, t_scene, deadline)
        finally:
            r = c.delete(f"/api/sessions/{sid}", headers=AUTH)
            if r.status_code != 204:
                self._note("DELETE session", r)

    def _drive(self, sid: str, t_scene: float, deadline: float) -> dict[str, Any]:
        c, args = self.c, self.args
        misses = 0
        stepped_at: float | None = None  # when the last approve stored a step
        rows: list[dict[str, Any]] = []
        while self.steps < args.pushes:
            if misses >= MAX_MISSES:
                self.stuck_reason = f"{MAX_MISSES} attempts in a row without a step"
                break
            if time.monotonic() > deadline:
                self.stuck_reason = f"over the {args.scene_timeout:.0f} s cap"
                break
            prop, why = self._proposal(sid, deadline)
            if prop is None:
                if why == "none":
                    self.stuck_reason = "no candidate push (409)"
                    break
                misses += 1
                continue
            now = time.monotonic()
            if self.first_proposal_s is None:
                self.first_proposal_s = now - t_scene
            if stepped_at is not None:
                self.to_proposal_s.append(now - stepped_at)
                stepped_at = None
            t0 = time.monotonic()
            r = c.post(f"/api/sessions/{sid}/proposal/approve", headers=AUTH,
                       json={"proposal_id": prop["proposal_id"]})
            t1 = time.monotonic()
            if r.status_code == 200:
                self.steps += 1
                self.tally["approvals"] += 1
                self.approve_s.append(t1 - t0)
                stepped_at = t1
                misses = 0
                step = r.json()["step"]
                rows.append({"part": prop["target"].get("part"), "gain": prop["target"].get("gain"),
                             "action": step.get("action"), "approve_s": round(t1 - t0, 4)})
                self.bar.update(1)
                continue
            self._note(f"POST approve {prop['proposal_id']} (part {prop['target'].get('part')})", r,
                       proposal_status=prop.get("status"), made_at_step=prop.get("made_at_step"))
            misses += 1
            if r.status_code == 422:
                self.tally["refused"] += 1
            elif r.status_code == 409:
                self.tally["conflicts"] += 1
            elif r.status_code >= 500:
                self.tally["robot_failures"] += 1
                time.sleep(0.5)
        if self.steps < args.pushes:
            self.tally["stuck"] += 1
            self.bar.update(args.pushes - self.steps)
            self.bar.write(f"scene {self.s}: stuck after {self.steps} steps: {self.stuck_reason}",
                           file=sys.stderr)
        # labels from the simulator, then the quality of the posterior after every prefix
        r = c.post(f"/api/sessions/{sid}/ground-truth/from-scene", headers=AUTH)
        if r.status_code != 200:
            self._note("POST ground-truth/from-scene", r)
        r = c.get(f"/api/sessions/{sid}/quality")
        fm: list[float | None] = []
        if r.status_code == 200:
            fm = list(r.json().get("fowlkes_mallows") or [])
        else:
            self._note("GET quality", r)
        r = c.get(f"/api/sessions/{sid}/log")
        if r.status_code == 200:
            (Path(args.out) / "logs" / f"operator_scene_{self.s:02d}.json").write_text(
                json.dumps(r.json()), encoding="utf-8")
        else:
            self._note("GET log", r)
        return {"scene": self.s, "session_seed": self.seed, "session": sid, "steps": self.steps,
                "stuck": self.stuck_reason, "fowlkes_mallows": fm, "pushes": rows,
                "first_proposal_s": self.first_proposal_s,
                "approve_to_step_s": self.approve_s, "step_to_proposal_s": self.to_proposal_s,
                "seconds": round(time.monotonic() - t_scene, 2)}


def _padded(fm: list[float | None], n: int) -> list[float]:
    """The curve as floats (null -> NaN), cut or padded to n entries with its last value."""
    q = [float("nan") if v is None else float(v) for v in fm[:n]]
    if not q:
        return [float("nan")] * n
    return q + [q[-1]] * (n - len(q))


def _percentiles(xs: list[float]) -> dict[str, float | None]:
    if not xs:
        return {"p50": None, "p90": None}
    a = np.asarray(xs, float)
    return {"p50": round(float(np.percentile(a, 50)), 4), "p90": round(float(np.percentile(a, 90)), 4)}


def _pipeline(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    from benchmarks import pipeline

    parser = argparse.ArgumentParser(prog="nudge bench pipeline")
    pipeline.add_arguments(parser)
    ns = parser.parse_args(["--scenes", str(args.scenes), "--pushes", str(args.pushes),
                            "--seed", str(args.seed), "--samples", str(args.samples),
                            "--policy", "mi", "--out", str(out / "pipeline")])
    return pipeline.run(ns)


def _latency_plot(path: Path, a2s: list[float], s2p: list[float]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    both = [x for x in a2s + s2p if x > 0]
    bins = (np.geomspace(min(both), max(both) * 1.01, 30) if len(both) > 1 and max(both) > min(both)
            else 10)
    if a2s:
        ax.hist(a2s, bins=bins, alpha=0.6, label=f"approve -> step stored (n={len(a2s)})")
    if s2p:
        ax.hist(s2p, bins=bins, alpha=0.6, label=f"step -> next proposal (n={len(s2p)})")
    if isinstance(bins, np.ndarray):
        ax.set_xscale("log")
    ax.set_xlabel("seconds")
    ax.set_ylabel("approvals")
    ax.set_title("operator latencies over HTTP")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return str(path)


def run(args: argparse.Namespace) -> dict[str, Any]:
    import httpx

    if args.scenes < 1 or args.pushes < 1 or args.samples < 1:
        raise ValueError("--scenes, --pushes and --samples must be at least 1")
    if not args.scene_timeout > 0:
        raise ValueError("--scene-timeout must be positive")
    started = time.perf_counter()
    out = Path(args.out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    version = code_version()
    tally = {"approvals": 0, "refused": 0, "conflicts": 0, "robot_failures": 0, "stuck": 0}
    anomalies: list[dict[str, Any]] = []
    scenes: list[dict[str, Any]] = []
    port, viser_port = free_ports(2)
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="nudge-bench-operator-") as tmp:
        print(f"starting nudge serve on {base} (log: {out / 'server.log'})", file=sys.stderr)
        proc = start_server(Path(tmp) / "nudge.sqlite3", port, viser_port, robot="sim",
                            samples=args.samples, log_path=out / "server.log")
        try:
            with httpx.Client(base_url=base, timeout=300.0) as client, \
                    tqdm(total=args.scenes * args.pushes, desc="operator approvals", unit="push",
                         file=sys.stderr) as bar:
                for s in range(args.scenes):
                    session_seed = args.seed * 1000 + s  # = benchmarks.pipeline's scene seed
                    scenes.append(_Scene(client, s, session_seed, args, bar, tally, anomalies).run())
        finally:
            stop_server(proc)
    op_rows = [_padded(sc["fowlkes_mallows"], args.pushes + 1) for sc in scenes]
    curves: dict[str, Any] = {"operator": report.curve(op_rows)}
    pipeline_result = None
    if not args.no_pipeline:
        pipeline_result = _pipeline(args, out)
        if "gibbs" in pipeline_result.get("curves", {}):
            curves["pipeline"] = pipeline_result["curves"]["gibbs"]
    a2s = [x for sc in scenes for x in sc["approve_to_step_s"]]
    s2p = [x for sc in scenes for x in sc["step_to_proposal_s"]]
    first = [sc["first_proposal_s"] for sc in scenes if sc["first_proposal_s"] is not None]
    op_mean = np.asarray(curves["operator"]["mean"], float)
    final_op = float(op_mean[-1])
    final_pipe = max_diff = None
    if "pipeline" in curves:
        pipe_mean = np.asarray(curves["pipeline"]["mean"], float)
        final_pipe = round(float(pipe_mean[-1]), 4)
        n = min(len(op_mean), len(pipe_mean))
        max_diff = round(float(np.nanmax(np.abs(op_mean[:n] - pipe_mean[:n]))), 4)
    figures = {
        **tally,
        "approve_to_step_s": _percentiles(a2s),
        "step_to_proposal_s": _percentiles(s2p),
        "first_proposal_s": _percentiles(first),
        "final_operator": round(final_op, 4) if np.isfinite(final_op) else None,
        "final_pipeline": final_pipe,
        "max_abs_difference": max_diff,
        "anomalies": len(anomalies),
    }
    plots = [
        report.plot_curves(out / "quality.png", curves, xlabel="pushes", ylabel="Fowlkes-Mallows",
                           title=f"operator over HTTP vs pipeline ({SCENE}, {args.scenes} scenes)",
                           ylim=(0.0, 1.02)),
        _latency_plot(out / "latency.png", a2s, s2p),
    ]
    config = {"scenes": args.scenes, "pushes": args.pushes, "seed": args.seed,
              "samples": args.samples, "scene": SCENE, "robot": "sim", "mode": "manual",
              "pipeline": not args.no_pipeline, "pipeline_policy": "mi",
              "scene_timeout_s": args.scene_timeout, "code_version": version}
    raw = {"scenes": scenes, "anomalies": anomalies,
           "pipeline": None if pipeline_result is None else
           {k: pipeline_result.get(k) for k in ("config", "curves", "figures")}}
    return report.summary("operator", config, curves, figures, plots, started, out, raw)
