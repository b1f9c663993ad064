"""`nudge bench mi`: the mutual-information estimate against the exact value, at the settings
the dashboard uses.

Small logs (3-6 parts, up to 5 pushes) whose exact MI is computed by enumerating every
segmentation and outcome and integrating the rates by quadrature
(`core.segmentation.exact.exact_mutual_informations`), with the rates marginalised (the
dashboard's model) and fixed (Sec. IV-C's). Exact MI ranges from 0.01 to about 1.2 nats.
For every case and seed the posterior is sampled and the candidates (every part) ranked by
`core.segmentation.policy.rank_pushes`, the dashboard's ranking, with the seed streams of
`core.segmentation.belief`; both estimators score the same posterior with the same stream:

- `nested`: the paper's Eq. (3) term, log p(o | s_j) - log p(o), averaged over J draws;
- `rao-blackwell` (the default): its average over s given each observation (see
  `core.segmentation.mutual_information`).

At `--samples` (200, the dashboard's) posterior samples with J = K = 100, and at
`--reference-samples` (4000) with J = K = 4000. Figures per estimator and setting:

- `bias`: mean over cases and candidates of (mean over seeds of the estimate - exact), nats;
  `bias_rel`: the same over the exact value, averaged;
- `rel_error/median|mean|p90`: over (case, seed) of sum |estimate - exact| / sum exact over
  the candidates;
- `spread`: the standard deviation across seeds, averaged over cases and candidates (nats),
  `spread_rel` over the exact value;
- `regret/mean|p90|max`: the exact MI of the best push short of that of the chosen one (the
  ranking's first), over the best's, over (case, seed); `regret/share_over_5pct`;
- `se_over_spread`: median over (case, candidate) of the reported standard error over the
  spread across seeds (1: the SE accounts for all of it; below 1: the posterior samples'
  own noise, which the SE leaves out);
- `seconds_per_ranking`: the dashboard's ranking of every part of a synthetic log of
  `--parts` (100) parts after 15 pushes, 200 samples, J = K = 100, median of `--repeats`.

The exact values and the scores of every (case, seed, setting) are trials of the sweep
runner (`benchmarks.runner`: `--workers`, `--executor ray`, kept in the sweep store as they
finish, so a stopped run resumes; `--grid samples=100,200,400` compares the dashboard's
setting; each point computes its own reference, so `--reference-samples 0` leaves the costly
part out). The timing runs in this process, after the trials.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks import runner
from benchmarks.report import summary
from core.segmentation.belief import STREAM_MI, STREAM_POSTERIOR, stream
from core.segmentation.exact import exact_mutual_informations
from core.segmentation.gibbs import GibbsConfig, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.movement import Rates
from core.segmentation.mutual_information import ESTIMATORS
from core.segmentation.policy import expected_observable, random_push, rank_pushes
from core.segmentation.synthetic import SyntheticConfig, SyntheticScene

#: rates the fixed-rate cases are generated and scored with (Sec. IV-C fixes them to MAP values)
FIXED = Rates(0.85, 0.05, 0.95, 0.03)
#: what --grid may sweep: the dashboard's setting (posterior samples, with J = K = 100)
GRID = {"samples": int}
N = None


def _log(n: int, steps: list[tuple[int, list[int | None]]]) -> InteractionLog:
    return InteractionLog.from_json({
        "format": "nudge.interaction-log/1", "n_parts": n,
        "steps": [{"action": a, "observed": o} for a, o in steps],
    })


def _random_log(rng: np.random.Generator, n: int, t: int, k: int) -> InteractionLog:
    """n parts of k objects, t random pushes, outcomes drawn from the model with `FIXED`,
    10% of observations missing."""
    truth = np.sort(rng.integers(0, k, n))
    th = FIXED.as_array()
    actions = rng.integers(0, n, t)
    obs = np.zeros((t, n), np.int8)
    for s in range(t):
        moved = rng.random(k) < np.where(np.arange(k) == truth[actions[s]], th[0], th[1])
        o = (rng.random(n) < np.where(moved[truth], th[2], th[3])).astype(np.int8)
        o[rng.random(n) < 0.1] = -1
        obs[s] = o
    return InteractionLog(n, actions.astype(np.int64), obs)


def cases() -> list[tuple[str, InteractionLog, Rates | None]]:
    """(name, log, fixed rates or None) of every small exact case."""
    out: list[tuple[str, InteractionLog, Rates | None]] = [
        ("marginal/two-pushes", _log(4, [(0, [1, 1, 0, 0]), (2, [0, 0, 1, N])]), None),
        ("marginal/one-push", _log(3, [(0, [1, 0, 0])]), None),
        ("marginal/missing", _log(4, [(1, [1, 1, 1, 0]), (3, [0, N, 1, 1])]), None),
        ("marginal/three-pushes",
         _log(4, [(0, [1, 1, 0, 0]), (2, [0, 0, 1, 1]), (0, [1, 1, 0, 0])]), None),
        ("marginal/pair-settled", _log(4, [(0, [1, 1, 0, 0]), (1, [1, 1, 0, 0]),
                                           (0, [1, 1, 0, 0]), (1, [1, 1, 0, 0]),
                                           (0, [1, 1, 0, 0])]), None),
        ("marginal/pair-settled-missing", _log(4, [(0, [1, 1, 0, 0]), (1, [1, 1, 0, 0]),
                                                   (0, [1, 1, 0, 0]), (2, [0, 0, 1, N]),
                                                   (0, [1, 1, 0, 0])]), None),
        ("marginal/two-pairs", _log(5, [(0, [1, 1, 0, 0, 0]), (2, [0, 0, 1, 1, 0]),
                                        (0, [1, 1, 0, 0, 0]), (2, [0, 0, 1, 1, 0])]), None),
        ("marginal/unseen-fifth", _log(5, [(0, [1, 1, 0, 0, N]), (2, [0, 0, 1, 1, N]),
                                           (0, [1, 1, 0, 0, N]), (2, [0, 0, 1, 1, N]),
                                           (0, [1, 1, 0, 0, N])]), None),
        ("marginal/no-push", _log(4, []), None),
    ]
    rng = np.random.default_rng(20141)
    for i in range(6):
        n, t, k = int(rng.integers(5, 7)), int(rng.integers(1, 5)), int(rng.integers(2, 4))
        out.append((f"fixed/random-{i}", _random_log(rng, n, t, k), FIXED))
    out.append(("fixed/no-push", _log(5, []), FIXED))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=10, help="posterior seeds per case")
    parser.add_argument("--samples", type=int, default=200, help="posterior samples (dashboard)")
    parser.add_argument("--reference-samples", type=int, default=4000,
                        help="samples (and J = K) of the reference setting; 0 leaves it out")
    parser.add_argument("--parts", type=int, default=100, help="parts of the timing log")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/mi"))
    runner.add_arguments(parser, GRID)


def _score(log: InteractionLog, rates: Rates | None, seed: int, samples: int, jk: int
           ) -> dict[str, tuple[np.ndarray, np.ndarray, int]]:
    """Per estimator: (C,) gains and SEs of every part, and the top-ranked part."""
    t = log.n_steps
    post = sample_posterior(log, GibbsConfig(n_samples=samples, fixed_rates=rates),
                            stream(seed, STREAM_POSTERIOR, t))
    cand = np.arange(log.n_parts)
    out = {}
    for est in ESTIMATORS:
        ranked = rank_pushes(post, log, cand, stream(seed, STREAM_MI, t), n_obs=jk, n_seg=jk,
                             estimator=est)
        gain, se = np.zeros(len(cand)), np.zeros(len(cand))
        for r in ranked:
            gain[r.part], se[r.part] = r.gain, r.se
        out[est] = (gain, se, ranked[0].part)
    return out


def _figures(exact: list[np.ndarray], got: list[np.ndarray], se: list[np.ndarray],
             top: list[np.ndarray]) -> dict[str, float]:
    """got[c], se[c]: (seeds, C) per case c; top[c]: (seeds,) chosen parts."""
    bias, bias_rel, spread, spread_rel, se_ratio, rel, regret = [], [], [], [], [], [], []
    for ex, g, s, tp in zip(exact, got, se, top, strict=True):
        d = g.mean(axis=0) - ex
        bias.extend(d)
        bias_rel.extend(d / ex)
        sd = g.std(axis=0, ddof=1)
        spread.extend(sd)
        spread_rel.extend(sd / ex)
        se_ratio.extend(s.mean(axis=0) / np.maximum(sd, 1e-12))
        rel.extend(np.abs(g - ex).sum(axis=1) / ex.sum())
        regret.extend((ex.max() - ex[tp]) / ex.max())
    rel_a, reg_a = np.array(rel), np.array(regret)
    return {
        "bias": round(float(np.mean(bias)), 4),
        "bias_rel": round(float(np.mean(bias_rel)), 3),
        "rel_error/median": round(float(np.median(rel_a)), 3),
        "rel_error/mean": round(float(np.mean(rel_a)), 3),
        "rel_error/p90": round(float(np.quantile(rel_a, 0.9)), 3),
        "spread": round(float(np.mean(spread)), 4),
        "spread_rel": round(float(np.mean(spread_rel)), 3),
        "regret/mean": round(float(np.mean(reg_a)), 4),
        "regret/p90": round(float(np.quantile(reg_a, 0.9)), 4),
        "regret/max": round(float(np.max(reg_a)), 4),
        "regret/share_over_5pct": round(float(np.mean(reg_a > 0.05)), 3),
        "se_over_spread": round(float(np.median(se_ratio)), 3),
    }


def _timing(parts: int, repeats: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    n_obj = max(1, parts // 5)
    scene = SyntheticScene(SyntheticConfig(n_objects=n_obj, n_clusters=max(1, n_obj // 4),
                                           parts_per_object=(5, 5), horizon=15), rng)
    for _ in range(15):
        scene.push(random_push(scene.candidates(), rng))
    log = scene.log()
    post = sample_posterior(log, GibbsConfig(n_samples=200), rng)
    cand = np.flatnonzero(post.active)
    times: dict[str, list[float]] = {est: [] for est in ESTIMATORS}
    for est in ESTIMATORS:
        rank_pushes(post, log, cand[:2], rng, estimator=est)  # compiled before timing
    # interleaved, so that a change in the machine's load falls on both alike
    for _ in range(repeats):
        for est in ESTIMATORS:
            t0 = time.perf_counter()
            rank_pushes(post, log, cand, rng, estimator=est)
            times[est].append(time.perf_counter() - t0)
    out: dict[str, float] = {f"{est}/seconds_per_ranking": round(float(np.median(t)), 4)
                             for est, t in times.items()}
    out["seconds_ratio_new_over_nested"] = round(
        float(np.median(np.array(times["rao-blackwell"]) / np.array(times["nested"]))), 3)
    out["timing_parts"] = int(len(cand))
    out["timing_distinct_segmentations"] = int(len(np.unique(post.labels, axis=0)))
    return out


def trial(config: dict, seed: int) -> dict:
    """One trial (run by `benchmarks.runner`): case `config["case"]` of `cases()`, either its
    exact MI of every part (`kind` "exact") or, at `samples` posterior samples and J = K =
    `jk`, both estimators' gains, SEs and top-ranked part with the session streams of root
    seed `seed` (`kind` "score")."""
    _name, log, rates = cases()[int(config["case"])]
    if config["kind"] == "exact":
        return {"exact": exact_mutual_informations(log, range(log.n_parts), rates=rates,
                                                   observable=expected_observable(log)
                                                   ).tolist()}
    scored = _score(log, rates, seed, int(config["samples"]), int(config["jk"]))
    return {e: {"gain": g.tolist(), "se": se.tolist(), "top": int(top)}
            for e, (g, se, top) in scored.items()}


def _settings(args: argparse.Namespace, point: dict) -> list[tuple[str, int, int]]:
    samples = int(point.get("samples", args.samples))
    out = [(f"S{samples}", samples, 100)]
    if args.reference_samples:
        out.append((f"S{args.reference_samples}", args.reference_samples,
                    args.reference_samples))
    return out


def run(args: argparse.Namespace) -> dict:
    if min(args.seeds, args.samples, args.parts, args.repeats) < 1 or args.reference_samples < 0:
        raise ValueError("seeds, samples, parts and repeats must be >= 1 (reference samples >= 0)")
    if args.seeds < 2:
        raise ValueError("the spread across seeds needs --seeds >= 2")
    started = time.perf_counter()
    all_cases = cases()
    n_cases = len(all_cases)
    seeds = [args.seed * 1000 + s for s in range(args.seeds)]

    def trials_at(point: dict) -> list[tuple[dict, int]]:
        # a grid point's trials are its own (the runner keeps one sweep's trials distinct),
        # so each point has its exact values and its reference setting again
        tag = {"point": dict(point)} if point else {}
        out: list[tuple[dict, int]] = [({"kind": "exact", "case": c, **tag}, 0)
                                       for c in range(n_cases)]
        for _tag, samples, jk in _settings(args, point):
            out += [({"kind": "score", "case": c, "samples": samples, "jk": jk, **tag}, s)
                    for c in range(n_cases) for s in seeds]
        return out

    def aggregate(point: dict, outcomes: list[runner.Outcome], folder: Path) -> dict:
        if len(outcomes) != len(trials_at(point)):
            raise ValueError(f"{len(trials_at(point)) - len(outcomes)} trials failed: every case "
                             f"and seed is needed for the figures")
        rows = iter(o.rows for o in outcomes)
        exact = [np.asarray(next(rows)["exact"]) for _ in range(n_cases)]
        raw: dict = {"cases": [c[0] for c in all_cases], "exact": [e.tolist() for e in exact]}
        figures: dict[str, float] = {}
        settings = _settings(args, point)
        for tag, _samples, _jk in settings:
            per_case = [[next(rows) for _ in seeds] for _ in range(n_cases)]
            for e in ESTIMATORS:
                got = [np.array([r[e]["gain"] for r in rs]) for rs in per_case]
                ses = [np.array([r[e]["se"] for r in rs]) for rs in per_case]
                tops = [np.array([r[e]["top"] for r in rs]) for rs in per_case]
                for key, v in _figures(exact, got, ses, tops).items():
                    figures[f"{e}/{tag}/{key}"] = v
                raw[f"{e}/{tag}"] = [g.tolist() for g in got]
        figures["exact/min"] = round(float(min(e.min() for e in exact)), 4)
        figures["exact/max"] = round(float(max(e.max() for e in exact)), 4)
        figures["cases"] = n_cases
        figures.update(_timing(args.parts, args.repeats, args.seed))
        plots = [_plot(folder / "mi_vs_exact.png", exact, raw, settings[0][0])]
        cfg = {"seeds": args.seeds, "samples": settings[0][1],
               "reference_samples": args.reference_samples, "J": 100, "K": 100, "alpha": 1.0,
               "fixed_rates": FIXED.as_array().tolist(), "parts": args.parts,
               "repeats": args.repeats, "seed": args.seed}
        return summary("mi", cfg, {}, figures, plots, started, folder, raw)

    spec = {"seeds": args.seeds, "samples": args.samples,
            "reference_samples": args.reference_samples, "seed": args.seed}
    return runner.sweep(args, experiment="mi", ref="benchmarks.mi:trial", spec=spec,
                        params=GRID, trials_at=trials_at, aggregate=aggregate, out=args.out)


def _plot(path: Path, exact: list[np.ndarray], raw: dict, tag: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(ESTIMATORS), figsize=(10, 4.5), dpi=110, sharey=True)
    top = max(e.max() for e in exact) * 1.3
    for ax, est in zip(axes, ESTIMATORS, strict=True):
        for ex, g in zip(exact, raw[f"{est}/{tag}"], strict=True):
            g = np.asarray(g)
            ax.errorbar(ex, g.mean(axis=0), yerr=g.std(axis=0, ddof=1), fmt="o", ms=3,
                        alpha=0.7)
        ax.plot([1e-3, top], [1e-3, top], "k--", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1e-2)
        ax.set_xlabel("exact MI (nats)")
        ax.set_title(f"{est}, {tag}: mean and spread over seeds")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("estimate (nats)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return str(path)
