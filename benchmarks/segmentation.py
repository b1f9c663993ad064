"""`nudge bench segmentation`: quality per push on synthetic scenes (the paper's Fig. 10).

Scenes of four touching objects (`core.segmentation.synthetic`: co-movement, ~1% tracker false
positives, losses at the rates of Table I), random pushes; after every push the Fowlkes-Mallows
quality (Eq. 4) of gibbs, pairwise and rigid, each from the same log prefix.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.report import curve, plot_curves, summary
from core.segmentation.api import segment
from core.segmentation.gibbs import GibbsConfig
from core.segmentation.policy import random_push
from core.segmentation.synthetic import SyntheticConfig, SyntheticScene

METHODS = ("gibbs", "pairwise", "rigid")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", type=int, default=15)
    parser.add_argument("--pushes", type=int, default=15)
    parser.add_argument("--objects", type=int, default=4)
    parser.add_argument("--samples", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/segmentation"))


def pushes_to_reach(curve_row: np.ndarray, level: float) -> float:
    """The first push count at which the quality reaches `level` (inf if never)."""
    hit = np.flatnonzero(curve_row >= level)
    return float(hit[0]) if len(hit) else float("inf")


def run(args: argparse.Namespace) -> dict:
    if args.scenes < 1 or args.pushes < 0 or args.samples < 1:
        raise ValueError("need --scenes >= 1, --pushes >= 0, --samples >= 1")
    started = time.perf_counter()
    config = GibbsConfig(n_samples=args.samples)
    scene_cfg = SyntheticConfig(n_objects=args.objects, horizon=max(args.pushes, 1))
    streams = np.random.SeedSequence(args.seed).spawn(args.scenes)
    quality = {m: np.zeros((args.scenes, args.pushes + 1)) for m in METHODS}
    n_parts = []
    for s in tqdm(range(args.scenes), desc="scenes", unit="scene"):
        scene_rng, policy_rng, sampler_rng = (np.random.default_rng(x) for x in streams[s].spawn(3))
        scene = SyntheticScene(scene_cfg, scene_rng)
        n_parts.append(scene.n_parts)
        for t in range(args.pushes + 1):
            if t:
                scene.push(random_push(scene.candidates(), policy_rng))
            log = scene.log()
            for m in METHODS:
                res = segment(log, m, rng=sampler_rng, config=config, with_mutual_information=False)
                quality[m][s, t] = res.fowlkes_mallows
    curves = {m: curve(q) for m, q in quality.items()}
    reach = {m: [pushes_to_reach(quality[m][s], 0.85) for s in range(args.scenes)] for m in METHODS}
    figures: dict[str, float | None] = {}
    for m in METHODS:
        med = float(np.median(reach[m]))
        figures[f"{m}/median_pushes_to_0.85"] = med if np.isfinite(med) else None
        figures[f"{m}/final_quality"] = curves[m]["mean"][-1]
    later = range(5, args.pushes + 1)
    figures["gibbs_beats_baselines_from_push_5"] = bool(all(
        curves["gibbs"]["mean"][t] > max(curves["pairwise"]["mean"][t], curves["rigid"]["mean"][t])
        for t in later
    ))
    figures["mean_parts_per_scene"] = float(np.mean(n_parts))
    plots = [plot_curves(
        args.out / "quality.png", curves, xlabel="pushes", ylabel="Fowlkes-Mallows",
        title=f"{args.scenes} synthetic scenes of {args.objects} objects, random pushes",
        ylim=(0, 1.02),
    )]
    cfg = {"scenes": args.scenes, "pushes": args.pushes, "objects": args.objects,
           "samples": args.samples, "seed": args.seed, "alpha": config.alpha,
           "scene": {"p_contact": scene_cfg.p_contact, "p_false": scene_cfg.p_false,
                     "losses": "Table I"}}
    raw = {m: q.tolist() for m, q in quality.items()}
    return summary("segmentation", cfg, curves, figures, plots, started, args.out, raw)
