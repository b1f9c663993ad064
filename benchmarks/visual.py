"""`nudge bench visual`: static visual clues (spatial compactness) with the movement model
(van Hoof et al. 2014, Sec. IV-D, Figs. 14-16).

sigma and v are learned by maximising the marginal likelihood on `--train-scenes` separate
labelled scenes (their first observation); with `--clue shape` the per-object clue
(`core.segmentation.gibbs.ShapePrior`: each object its own covariance) is learned instead.
Then, with and without the clue:
(a) `--random-scenes` scenes of a cluster of four, random pushes, both models on the same
    logs (curves `random/blind`, `random/visual`);
(b) `--mi-trials` trials of a cluster of three and one isolated object, pushes chosen by
    mutual information under each model from the same start (curves `mi/blind`,
    `mi/visual`, and `mi/blind/on_isolated`, `mi/visual/on_isolated`: the share of trials
    whose k-th push went to the isolated object; the paper: with the clue it is avoided at
    first).
The rates are fixed to MAP values estimated beforehand on separate scenes, as the paper does.
With `--weigh-pushes P` (default 0: the clue at full weight, as the paper) the training
scenes are also pushed P times at random and the weight of the clue's log-likelihood is chosen
on those labelled sessions (`core.segmentation.visual.calibrate_weight`; not in the paper).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.report import curve, plot_curves, summary
from benchmarks.worlds import calibrate_rates, choose, make_world
from core.segmentation.api import quality
from core.segmentation.gibbs import GibbsConfig, ShapePrior, VisualPrior, sample_posterior
from core.segmentation.policy import random_push
from core.segmentation.visual import (
    WEIGHTS,
    calibrate_weight,
    centred_xy,
    learn_prior,
    learn_shape_prior,
    save_prior,
)

MODELS = ("blind", "visual")
ISOLATED = 3  # object 3 of cluster3_isolated1 stands apart


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--train-scenes", type=int, default=20)
    parser.add_argument("--random-scenes", type=int, default=10)
    parser.add_argument("--random-pushes", type=int, default=15)
    parser.add_argument("--mi-trials", type=int, default=12)
    parser.add_argument("--mi-pushes", type=int, default=10)
    parser.add_argument("--calibration-scenes", type=int, default=5)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--world", choices=["sim", "synthetic"], default="sim")
    parser.add_argument("--clue", choices=["compact", "shape"], default="compact",
                        help="compact: the paper's one sigma for all objects; shape: each "
                             "object its own covariance (normal-inverse-Wishart)")
    parser.add_argument("--weigh-pushes", type=int, default=0,
                        help="push each training scene this often at random and weigh the "
                             "clue on those sessions (0: full weight, as the paper)")
    parser.add_argument("--sampler-runs", type=int, default=1,
                        help="score each log by the mean quality of this many independent "
                             "posteriors (MI pushes follow the first)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/visual"))


def learn(kind: str, n: int, seed_seq: np.random.SeedSequence, bar: tqdm,
          clue: str = "compact", pushes: int = 0, push_seq: np.random.SeedSequence | None = None
          ) -> tuple[VisualPrior | ShapePrior, list]:
    """The clue learned on the first observation of `n` labelled scenes, and (with `pushes`)
    the logs of the same scenes after that many random pushes, for weighing the clue."""
    scenes, logs = [], []
    push_ss = (push_seq or np.random.SeedSequence(0)).spawn(n)
    for ss, pss in zip(seed_seq.spawn(n), push_ss, strict=True):
        world = make_world(kind, "cluster4", ss, max(pushes, 15))
        try:
            log = world.log()
            scenes.append((centred_xy(log.positions), list(log.ground_truth)))
            rng = np.random.default_rng(pss)
            for _ in range(pushes):
                cand = world.candidates()
                if len(cand) == 0:
                    break
                world.push(random_push(cand, rng))
            if pushes:
                logs.append(world.log())
        finally:
            world.close()
        bar.update(1)
    return (learn_prior(scenes) if clue == "compact" else learn_shape_prior(scenes)), logs


def _quality(log, post, runs: int, config: GibbsConfig, rng: np.random.Generator,
             visual) -> float:
    """Quality of `post`, averaged with `runs` - 1 further independent posteriors of the same
    log (one posterior per push makes single scenes jump by up to 0.1 between pushes)."""
    qs = [quality(log, post.coassignment())]
    for _ in range(runs - 1):
        qs.append(quality(log, sample_posterior(log, config, rng, visual=visual).coassignment()))
    return float(np.mean(qs))


def run(args: argparse.Namespace) -> dict:
    if min(args.train_scenes, args.random_scenes, args.mi_trials, args.calibration_scenes,
           args.samples) < 1 or min(args.random_pushes, args.mi_pushes) < 0:
        raise ValueError("scene and trial counts and samples must be >= 1, pushes >= 0")
    started = time.perf_counter()
    clue = getattr(args, "clue", "compact")
    weigh = getattr(args, "weigh_pushes", 0) or 0
    runs = getattr(args, "sampler_runs", 1)
    runs = 1 if runs is None else runs
    if runs < 1:
        raise ValueError("--sampler-runs must be >= 1")
    if weigh < 0:
        raise ValueError("--weigh-pushes must be >= 0")
    # (the fifth stream is new: the first four are those of runs without weighing)
    train_ss, cal_ss, rand_ss, mi_ss, weigh_ss = np.random.SeedSequence(args.seed).spawn(5)
    with tqdm(total=args.train_scenes + args.calibration_scenes, desc="learning",
              unit="scene") as bar:
        prior, train_logs = learn(args.world, args.train_scenes, train_ss, bar, clue, weigh,
                                  weigh_ss)
        rates = calibrate_rates(args.world, args.calibration_scenes, 15, cal_ss, bar)
    weight_scores: dict[float, float] = {}
    if weigh:
        with tqdm(total=len(WEIGHTS) * len(train_logs), desc="weighing the clue",
                  unit="session") as bar:
            prior, weight_scores = calibrate_weight(
                prior, train_logs, np.random.default_rng(weigh_ss.spawn(1)[0]),
                config=GibbsConfig(n_samples=args.samples, fixed_rates=rates), progress=bar)
    args.out.mkdir(parents=True, exist_ok=True)
    save_prior(prior, args.out / "visual_prior.json", scenes=args.train_scenes,
               world=args.world)
    if isinstance(prior, VisualPrior):
        learned = {"sigma_m2": prior.sigma, "v_m2": prior.v}
    else:
        learned = {"shape_k0": prior.k0, "shape_nu0": prior.nu0, "shape_psi_m2": prior.psi}
    learned["clue_weight"] = prior.weight
    if weight_scores:
        learned["weight_pair_log_score"] = {str(w): round(v, 4) for w, v in weight_scores.items()}
    config = GibbsConfig(n_samples=args.samples, fixed_rates=rates)
    visual_of = {"blind": None, "visual": prior}

    q_rand = {m: np.zeros((args.random_scenes, args.random_pushes + 1)) for m in MODELS}
    for s, ss in enumerate(tqdm(rand_ss.spawn(args.random_scenes), desc="(a) random pushes",
                                unit="scene")):
        world_ss, rng_ss = ss.spawn(2)
        rng = np.random.default_rng(rng_ss)
        world = make_world(args.world, "cluster4", world_ss, max(args.random_pushes, 1))
        try:
            for t in range(args.random_pushes + 1):
                part = choose("random", world, None, rng)[0] if t else None
                if part is not None:
                    world.push(part)
                log = world.log()
                for m in MODELS:
                    post = sample_posterior(log, config, rng, visual=visual_of[m])
                    q_rand[m][s, t] = _quality(log, post, runs, config, rng, visual_of[m])
        finally:
            world.close()

    q_mi = {m: np.zeros((args.mi_trials, args.mi_pushes + 1)) for m in MODELS}
    iso = {m: np.zeros((args.mi_trials, args.mi_pushes)) for m in MODELS}
    bar = tqdm(total=args.mi_trials * len(MODELS) * args.mi_pushes, desc="(b) MI pushes",
               unit="push")
    for trial, ss in enumerate(mi_ss.spawn(args.mi_trials)):
        world_ss, rng_ss = ss.spawn(2)
        rng = np.random.default_rng(rng_ss)
        world = make_world(args.world, "cluster3_isolated1", world_ss, max(args.mi_pushes, 1))
        try:
            saved = world.save()
            for m in MODELS:
                world.restore(saved)
                for t in range(args.mi_pushes + 1):
                    log = world.log()
                    post = sample_posterior(log, config, rng, visual=visual_of[m])
                    q_mi[m][trial, t] = _quality(log, post, runs, config, rng, visual_of[m])
                    if t == args.mi_pushes:
                        break
                    part, _ = choose("mi", world, post, rng)
                    if part is None:  # nothing within reach any more: the log stands
                        iso[m][trial, t] = np.nan
                    else:
                        iso[m][trial, t] = log.ground_truth[part] == ISOLATED
                        world.push(part)
                    bar.update(1)
        finally:
            world.close()
    bar.close()

    curves = {f"random/{m}": curve(q_rand[m]) for m in MODELS}
    curves.update({f"mi/{m}": curve(q_mi[m]) for m in MODELS})
    curves.update({f"mi/{m}/on_isolated": curve(iso[m]) for m in MODELS})
    blind, vis = np.array(curves["random/blind"]["mean"]), np.array(curves["random/visual"]["mean"])
    figures = {
        **learned, "clue": clue, "train_scenes": args.train_scenes,
        "random/quality_before_push/blind": float(blind[0]),
        "random/quality_before_push/visual": float(vis[0]),
        "random/visual_at_or_above_blind_every_push": bool(np.all(vis >= blind - 1e-9)),
        "mi/visual_at_or_above_blind_every_push": bool(np.all(
            np.array(curves["mi/visual"]["mean"]) >= np.array(curves["mi/blind"]["mean"]) - 1e-9)),
        **{f"mi/{m}/share_on_isolated_first5": round(float(np.nanmean(iso[m][:, :5])), 3)
           for m in MODELS},
        "map_rates": [round(float(x), 4) for x in rates.as_array()],
    }
    plots = [
        plot_curves(args.out / "visual_random.png",
                    {m: curves[f"random/{m}"] for m in MODELS}, xlabel="pushes",
                    ylabel="Fowlkes-Mallows", ylim=(0, 1.02),
                    title="cluster of four, random pushes (Fig. 14)"),
        plot_curves(args.out / "visual_mi.png", {m: curves[f"mi/{m}"] for m in MODELS},
                    xlabel="pushes", ylabel="Fowlkes-Mallows", ylim=(0, 1.02),
                    title="three + one isolated, MI pushes (Fig. 15)"),
        plot_curves(args.out / "visual_isolated.png",
                    {m: curves[f"mi/{m}/on_isolated"] for m in MODELS}, xlabel="push",
                    ylabel="share on the isolated object", ylim=(0, 1.02),
                    title="pushes at the isolated object (Fig. 16)"),
    ]
    cfg = {"world": args.world, "clue": clue, "seed": args.seed, "train_scenes": args.train_scenes,
           "random_scenes": args.random_scenes, "random_pushes": args.random_pushes,
           "mi_trials": args.mi_trials, "mi_pushes": args.mi_pushes, "samples": args.samples,
           "calibration_scenes": args.calibration_scenes, "weigh_pushes": weigh,
           "sampler_runs": runs, "J": 100, "K": 100, "alpha": 1.0}
    raw = {"random": {m: q_rand[m].tolist() for m in MODELS},
           "mi": {m: q_mi[m].tolist() for m in MODELS},
           "on_isolated": {m: iso[m].tolist() for m in MODELS}}
    return summary("visual", cfg, curves, figures, plots, started, args.out, raw)
