"""One trial runner for every experiment: trials, grids, executors, the sweep store.

A trial maps (experiment, config, seed) to result rows: a module-level function
`trial(config: dict, seed: int) -> dict` whose config and rows are plain JSON. It drives
`core` and `robots.episodes` in the worker's own process, never the server, and depends on
nothing but its config and seed, so it gives the same rows wherever and in whatever order it
runs. An experiment lists its trials per grid point, the runner runs the missing ones, and
the experiment aggregates the rows of each point into the one JSON shape of DESIGN.md.

Executors:
- `local` (default): a process pool (spawned processes) of `--workers` processes, by default
  one per core;
- `ray`: Ray tasks, one CPU each, on the cluster at `--address`, or on a Ray started here for
  the sweep when no address is given (the optional extra `nudge[cluster]`).
What goes to a worker is the trial function's name ("module:function"), its config and its
seed; what comes back is its rows (JSON), its wall time and the worker's name. The process
that runs the sweep stores each trial as it finishes (`benchmarks.sweeps.SweepStore`, keyed by
experiment, config, seed and the code's fingerprint), so a sweep stopped at any point
continues where it stopped when it is run again with the same code.

Each worker process warms the compiled kernels (the Gibbs sampler's, mutual information's)
once, before its first trial, and limits BLAS and OpenMP to one thread, so that a result does
not depend on how many threads a library chose on that machine.
"""

from __future__ import annotations

import argparse
import importlib
import itertools
import json
import math
import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from benchmarks.sweeps import DEFAULT_DB, SweepStore, canonical

EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class Trial:
    """One unit of work: `config` (JSON: every setting that changes the result) and `seed`."""

    experiment: str
    config: Mapping[str, Any]
    seed: int

    def describe(self) -> str:
        return f"{self.experiment} config={canonical(self.config)} seed={self.seed}"


@dataclass
class Outcome:
    """What a trial gave: `rows` (its JSON result) or `error` (one line), never both."""

    trial: Trial
    rows: Any = None
    error: str | None = None
    seconds: float = 0.0
    worker: str = ""
    reused: bool = False

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class RunReport:
    """The outcomes in trial order, and what the run did."""

    outcomes: list[Outcome]
    ran: int = 0
    reused: int = 0
    seconds: float = 0.0
    executor: str = "local"
    workers: int = 1
    failed: list[dict[str, Any]] = field(default_factory=list)


# Command line


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def add_arguments(parser: argparse.ArgumentParser, grid: Mapping[str, Callable[[str], Any]]
                  ) -> None:
    """The runner's flags; `grid` names the parameters `--grid` may sweep and parses values."""
    g = parser.add_argument_group("trials")
    g.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="local process pool (default) or Ray (pip install 'nudge[cluster]')")
    g.add_argument("--address", default=None,
                   help="with --executor ray: the cluster's address (ray start --head prints "
                        "it); default: start a Ray on this machine for the sweep")
    g.add_argument("--workers", type=int, default=None,
                   help="processes (local) or CPUs of the Ray started here; default: the cores")
    g.add_argument("--grid", nargs="+", action="extend", default=[], metavar="NAME=V1,V2",
                   help="sweep parameters: " + ", ".join(sorted(grid)))
    g.add_argument("--sweep-db", type=Path, default=DEFAULT_DB,
                   help=f"SQLite store of finished trials (default {DEFAULT_DB})")
    g.add_argument("--fresh", action="store_true",
                   help="run every trial again, replacing what the store has")


def parse_grid(items: Sequence[str], params: Mapping[str, Callable[[str], Any]]
               ) -> list[tuple[str, list[Any]]]:
    """`["radius=0.04,0.06", "move_rotation=0,10"]` -> [(name, values)] in the given order.

    ValueError (one line) for an unknown name, a repeated name, no value or a bad value."""
    grid: list[tuple[str, list[Any]]] = []
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--grid {item!r}: expected NAME=V1,V2,...")
        if name not in params:
            raise ValueError(f"--grid {item!r}: unknown parameter {name!r} (one of: "
                             f"{', '.join(sorted(params))})")
        if any(name == n for n, _ in grid):
            raise ValueError(f"--grid: {name!r} is given twice")
        texts = [t.strip() for t in text.split(",")]
        if not texts or any(t == "" for t in texts):
            raise ValueError(f"--grid {item!r}: an empty value")
        values = []
        for t in texts:
            try:
                values.append(params[name](t))
            except (ValueError, TypeError) as exc:
                raise ValueError(f"--grid {item!r}: {t!r} is not valid for {name} "
                                 f"({exc})") from None
        if len(set(map(canonical, values))) != len(values):
            raise ValueError(f"--grid {item!r}: a value is repeated")
        grid.append((name, values))
    return grid


