"""`nudge bench pipeline`: van Hoof et al. (2014) Sec. IV-B in simulation, from pixels.

N scenes of four touching catalogue objects ("cluster4"), P pushes each, with the real
perception (`robots.episodes.segmentation.SimEpisode`: rendering, fused cloud, parts, SIFT,
RANSAC) and the episode's planned pushes, the ones the dashboard executes. `--policy random`
(the paper's protocol, the default) pushes a random reachable part; `--policy mi` the part the
dashboard would propose: `core.segmentation.belief.belief` with the session's seed streams
(the scene's seed is the session's), so a session on the same scene and seed approves the
same pushes. The log grows as a session's does (`InteractionLog.extend`), and the gibbs
curve is what a session's `/quality` reports (`core.segmentation.belief.prefix_coassignment`
with the scene's seed). The same logs are scored after every push by pairwise and rigid; an "oracle" column
feeds the sampler the simulator's true movement of every born part instead of the tracker's,
which shows what perception costs. Tracker figures against the simulator's truth: false and
missed movement, loss rate and loss durations (the paper's Table I), part purity and drift of
part centres. Seconds per push split into render / perceive (cloud, segments, SIFT, RANSAC) /
plan (push planning and reachability of every part) / push (physics) / infer (sampling).

A trial is one scene (`trial`, run by `benchmarks.runner` on local processes or Ray): scene s
has the seed 1000 * seed + s, which is its session's seed, its episode's and its belief
streams' root; its random pushes and its oracle's sampler draw from
`SeedSequence(scene seed).spawn(2)`. `--grid` sweeps the run's settings and any scalar tracker
setting (`--grid radius=0.04,0.06 move_rotation=0,10`). `--stop-below X` stops a scene when
no push of the dashboard's ranking is expected to gain more than X nats
(`core.segmentation.policy.stop_decision`: each gain plus two standard errors) and reports
the quality there and the pushes saved. `--prior FILE` (a `nudge.visual-prior/1` file, such as
the `visual_prior.json` that `nudge bench visual` learns on its own training scenes) puts
the spatial clue into the gibbs column and the mi policy's ranking, as a session made with
that prior has it; pairwise, rigid and the oracle stay blind.

Writes quality.png, tracker.png, results.json and the logs (interaction-log JSON, replayable
with `nudge segment`) into --out (one folder per grid point).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import runner, scene_files
from core.parts.tracker import TrackerConfig
from core.provenance import code_version
from core.segmentation import belief as beliefs
from core.segmentation.baselines import pairwise, rigid
from core.segmentation.gibbs import GibbsConfig, ShapePrior, VisualPrior, sample_posterior
from core.segmentation.interaction_log import UNSEEN, InteractionLog
from core.segmentation.policy import RankedPush, stop_decision
from core.segmentation.quality import fowlkes_mallows
from core.segmentation.visual import load_prior, prior_from_dict, prior_to_dict


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", type=int, default=15)
    parser.add_argument("--pushes", type=int, default=15)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--samples", type=int, default=200, help="Gibbs samples per posterior")
    parser.add_argument("--radius", type=float, default=0.06, help="part radius, metres")
    parser.add_argument("--plain", action="store_true",
                        help="the paper's plain ball parts (no surface segments)")
    parser.add_argument("--tracker", action="append", default=[], metavar="KEY=VALUE",
                        help="override a tracker setting (core.parts.tracker.TrackerConfig), "
                             "e.g. --tracker segment_fit=false --tracker model_steps=3")
    parser.add_argument("--scene", default="cluster4")
    scene_files.add_argument(parser)
    parser.add_argument("--policy", choices=["random", "mi"], default="random",
                        help="random pushes (Sec. IV-B) or the dashboard's proposals (mi)")
    parser.add_argument("--prior", default=None, metavar="FILE",
                        help="a visual prior (nudge.visual-prior/1, e.g. from nudge bench "
                             "visual): gibbs samples with the spatial clue, as a session "
                             "made with that prior does (the oracle stays blind)")
    parser.add_argument("--stop-below", type=float, default=None, metavar="NATS",
                        help="stop a scene's pushes when no push is expected to gain more "
                             "than this (gain + 2 se; reports the pushes saved)")
    parser.add_argument("--out", default="bench-out/pipeline")
    runner.add_arguments(parser, _grid_params())


def _override(cfg: TrackerConfig, items: list[str]) -> TrackerConfig:
    """`cfg` with KEY=VALUE overrides of its scalar fields (ValueError for a bad one)."""
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in TrackerConfig.__dataclass_fields__ or key == "segments":
            raise ValueError(f"--tracker {item!r}: expected KEY=VALUE with KEY a tracker "
                             "setting (not segments)")
        kind = type(getattr(cfg, key))
        try:
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                value: Any = text.lower() in ("true", "1")
            elif key == "grid" and text.lower() == "none":
                value = None
            else:
                value = (int if kind is int else float)(text)
        except ValueError:
            raise ValueError(f"--tracker {item!r}: {text!r} is not a valid "
                             f"{kind.__name__}") from None
        changes[key] = value
    return dataclasses.replace(cfg, **changes)


def _quality(log: InteractionLog, method: str, samples: int, rng: np.random.Generator,
             seed: int, visual: VisualPrior | ShapePrior | None = None
             ) -> tuple[list[float], float]:
    """Fowlkes-Mallows after every prefix; gibbs as a session with root seed `seed` reports it
    (its posterior streams, with the session's spatial clue `visual`), the oracle with `rng`."""
    out, secs = [], 0.0
    labels = {i: v for i, v in enumerate(log.ground_truth or ()) if v is not None}
    for t in range(log.n_steps + 1):
        pre = log.prefix(t)
        t0 = time.perf_counter()
        if method == "gibbs":
            C, _ = beliefs.prefix_coassignment(log, seed, samples, t, visual=visual)
            secs += time.perf_counter() - t0
            fm = beliefs.fowlkes_mallows_at(C, labels, log.born_by(t))
            out.append(float("nan") if fm is None else fm)
            continue
        if method == "oracle":
            C = sample_posterior(pre, GibbsConfig(n_samples=samples), rng).coassignment()
        elif method == "pairwise":
            C = pairwise(pre)
        else:
            C = rigid(pre)
        secs += time.perf_counter() - t0
        out.append(fowlkes_mallows(C, list(log.ground_truth), mask=log.born_by(t)))
    return out, secs / max(1, log.n_steps + 1)


def _loss_runs(lost: np.ndarray) -> list[int]:
    """Lengths of runs of consecutive lost steps per part, (T, N) bool."""
    runs = []
    for j in range(lost.shape[1]):
        k = 0
        for v in lost[:, j]:
            if v:
                k += 1
            elif k:
                runs.append(k)
                k = 0
        if k:
            runs.append(k)
    return runs


#: the streams of a scene's random pushes and of the oracle's sampler: SeedSequence(scene
#: seed).spawn(2), so that a scene depends on its own seed alone (a trial of its own)
STREAM_POLICY, STREAM_ORACLE = 0, 1
METHODS = ("gibbs", "pairwise", "rigid", "oracle")


def _grid_params() -> dict[str, Any]:
    """What --grid may sweep: the run's settings and every scalar tracker setting."""
    params: dict[str, Any] = {"samples": int, "pushes": int, "policy": _policy, "scene": str,
                              "plain": runner.parse_bool, "stop_below": float}
    for key in TrackerConfig.__dataclass_fields__:
        if key in ("segments", "grid"):
            continue
        kind = type(getattr(TrackerConfig(), key))
        params[key] = runner.parse_bool if kind is bool else kind
    return params


def _policy(text: str) -> str:
    if text not in ("random", "mi"):
        raise ValueError("random or mi")
    return text


def _tracker(args: argparse.Namespace, point: dict[str, Any]) -> TrackerConfig:
    """The tracker settings of a grid point: --radius / --plain / --tracker, then the point's
    tracker settings."""
    plain = point.get("plain", args.plain)
    radius = point.get("radius", args.radius)
    cfg = TrackerConfig(radius=radius, segments=None) if plain else TrackerConfig(radius=radius)
    cfg = _override(cfg, getattr(args, "tracker", []) or [])
    fields = {k: v for k, v in point.items() if k in TrackerConfig.__dataclass_fields__}
    return dataclasses.replace(cfg, **fields)


def _prior(args: argparse.Namespace) -> dict[str, Any] | None:
    """The parameters of `--prior` (None without it); ValueError naming the file if bad."""
    path = getattr(args, "prior", None)
    return None if path is None else prior_to_dict(load_prior(path))


def _settings(args: argparse.Namespace, point: dict[str, Any]) -> dict[str, Any]:
    """A trial's config at a grid point: every setting that changes a scene's result."""
    st = {"scene": point.get("scene", args.scene), "pushes": point.get("pushes", args.pushes),
          "samples": point.get("samples", args.samples),
          "policy": point.get("policy", args.policy),
          "stop_below": point.get("stop_below", getattr(args, "stop_below", None)),
          "tracker": _tracker(args, point).to_dict()}
    prior = _prior(args)
    if prior is not None:  # only then: the trials of runs without a clue keep their keys
        st["prior"] = prior
    if st["pushes"] < 1 or st["samples"] < 1 or not st["tracker"]["radius"] > 0:
        raise ValueError("scenes, pushes, samples and radius must be positive")
    if st["stop_below"] is not None and not st["stop_below"] >= 0:
        raise ValueError("--stop-below must be >= 0 nats")
    return st


def trial(config: dict[str, Any], seed: int) -> dict[str, Any]:
    """One scene: `config` as `_settings` makes it, `seed` the scene's (= the session's) seed.

    Rows: tracker counts against the simulator, stage timings per push, loss runs, purity,
    drift, the logs (interaction-log JSON, tracker's and oracle's) and the quality of every
    method after 0..pushes pushes (None when no push was made); with `stop_below`, where the
    scene stopped and the best gain there."""
    from robots.episodes.segmentation import SimEpisode

    pushes, samples, policy = int(config["pushes"]), int(config["samples"]), config["policy"]
    stop_below = config.get("stop_below")
    visual = prior_from_dict(config["prior"]) if config.get("prior") else None
    tracker_cfg = TrackerConfig.from_dict(config["tracker"])
    streams = np.random.SeedSequence(seed).spawn(2)
    policy_rng = np.random.default_rng(streams[STREAM_POLICY])
    sampler_rng = np.random.default_rng(streams[STREAM_ORACLE])
    stage: dict[str, list[float]] = {"render": [], "perceive": [], "plan": [], "push": [],
                                     "infer": [], "select": []}
    counts = {"false": 0, "still_seen": 0, "missed": 0, "moved_seen": 0, "lost": 0,
              "tracked": 0, "refused": 0}
    rows: dict[str, Any] = {"stage": stage, "counts": counts, "runs": [], "quality": None,
                            "logs": None, "stopped_at": None, "gain_at_stop": None,
                            "bound_at_stop": None}
    ep = SimEpisode(config["scene"], seed, tracker=tracker_cfg)
    try:
        first = ep.reset()
        log = InteractionLog(first.n_parts, np.zeros(0, np.int64),
                             np.zeros((0, first.n_parts), np.int8), positions=first.positions)
        oracle: list[np.ndarray] = []
        for _ in range(pushes):
            view = ep.parts()
            born = log.born_by(log.n_steps)
            cand = [i for i in range(log.n_parts) if born[i] and view.plans[i] is not None]
            if not cand:
                break
            b = None
            if policy == "mi" or stop_below is not None:
                t0 = time.perf_counter()
                b = beliefs.belief(log, seed, samples, cand, visual=visual, found=view.found)
                stage["select"].append(time.perf_counter() - t0)
            if stop_below is not None and b is not None:
                # the dashboard's ranking, each gain with its standard error, judged as the
                # dashboard's stopping rule judges it
                ranked = [RankedPush(p, g, b.gain_se.get(p, 0.0)) for p, g in b.gains]
                decision = stop_decision(ranked, stop_below)
                if decision.done:
                    rows["stopped_at"], rows["gain_at_stop"] = log.n_steps, decision.gain
                    rows["bound_at_stop"] = decision.bound
                    break
            part = b.gains[0][0] if policy == "mi" else int(policy_rng.choice(cand))
            try:
                res = ep.push(view.plans[part])
            except ValueError:
                counts["refused"] += 1
                continue
            log = log.extend(res.action, res.observed, res.n_parts, res.positions)
            o = log.observed[-1]
            tm = np.full(log.n_parts, UNSEEN, np.int8)
            tm[: len(ep.true_moved)] = ep.true_moved.astype(np.int8)
            born_now = log.born == log.n_steps
            tm[born_now] = UNSEEN
            known = np.asarray(ep._truth["links"])[: log.n_parts] >= 0
            tm[~known] = UNSEEN
            oracle.append(tm)
            for k in ("render", "perceive", "plan", "push"):
                stage[k].append(ep.timings.get(k, 0.0))
            old = ~born_now & known
            seen = old & (o >= 0)
            still = seen & (tm == 0)
            moved = seen & (tm == 1)
            counts["still_seen"] += int(still.sum())
            counts["false"] += int((o[still] == 1).sum())
            counts["moved_seen"] += int(moved.sum())
            counts["missed"] += int((o[moved] == 0).sum())
            counts["tracked"] += int(old.sum())
            counts["lost"] += int((old & (o < 0)).sum())
        report = ep.truth_report()
        rows["n_parts"] = int(ep.tracker.n_parts)
        rows["pushes_done"] = int(log.n_steps)
        rows["purity"] = [float(x) for x in
                          np.asarray(ep._truth["purity"])[~np.isnan(ep._truth["purity"])]]
        ok = ~np.isnan(report["drift"])
        d = report["drift"][ok]
        rows["drift_share"] = float(np.mean(d > 0.03)) if len(d) else float("nan")
        # Parts found in the final observation (by a fit, or carried with their surface's
        # fit): where the tracker says they are. The others are lost; their centre is
        # where they were last seen, so their drift is the object's motion since.
        found = ep.tracker.found[ok]
        rows["lost_end"] = float(np.mean(~found)) if len(d) else float("nan")
        d_found = d[found]
        rows["drift_found"] = float(np.mean(d_found > 0.03)) if len(d_found) else float("nan")
        if log.n_steps == 0 and rows["stopped_at"] is None:
            return rows  # no push could be made: nothing to score
        gt = ep.ground_truth()
        prov = {"code_version": code_version(), "seed": seed, "scene": config["scene"],
                "policy": policy,
                "settings": {"part_radius": tracker_cfg.radius,
                             "movement_threshold": tracker_cfg.move_threshold,
                             "movement_rotation_deg": tracker_cfg.move_rotation,
                             "samples": samples, "segments": tracker_cfg.segments is not None,
                             "camera": [ep.robot.config.camera.width,
                                        ep.robot.config.camera.height],
                             "views": len(ep.robot.config.views),
                             "renderer": "pybullet TinyRenderer"}}
        n = log.n_parts
        log = dataclasses.replace(log.with_ground_truth(gt[:n]), provenance=prov)
        orows = np.full((log.n_steps, n), UNSEEN, np.int8)
        for t, r in enumerate(oracle):
            orows[t, : len(r)] = r
        olog = dataclasses.replace(log, observed=orows, provenance={**prov, "oracle": True})
        lost = (log.observed == UNSEEN) & (np.arange(log.n_steps)[:, None] >= log.born)
        rows["runs"] = _loss_runs(lost)
        rows["logs"] = {"log": log.to_json(), "oracle": olog.to_json()}
        quality = {}
        for m in METHODS:
            q, secs = _quality(olog if m == "oracle" else log, m, samples, sampler_rng, seed,
                               visual)
            quality[m] = q + [q[-1]] * (pushes + 1 - len(q))
            if m == "gibbs":
                stage["infer"].append(secs)
        rows["quality"] = quality
        return rows
    finally:
        ep.close()


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.scenes < 1:
        raise ValueError("scenes, pushes, samples and radius must be positive")
    base = _settings(args, {})
    out = Path(args.out)
    t_start = time.perf_counter()
    params = _grid_params()

    files = scene_files.scene_files(args)

    def trials_at(point: dict[str, Any]) -> list[tuple[dict[str, Any], int]]:
        st = _settings(args, point)
        if files:
            return scene_files.scene_trials(files, st, args.seed)
        return [(st, args.seed * 1000 + s) for s in range(args.scenes)]

    def aggregate(point: dict[str, Any], outcomes: list[runner.Outcome], folder: Path
                  ) -> dict[str, Any]:
        return _aggregate(args, _settings(args, point), outcomes, folder, t_start)

    spec = {"scenes": len(files) or args.scenes, "seed": args.seed, **base,
            **({"scene_files": [str(f) for f in files]} if files else {})}
    return runner.sweep(args, experiment="pipeline", ref="benchmarks.pipeline:trial", spec=spec,
                        params=params, trials_at=trials_at, aggregate=aggregate, out=out)


def _aggregate(args: argparse.Namespace, st: dict[str, Any], outcomes: list[runner.Outcome],
               out: Path, t_start: float) -> dict[str, Any]:
    """The summary of one grid point's scenes (in scene order), with its plots and files."""
    (out / "logs").mkdir(parents=True, exist_ok=True)
    version = code_version()
    pushes = st["pushes"]
    curves: dict[str, list[list[float]]] = {m: [] for m in METHODS}
    stage: dict[str, list[float]] = {"render": [], "perceive": [], "plan": [], "push": [],
                                     "infer": [], "select": []}
    counts = {"false": 0, "still_seen": 0, "missed": 0, "moved_seen": 0, "lost": 0,
              "tracked": 0, "refused": 0}
    runs: list[int] = []
    purity: list[float] = []
    drift_share, drift_found, lost_end, n_parts = [], [], [], []
    done, stopped, gibbs_at_stop, gains_at_stop = [], [], [], []
    for o in outcomes:
        r = o.rows
        s = o.trial.seed - args.seed * 1000
        for k in stage:
            stage[k] += r["stage"][k]
        for k in counts:
            counts[k] += r["counts"][k]
        runs += r["runs"]
        purity += r["purity"]
        drift_share.append(r["drift_share"])
        drift_found.append(r["drift_found"])
        lost_end.append(r["lost_end"])
        n_parts.append(r["n_parts"])
        done.append(r["pushes_done"])
        stopped.append(r["stopped_at"] is not None)
        if r["gain_at_stop"] is not None:
            gains_at_stop.append(r["gain_at_stop"])
        if r["logs"] is not None:
            (out / "logs" / f"scene_{s:02d}.json").write_text(json.dumps(r["logs"]["log"]),
                                                              encoding="utf-8")
            (out / "logs" / f"scene_{s:02d}_oracle.json").write_text(
                json.dumps(r["logs"]["oracle"]), encoding="utf-8")
        if r["quality"] is not None:
            for m in METHODS:
                curves[m].append(r["quality"][m])
            gibbs_at_stop.append(r["quality"]["gibbs"][r["pushes_done"]])
    summary_curves = {}
    for m, qs in curves.items():
        a = np.asarray(qs, float)
        if a.size == 0:
            continue
        se = a.std(axis=0, ddof=1) / np.sqrt(len(a)) if len(a) > 1 else np.zeros(a.shape[1])
        summary_curves[m] = {"mean": np.nanmean(a, axis=0).round(4).tolist(),
                             "se": np.nan_to_num(se).round(4).tolist()}

    def reach(m: str) -> float | None:
        if m not in summary_curves:
            return None
        hit = [i for i, v in enumerate(summary_curves[m]["mean"]) if v >= 0.85]
        return hit[0] if hit else None

    mean = {k: float(np.mean(v)) if v else 0.0 for k, v in stage.items()}
    hist = np.bincount(np.asarray(runs, int), minlength=6)[1:] if runs else np.zeros(5, int)
    figures = {
        "seconds_per_push": round(sum(mean.values()), 3),
        **{f"seconds_{k}": round(v, 3) for k, v in mean.items()},
        "false_movement": round(counts["false"] / max(1, counts["still_seen"]), 4),
        "missed_movement": round(counts["missed"] / max(1, counts["moved_seen"]), 4),
        "lost_rate": round(counts["lost"] / max(1, counts["tracked"]), 4),
        "purity_ge_90": round(float(np.mean(np.asarray(purity) >= 0.9)), 4) if purity else None,
        "drift_gt_3cm_final": round(float(np.nanmean(drift_share)), 4) if drift_share else None,
        "drift_gt_3cm_final_found": (round(float(np.nanmean(drift_found)), 4) if drift_found
                                     else None),
        "lost_at_end": round(float(np.nanmean(lost_end)), 4) if lost_end else None,
        "parts_mean": round(float(np.mean(n_parts)), 1) if n_parts else 0,
        "refused_pushes": counts["refused"],
        "loss_runs_1_2_3_4_5plus": [int(x) for x in hist[:4]] + [int(hist[4:].sum())],
        **{f"pushes_to_085_{m}": reach(m) for m in METHODS},
    }
    if st["stop_below"] is not None:
        # pushes saved against the full budget; quality where each scene stopped (or ended)
        saved = [pushes - d for d in done]
        figures.update({
            "stop_below_nats": st["stop_below"],
            "stop_scenes_stopped": int(sum(stopped)),
            "stop_pushes_done_mean": round(float(np.mean(done)), 3),
            "stop_pushes_saved_mean": round(float(np.mean(saved)), 3),
            "stop_pushes_saved_share": round(float(np.sum(saved)) / (pushes * len(done)), 4),
            "stop_quality_gibbs": (round(float(np.nanmean(gibbs_at_stop)), 4) if gibbs_at_stop
                                   else None),
            "stop_gain_at_stop_mean": (round(float(np.mean(gains_at_stop)), 4) if gains_at_stop
                                       else None),
        })
    plots = _plots(out, summary_curves, figures)
    tracker_cfg = TrackerConfig.from_dict(st["tracker"])
    config = {"scenes": len(outcomes), "pushes": pushes, "seed": args.seed,
              "policy": st["policy"], "samples": st["samples"], "radius": tracker_cfg.radius,
              "scene": st["scene"], "segments": tracker_cfg.segments is not None,
              "code_version": version, "tracker": st["tracker"]}
    if st["stop_below"] is not None:
        config["stop_below"] = st["stop_below"]
    if st.get("prior") is not None:
        config["visual_prior"] = st["prior"]
    if args.scene_file:
        config["scene"] = "scene files"
        config["scene_files"] = [Path(o.trial.config["scene"]).name for o in outcomes]
    result = {
        "experiment": "pipeline",
        "config": config,
        "curves": summary_curves,
        "figures": figures,
        "plots": plots,
        "seconds": round(time.perf_counter() - t_start, 1),
    }
    (out / "results.json").write_text(json.dumps({**result, "raw": curves}), encoding="utf-8")
    return result


def _plots(out: Path, curves: dict[str, Any], figures: dict[str, Any]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for m, c in curves.items():
        x = np.arange(len(c["mean"]))
        mu, se = np.asarray(c["mean"]), np.asarray(c["se"])
        ax.plot(x, mu, label=m, ls="--" if m == "oracle" else "-")
        ax.fill_between(x, mu - se, mu + se, alpha=0.2)
    ax.axhline(0.85, color="grey", lw=0.5)
    ax.set_xlabel("pushes")
    ax.set_ylabel("Fowlkes-Mallows")
    ax.set_ylim(0, 1)
    ax.legend()
    ax.set_title("segmentation from pixels (simulation)")
    fig.tight_layout()
    p1 = out / "quality.png"
    fig.savefig(p1, dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3))
    keys = ["false_movement", "missed_movement", "lost_rate", "drift_gt_3cm_final"]
    vals = [figures[k] or 0.0 for k in keys]
    ax.bar(range(len(keys)), vals)
    ax.set_xticks(range(len(keys)), ["false mv", "missed mv", "lost", "drift>3cm"])
    ax.set_ylim(0, 1)
    ax.set_title(f"tracker (purity>=0.9: {figures['purity_ge_90']})")
    fig.tight_layout()
    p2 = out / "tracker.png"
    fig.savefig(p2, dpi=120)
    plt.close(fig)
    return [str(p1), str(p2)]
