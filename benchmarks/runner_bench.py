"""`nudge bench runner`: what running trials through `benchmarks.runner` costs, per executor.

For each executor (`local1`, `local2`: a process pool of 1 or 2 workers; `ray`: a Ray started
here with 2 CPUs):
- `--trials` pipeline trials (`benchmarks.pipeline.trial`: one cluster4 scene of `--pushes`
  random pushes, the real perception) from an empty store: trials per minute, the mean time
  inside a trial, and the overhead per trial = (wall time x workers used - time inside
  trials) / trials, i.e. process start, warm-up, dispatch, result transfer and idle tails,
  with its share of a trial (target for Ray: <= 10%);
- `--noop-trials` empty trials: the start-up (one empty trial per worker: the executor and
  its workers started and warmed) and the dispatch cost of each further trial (the spacing
  of the empty trials once the workers run, times the workers), with its share of a pipeline
  trial (the target: Ray's <= 10%).
`identical_rows` says whether every executor gave the same trial rows (timings aside).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from benchmarks import runner
from benchmarks.report import summary
from benchmarks.sweeps import SweepStore

EXECUTORS = {"local1": ("local", 1), "local2": ("local", 2), "ray": ("ray", 2)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=4, help="pipeline trials per executor")
    parser.add_argument("--pushes", type=int, default=15, help="pushes per pipeline trial")
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--noop-trials", type=int, default=40)
    parser.add_argument("--executors", default="local1,local2,ray",
                        help=f"comma-separated, of {', '.join(EXECUTORS)}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/runner"))


def noop_trial(config: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """A trial that does nothing but say when it ran (epoch seconds): the spacing of empty
    trials is what the runner costs per trial."""
    return {"seed": seed, "at": time.time()}


def _timed(trials: list[runner.Trial], ref: str, executor: str, workers: int
           ) -> tuple[float, runner.RunReport]:
    with tempfile.TemporaryDirectory() as tmp:
        store = SweepStore(Path(tmp) / "sweeps.db")
        try:
            t0 = time.perf_counter()
            report = runner.run_trials(trials, ref, store=store, executor=executor,
                                       workers=workers, desc=f"{executor}x{workers}")
            return time.perf_counter() - t0, report
        finally:
            store.close()


def _comparable(rows: Any) -> Any:
    """A trial's rows without its timings."""
    return {k: v for k, v in rows.items() if k != "stage"}


def run(args: argparse.Namespace) -> dict:
    names = [x.strip() for x in args.executors.split(",") if x.strip()]
    bad = [x for x in names if x not in EXECUTORS]
    if bad or not names:
        raise ValueError(f"--executors: unknown {', '.join(bad) or 'none given'} (use "
                         f"{', '.join(EXECUTORS)})")
    if min(args.trials, args.pushes, args.samples) < 1 or args.noop_trials < 3:
        raise ValueError("trials, pushes and samples must be >= 1, noop trials >= 3")
    from benchmarks import pipeline

    started = time.perf_counter()
    parser = argparse.ArgumentParser()
    pipeline.add_arguments(parser)
    pargs = parser.parse_args(["--pushes", str(args.pushes), "--samples", str(args.samples)])
    config = pipeline._settings(pargs, {})
    trials = [runner.Trial("pipeline", config, args.seed * 1000 + s) for s in range(args.trials)]
    noops = [runner.Trial("noop", {}, s) for s in range(args.noop_trials)]
    figures: dict[str, Any] = {}
    rows: dict[str, list[Any]] = {}
    for name in names:
        executor, workers = EXECUTORS[name]
        used = min(workers, len(trials))
        wall, rep = _timed(trials, "benchmarks.pipeline:trial", executor, workers)
        if rep.failed:
            raise RuntimeError(f"{name}: a pipeline trial failed: {rep.failed[0]['error']}")
        inside = sum(o.seconds for o in rep.outcomes)
        per_trial = inside / len(trials)
        overhead = max(0.0, (wall * used - inside) / len(trials))
        rows[name] = [_comparable(o.rows) for o in rep.outcomes]
        # one empty trial per worker: the start-up (every worker started and warmed); then
        # many: their spacing once the workers run (the first per worker left out) is what
        # each further trial costs a worker
        one, _ = _timed(noops[:workers], "benchmarks.runner_bench:noop_trial", executor, workers)
        _, rep_noop = _timed(noops, "benchmarks.runner_bench:noop_trial", executor, workers)
        at = sorted(o.rows["at"] for o in rep_noop.outcomes)[workers - 1:]
        dispatch = (at[-1] - at[0]) * workers / max(1, len(at) - 1)
        figures.update({
            f"{name}/pipeline_trials_per_minute": round(60 * len(trials) / wall, 2),
            f"{name}/pipeline_trial_seconds": round(per_trial, 3),
            f"{name}/overhead_per_trial_s": round(overhead, 3),
            f"{name}/overhead_share_of_trial": round(overhead / per_trial, 4),
            f"{name}/startup_s": round(one, 3),
            f"{name}/dispatch_ms_per_trial": round(1e3 * dispatch, 2),
            f"{name}/dispatch_share_of_trial": round(dispatch / per_trial, 4),
            f"{name}/wall_s": round(wall, 2),
        })
    first = next(iter(rows.values()))
    figures["identical_rows"] = all(r == first for r in rows.values())
    if "ray" in rows:
        # the target is on what Ray adds per trial once it runs; its start-up is paid once per
        # sweep and reported beside it (startup_s)
        figures["ray_dispatch_within_10_percent"] = figures["ray/dispatch_share_of_trial"] <= 0.10
    cfg = {"trials": args.trials, "pushes": args.pushes, "samples": args.samples,
           "noop_trials": args.noop_trials, "executors": names, "seed": args.seed,
           "workers": {n: EXECUTORS[n][1] for n in names}, "cpus": runner.default_workers()}
    return summary("runner", cfg, {}, figures, [], started, args.out)
