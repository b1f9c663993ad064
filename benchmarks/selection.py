"""`nudge bench selection`: pushes chosen by mutual information go where the uncertainty is
(van Hoof et al. 2014, Sec. IV-C, Fig. 13).

Each trial: five objects, two of them out of reach; ten random pushes; an operator move puts
the two within reach (not a push: nothing is logged); then five pushes chosen by mutual
information, and, from the same saved state, five random ones. The rates are fixed to MAP
values estimated beforehand on separate scenes, as the paper does for fast selection.

Curves (index = pushes done): `mi` and `random` quality (Fowlkes-Mallows), identical for the
first ten; `mi/on_new` and `random/on_new`: the share of trials whose k-th push of the last
five went to a newly introduced object. Figures: the share of the last five pushes on the new
objects per policy, the final qualities, and the seconds per MI selection.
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
from core.segmentation.gibbs import GibbsConfig, sample_posterior

POLICIES = ("mi", "random")
N_IN_REACH = 3  # objects 3 and 4 start out of reach


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--random-pushes", type=int, default=10)
    parser.add_argument("--selected-pushes", type=int, default=5)
    parser.add_argument("--calibration-scenes", type=int, default=5)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--world", choices=["sim", "synthetic"], default="sim")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/selection"))


def run(args: argparse.Namespace) -> dict:
    if min(args.trials, args.random_pushes, args.selected_pushes, args.calibration_scenes,
           args.samples) < 1:
        raise ValueError("trials, pushes, calibration scenes and samples must be >= 1")
    started = time.perf_counter()
    cal_ss, *trial_ss = np.random.SeedSequence(args.seed).spawn(args.trials + 1)
    horizon = args.random_pushes + args.selected_pushes
    with tqdm(total=args.calibration_scenes, desc="MAP rates", unit="scene") as bar:
        rates = calibrate_rates(args.world, args.calibration_scenes, 15, cal_ss, bar)
    config = GibbsConfig(n_samples=args.samples, fixed_rates=rates)
    q = {p: np.zeros((args.trials, horizon + 1)) for p in POLICIES}
    on_new = {p: np.zeros((args.trials, args.selected_pushes)) for p in POLICIES}
    select_s = []
    no_push = 0
    bar = tqdm(total=args.trials * (args.random_pushes + 2 * args.selected_pushes),
               desc="pushes", unit="push")
    for trial, ss in enumerate(trial_ss):
        world_ss, rng_ss = ss.spawn(2)
        rng = np.random.default_rng(rng_ss)
        world = make_world(args.world, "cluster3_far2", world_ss, horizon)
        try:
            prefix = [quality(world.log(), sample_posterior(world.log(), config, rng).coassignment())]
            for _ in range(args.random_pushes):
                part, _ = choose("random", world, None, rng)
                if part is not None:  # else every object is out of reach: the log stands
                    world.push(part)
                log = world.log()
                prefix.append(quality(log, sample_posterior(log, config, rng).coassignment()))
                bar.update(1)
            world.operator_move()
            saved = world.save()
            for policy in POLICIES:
                world.restore(saved)
                q[policy][trial, : len(prefix)] = prefix
                # the posterior of the current log: judged for quality and, for MI, ranked on
                post, sample_s = None, 0.0
                for k in range(args.selected_pushes):
                    log = world.log()
                    t0 = time.perf_counter()
                    if policy == "mi" and post is None:  # after the operator move: new parts
                        post = sample_posterior(log, config, rng)
                        sample_s = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    part, _ = choose(policy, world, post, rng)
                    if policy == "mi":
                        select_s.append(sample_s + time.perf_counter() - t0)
                    if part is None:
                        no_push += 1
                        on_new[policy][trial, k] = np.nan
                    else:
                        on_new[policy][trial, k] = log.ground_truth[part] >= N_IN_REACH
                        world.push(part)
                    log = world.log()
                    t0 = time.perf_counter()
                    post = sample_posterior(log, config, rng)
                    sample_s = time.perf_counter() - t0
                    q[policy][trial, args.random_pushes + 1 + k] = quality(log, post.coassignment())
                    bar.update(1)
        finally:
            world.close()
    bar.close()
    curves = {p: curve(q[p]) for p in POLICIES}
    curves.update({f"{p}/on_new": curve(on_new[p]) for p in POLICIES})
    figures = {
        **{f"{p}/share_on_new": round(float(np.nanmean(on_new[p])), 3) for p in POLICIES},
        "selections_with_nothing_in_reach": no_push,
        **{f"{p}/final_quality": curves[p]["mean"][-1] for p in POLICIES},
        "mi_beats_random_at_end": bool(curves["mi"]["mean"][-1] > curves["random"]["mean"][-1]),
        "seconds_per_mi_selection": round(float(np.median(select_s)), 3),
        "map_rates": [round(float(x), 4) for x in rates.as_array()],
    }
    plots = [
        plot_curves(args.out / "selection_quality.png", {p: curves[p] for p in POLICIES},
                    xlabel="pushes", ylabel="Fowlkes-Mallows", ylim=(0, 1.02),
                    title=f"operator move after {args.random_pushes} random pushes"),
        plot_curves(args.out / "selection_on_new.png",
                    {p: curves[f"{p}/on_new"] for p in POLICIES},
                    xlabel="push after the operator move", ylabel="share on new objects",
                    ylim=(0, 1.02), title="where the selected pushes go"),
    ]
    cfg = {"trials": args.trials, "random_pushes": args.random_pushes,
           "selected_pushes": args.selected_pushes, "world": args.world, "seed": args.seed,
           "samples": args.samples, "J": 100, "K": 100, "alpha": config.alpha,
           "calibration_scenes": args.calibration_scenes}
    raw = {"quality": {p: q[p].tolist() for p in POLICIES},
           "on_new": {p: on_new[p].tolist() for p in POLICIES}}
    return summary("selection", cfg, curves, figures, plots, started, args.out, raw)