def grid_points(grid: Sequence[tuple[str, Sequence[Any]]]) -> list[dict[str, Any]]:
    """Every combination of the grid's values, the last parameter varying fastest; [{}]
    without a grid."""
    names = [n for n, _ in grid]
    return [dict(zip(names, combo, strict=True))
            for combo in itertools.product(*(v for _, v in grid))]


def point_label(point: Mapping[str, Any]) -> str:
    """"radius=0.04,move_rotation=0": the prefix of a grid point's curves and figures."""
    return ",".join(f"{k}={json.dumps(v)}" for k, v in point.items())


def parse_bool(text: str) -> bool:
    if text.lower() in ("true", "1"):
        return True
    if text.lower() in ("false", "0"):
        return False
    raise ValueError("expected true or false")


def check_executor(executor: str, workers: int | None, address: str | None = None) -> None:
    """ValueError (one line) for an executor that cannot run here, before anything runs: an
    unknown one, no workers, Ray not installed, or a cluster address (HOST:PORT) that does not
    answer within 5 s (Ray itself would wait for minutes)."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}: use local or ray")
    if workers is not None and workers < 1:
        raise ValueError("--workers must be >= 1")
    if address is not None and executor != "ray":
        raise ValueError("--address goes with --executor ray")
    if executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError("--executor ray needs Ray: pip install 'nudge[cluster]'") from None
        host, sep, port = (address or "").rpartition(":")
        if address and "://" not in address and address != "auto":
            if not sep or not host or not port.isdigit():
                raise ValueError(f"--address {address!r}: expected HOST:PORT (as ray start "
                                 "--head prints it)")
            try:
                socket.create_connection((host, int(port)), timeout=5).close()
            except OSError as exc:
                raise ValueError(f"--address {address}: no Ray there ({exc.strerror or exc})"
                                 ) from None


# Workers

_WARM = False  # per process: the kernels are compiled (or loaded from numba's cache) once


def _warm_once() -> None:
    global _WARM
    if _WARM:
        return
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    import numpy as np

    from core.segmentation import belief as beliefs
    from core.segmentation.interaction_log import InteractionLog

    log = InteractionLog(3, np.array([0]), np.array([[1, 1, 0]], np.int8))
    beliefs.belief(log, 0, 8, [0, 1, 2])
    _WARM = True


def resolve(ref: str) -> Callable[[Mapping[str, Any], int], Any]:
    """The function named "package.module:function"."""
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


def execute(ref: str, config: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """Run one trial in this process: {"rows"} or {"error"}, with "seconds" and "worker"."""
    _warm_once()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    t0 = time.perf_counter()
    try:
        rows = resolve(ref)(dict(config), int(seed))
        # what the store keeps: refuse what JSON cannot carry back now, not at aggregation
        rows = json.loads(json.dumps(rows))
    except Exception as exc:  # a failed trial is reported; the sweep goes on
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        where = f"{Path(frame.filename).name}:{frame.lineno}"
        return {"error": f"{type(exc).__name__}: {exc} ({where})",
                "seconds": time.perf_counter() - t0, "worker": worker}
    return {"rows": rows, "seconds": time.perf_counter() - t0, "worker": worker}


# Executors


def _run_local(ref: str, pending: list[Trial], workers: int,
               done: Callable[[Trial, dict[str, Any]], None]) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # spawned, not forked: a worker starts clean (no pybullet client, threads or numba
    # state inherited from the parent)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                             initializer=_warm_once) as pool:
        futures = {pool.submit(execute, ref, t.config, t.seed): t for t in pending}
        try:
            for fut in as_completed(futures):
                try:
                    res = fut.result()
                except BrokenProcessPool as exc:
                    res = {"error": f"the worker process died ({exc})", "seconds": 0.0,
                           "worker": "local"}
                done(futures[fut], res)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _run_ray(ref: str, pending: list[Trial], workers: int, address: str | None,
             done: Callable[[Trial, dict[str, Any]], None]) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("--executor ray needs Ray: pip install 'nudge[cluster]'") from None
    started_here = False
    if not ray.is_initialized():
        try:
            if address:
                ray.init(address=address, log_to_driver=False, logging_level="ERROR")
            else:
                # results are small JSON: a small object store keeps Ray's footprint small;
                # a Ray of this machine alone: its processes find each other at the loopback
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                         logging_level="ERROR", object_store_memory=128 * 1024**2,
                         _node_ip_address="127.0.0.1")
                started_here = True
        except (ConnectionError, RuntimeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ValueError(f"cannot reach Ray at {address or 'a local start'}: {first}"
                             ) from None
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(execute)
        refs = {task.remote(ref, dict(t.config), t.seed): t for t in pending}
        waiting = list(refs)
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            for r in ready:
                try:
                    res = ray.get(r)
                except Exception as exc:  # the worker died: report it as the trial's failure
                    res = {"error": f"the Ray worker failed ({type(exc).__name__})",
                           "seconds": 0.0, "worker": "ray"}
                done(refs[r], res)
    finally:
        if started_here:
            ray.shutdown()


def run_trials(
    trials: Sequence[Trial],
    ref: str,
    *,
    store: SweepStore,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    fresh: bool = False,
    desc: str | None = None,
) -> RunReport:
    """Run the trials the store does not have (all with `fresh`) with the trial function
    `ref` ("module:function") and return every outcome in trial order.

    One progress bar on stderr counts all trials (the stored ones from the start), with the
    rate and the time left. A trial that raises is reported on stderr with its config and
    seed, and is not stored (a rerun tries it again); the others go on."""
    check_executor(executor, workers, address)
    n_workers = default_workers() if workers is None else int(workers)
    from benchmarks.report import code_version

    version = code_version()
    t_start = time.perf_counter()
    outcomes: dict[int, Outcome] = {}
    index = {(t.experiment, canonical(t.config), int(t.seed)): i for i, t in enumerate(trials)}
    if len(index) != len(trials):
        raise ValueError("two trials have the same experiment, config and seed")
    pending: list[Trial] = []
    for i, t in enumerate(trials):
        got = None if fresh else store.finished(t.experiment, t.config, t.seed)
        if got is None:
            pending.append(t)
        else:
            outcomes[i] = Outcome(t, rows=got["rows"], seconds=got["seconds"],
                                  worker=got["worker"], reused=True)
    label = desc or (trials[0].experiment if trials else "trials")
    bar = tqdm(total=len(trials), initial=len(outcomes), desc=label, unit="trial",
               file=sys.stderr, smoothing=0.1)
    failed: list[dict[str, Any]] = []

    def done(t: Trial, res: dict[str, Any]) -> None:
        i = index[(t.experiment, canonical(t.config), int(t.seed))]
        if "error" in res:
            outcomes[i] = Outcome(t, error=res["error"], seconds=res["seconds"],
                                  worker=res["worker"])
            failed.append({"config": dict(t.config), "seed": t.seed, "error": res["error"]})
            tqdm.write(f"nudge: trial failed: {t.describe()}: {res['error']}", file=sys.stderr)
        else:
            store.put(t.experiment, t.config, t.seed, res["rows"], res["seconds"],
                      res["worker"], version)
            outcomes[i] = Outcome(t, rows=res["rows"], seconds=res["seconds"],
                                  worker=res["worker"])
        bar.update(1)

    try:
        if pending:
            k = min(n_workers, len(pending))
            if executor == "local":
                _run_local(ref, pending, k, done)
            else:
                _run_ray(ref, pending, n_workers, address, done)
    finally:
        bar.close()
    return RunReport(
        outcomes=[outcomes[i] for i in range(len(trials))],
        ran=len(pending), reused=len(trials) - len(pending),
        seconds=time.perf_counter() - t_start, executor=executor, workers=n_workers,
        failed=failed,
    )


# Sweeps


@dataclass(frozen=True)
class Point:
    """One grid point: its parameter values, label ("" without a grid) and trials."""

    values: Mapping[str, Any]
    label: str
    trials: list[Trial]


def sweep(
    args: argparse.Namespace,
    *,
    experiment: str,
    ref: str,
    spec: Mapping[str, Any],
    params: Mapping[str, Callable[[str], Any]],
    trials_at: Callable[[Mapping[str, Any]], list[tuple[Mapping[str, Any], int]]],
    aggregate: Callable[[Mapping[str, Any], list[Outcome], Path], dict[str, Any]],
    out: Path,
) -> dict[str, Any]:
    """Run an experiment's trials at every grid point of `args.grid` and summarise.

    `trials_at(point)` lists (config, seed) for a point (`{}` without a grid);
    `aggregate(point, outcomes, out_dir)` makes the one-JSON-shape summary of a point from its
    successful outcomes (in trial order), writing its plots into `out_dir`. Without a grid
    that summary is the result; with one, each point's curves and figures are prefixed by its
    label ("radius=0.04/gibbs"), `grid` lists the points, and one plot per swept parameter
    shows each curve's final value against it. `sweep` holds the sweep's id, its store and
    what ran, was reused and failed."""
    t_start = time.perf_counter()
    check_executor(getattr(args, "executor", "local"), getattr(args, "workers", None),
                   getattr(args, "address", None))
    grid = parse_grid(getattr(args, "grid", []) or [], params)
    points = []
    for values in grid_points(grid):
        pairs = trials_at(values)
        points.append(Point(values, point_label(values),
                            [Trial(experiment, c, int(s)) for c, s in pairs]))
    all_trials = [t for p in points for t in p.trials]
    if not all_trials:
        raise ValueError("the sweep has no trials")
    store = SweepStore(getattr(args, "sweep_db", DEFAULT_DB))
    try:
        full_spec = {"spec": dict(spec), "grid": [[n, v] for n, v in grid]}
        sweep_id = store.open_sweep(experiment, full_spec,
                                    [(t.config, t.seed) for t in all_trials])
        report = run_trials(all_trials, ref, store=store,
                            executor=getattr(args, "executor", "local"),
                            workers=getattr(args, "workers", None),
                            address=getattr(args, "address", None),
                            fresh=bool(getattr(args, "fresh", False)), desc=experiment)
        by_trial = {id(o.trial): o for o in report.outcomes}
        results = []
        for p in points:
            got = [by_trial[id(t)] for t in p.trials]
            ok = [o for o in got if o.ok]
            if not ok:
                results.append(None)
                continue
            folder = out if not grid else out / p.label.replace(",", "_")
            results.append(aggregate(p.values, ok, folder))
        if not grid:
            if results[0] is None:
                raise ValueError(f"every trial of the sweep failed (first: "
                                 f"{report.failed[0]['error']})")
            result = dict(results[0])
        else:
            result = _grid_summary(experiment, spec, grid, points, results, out)
            result["seconds"] = round(time.perf_counter() - t_start, 2)
        result["sweep"] = {
            "id": sweep_id, "db": str(store.path), "code": store.code,
            "executor": report.executor,
            "workers": report.workers, "trials": len(all_trials), "ran": report.ran,
            "reused": report.reused, "failed": report.failed,
            "trial_seconds": round(sum(o.seconds for o in report.outcomes if o.ok), 2),
        }
        store.close_sweep(sweep_id, "incomplete" if report.failed else "complete", result)
        return result
    finally:
        store.close()


def _grid_summary(experiment: str, spec: Mapping[str, Any],
                  grid: list[tuple[str, list[Any]]], points: list[Point],
                  results: list[dict[str, Any] | None], out: Path) -> dict[str, Any]:
    curves: dict[str, Any] = {}
    figures: dict[str, Any] = {}
    plots: list[str] = []
    listed = []
    for p, r in zip(points, results, strict=True):
        listed.append({"point": dict(p.values), "label": p.label, "trials": len(p.trials),
                       "ok": r is not None})
        if r is None:
            continue
        curves.update({f"{p.label}/{k}": v for k, v in r.get("curves", {}).items()})
        figures.update({f"{p.label}/{k}": v for k, v in r.get("figures", {}).items()})
        plots += list(r.get("plots", []))
    plots += plot_grid(out, experiment, grid, points, results)
    from benchmarks.report import provenance

    config = {**dict(spec), "grid": {n: v for n, v in grid}}
    return {"experiment": experiment, "config": config, "curves": curves, "figures": figures,
            "plots": plots, "grid": listed, "provenance": provenance(spec.get("seed"), config)}


def plot_grid(out: Path, experiment: str, grid: list[tuple[str, list[Any]]],
              points: list[Point], results: list[dict[str, Any] | None]) -> list[str]:
    """One PNG per swept parameter: each curve's final mean (+- its standard error) against
    the parameter's values, averaged over the other parameters' points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for name, values in grid:
        fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
        names = sorted({k for r in results if r for k in r.get("curves", {})})
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
        xs = list(values) if numeric else list(range(len(values)))
        for c in names:
            mean, se = [], []
            for v in values:
                finals = [(r["curves"][c]["mean"][-1], r["curves"][c]["se"][-1])
                          for p, r in zip(points, results, strict=True)
                          if r and c in r.get("curves", {}) and r["curves"][c]["mean"]
                          and canonical(p.values[name]) == canonical(v)]
                mean.append(sum(f[0] for f in finals) / len(finals) if finals else math.nan)
                se.append(sum(f[1] for f in finals) / len(finals) if finals else math.nan)
            ax.errorbar(xs, mean, yerr=se, marker="o", capsize=3, label=c)
        if not numeric:
            ax.set_xticks(xs, [str(v) for v in values])
        ax.set_xlabel(name)
        ax.set_ylabel("final value (mean +- se)")
        ax.set_title(f"{experiment}: sweep of {name}")
        ax.grid(alpha=0.3)
        if names:
            ax.legend(fontsize="small")
        fig.tight_layout()
        path = out / f"grid_{name}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
        plt.close(fig)
        paths.append(str(path))
    return paths
