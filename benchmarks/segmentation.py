"""`nudge bench segmentation`: quality per push on synthetic scenes (the paper's Fig. 10).

Scenes of four touching objects (`core.segmentation.synthetic`: co-movement, ~1% tracker false
positives, losses at the rates of Table I), random pushes; after every push the Fowlkes-Mallows
quality (Eq. 4) of gibbs, pairwise and rigid, each from the same log prefix.

A trial is one scene (`trial`): scene s of root seed `seed` draws from the stream
`SeedSequence(seed).spawn(scenes)[s]`, so it depends on (s, seed) alone and runs anywhere
(`benchmarks.runner`); `--grid` sweeps objects, samples and alpha.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import runner
from benchmarks.report import curve, plot_curves, summary
from core.segmentation.api import segment
from core.segmentation.gibbs import GibbsConfig
from core.segmentation.policy import random_push
from core.segmentation.synthetic import SyntheticConfig, SyntheticScene

METHODS = ("gibbs", "pairwise", "rigid")

#: what --grid may sweep
GRID = {"objects": int, "samples": int, "alpha": float}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", type=int, default=15)
    parser.add_argument("--pushes", type=int, default=15)
    parser.add_argument("--objects", type=int, default=4)
    parser.add_argument("--samples", type=int, default=400)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/segmentation"))
    runner.add_arguments(parser, GRID)


def pushes_to_reach(curve_row: np.ndarray, level: float) -> float:
    """The first push count at which the quality reaches `level` (inf if never)."""
    hit = np.flatnonzero(curve_row >= level)
    return float(hit[0]) if len(hit) else float("inf")


def trial(config: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """Scene `config["scene"]` of root seed `seed`: its part count and the quality of every
    method after 0..pushes random pushes ({"n_parts", "quality": {method: [pushes + 1]}})."""
    s, pushes = int(config["scene"]), int(config["pushes"])
    gibbs = GibbsConfig(n_samples=int(config["samples"]), alpha=float(config["alpha"]))
    scene_cfg = SyntheticConfig(n_objects=int(config["objects"]), horizon=max(pushes, 1))
    stream = np.random.SeedSequence(seed, spawn_key=(s,))  # = SeedSequence(seed).spawn(n)[s]
    scene_rng, policy_rng, sampler_rng = (np.random.default_rng(x) for x in stream.spawn(3))
    scene = SyntheticScene(scene_cfg, scene_rng)
    quality: dict[str, list[float]] = {m: [] for m in METHODS}
    for t in range(pushes + 1):
        if t:
            scene.push(random_push(scene.candidates(), policy_rng))
        log = scene.log()
        for m in METHODS:
            res = segment(log, m, rng=sampler_rng, config=gibbs, with_mutual_information=False)
            quality[m].append(float(res.fowlkes_mallows))
    return {"n_parts": int(scene.n_parts), "quality": quality}


def _settings(args: argparse.Namespace, point: Mapping[str, Any]) -> dict[str, Any]:
    return {"pushes": args.pushes, "objects": point.get("objects", args.objects),
            "samples": point.get("samples", args.samples),
            "alpha": point.get("alpha", GibbsConfig().alpha)}


def run(args: argparse.Namespace) -> dict:
    if args.scenes < 1 or args.pushes < 0 or args.samples < 1:
        raise ValueError("need --scenes >= 1, --pushes >= 0, --samples >= 1")
    started = time.perf_counter()

    def trials_at(point: Mapping[str, Any]) -> list[tuple[dict[str, Any], int]]:
        base = _settings(args, point)
        if base["objects"] < 1 or base["samples"] < 1 or not base["alpha"] > 0:
            raise ValueError("--grid: objects and samples must be >= 1, alpha > 0")
        return [({**base, "scene": s}, args.seed) for s in range(args.scenes)]

    def aggregate(point: Mapping[str, Any], outcomes: list[runner.Outcome], out: Path) -> dict:
        st = _settings(args, point)
        scenes = len(outcomes)
        quality = {m: np.array([o.rows["quality"][m] for o in outcomes], float)
                   for m in METHODS}
        n_parts = [o.rows["n_parts"] for o in outcomes]
        curves = {m: curve(q) for m, q in quality.items()}
        reach = {m: [pushes_to_reach(quality[m][s], 0.85) for s in range(scenes)]
                 for m in METHODS}
        figures: dict[str, float | None] = {}
        for m in METHODS:
            med = float(np.median(reach[m]))
            figures[f"{m}/median_pushes_to_0.85"] = med if np.isfinite(med) else None
            figures[f"{m}/final_quality"] = curves[m]["mean"][-1]
        later = range(5, args.pushes + 1)
        figures["gibbs_beats_baselines_from_push_5"] = bool(all(
            curves["gibbs"]["mean"][t] > max(curves["pairwise"]["mean"][t],
                                             curves["rigid"]["mean"][t])
            for t in later
        ))
        figures["mean_parts_per_scene"] = float(np.mean(n_parts))
        plots = [plot_curves(
            out / "quality.png", curves, xlabel="pushes", ylabel="Fowlkes-Mallows",
            title=f"{scenes} synthetic scenes of {st['objects']} objects, random pushes",
            ylim=(0, 1.02),
        )]
        scene_cfg = SyntheticConfig(n_objects=st["objects"], horizon=max(args.pushes, 1))
        cfg = {"scenes": scenes, "pushes": args.pushes, "objects": st["objects"],
               "samples": st["samples"], "seed": args.seed, "alpha": st["alpha"],
               "scene": {"p_contact": scene_cfg.p_contact, "p_false": scene_cfg.p_false,
                         "losses": "Table I"}}
        raw = {m: q.tolist() for m, q in quality.items()}
        return summary("segmentation", cfg, curves, figures, plots, started, out, raw)

    spec = {"scenes": args.scenes, **_settings(args, {}), "seed": args.seed}
    return runner.sweep(args, experiment="segmentation", ref="benchmarks.segmentation:trial",
                        spec=spec, params=GRID, trials_at=trials_at, aggregate=aggregate,
                        out=Path(args.out))
