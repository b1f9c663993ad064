"""`nudge bench speed`: the sampler's and the mutual information's speed, on one core.

Figures (medians over `--repeats` runs in one process, after a warm-up that compiles):
- `sweeps_per_s/N{n}_T{t}`: Gibbs sweeps per second (one chain, burn-in excluded from nothing:
  the chain's whole run divided by its sweeps);
- `thinned100_ms/N{n}_T{t}`: wall time for 100 samples thinned by the integrated
  autocorrelation time of the log joint, with the default chains, burn-in and pilot included;
- `mi_ms/N{n}_T{t}`: mutual information of every part as a candidate, J = K = 100;
- `mi_abs_error_tiny`: |MI - exact| on tiny enumerable problems (max and mean).
numba runs single-threaded; the kernels release the GIL.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.report import summary
from core.segmentation.exact import exact_mutual_information
from core.segmentation.gibbs import GibbsConfig, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.mutual_information import mutual_information
from core.segmentation.policy import random_push
from core.segmentation.synthetic import SyntheticConfig, SyntheticScene


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", default="50,100,200", help="numbers of parts")
    parser.add_argument("--steps", default="15,50", help="numbers of pushes")
    parser.add_argument("--mi-sizes", default="50,100")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--tiny", type=int, default=6, help="tiny problems for the MI check")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/speed"))


def scene_log(n_parts: int, n_steps: int, rng: np.random.Generator) -> InteractionLog:
    """A synthetic log of about n_parts parts (5 per object, clusters of 4 objects)."""
    n_obj = max(1, n_parts // 5)
    cfg = SyntheticConfig(n_objects=n_obj, n_clusters=max(1, n_obj // 4),
                          parts_per_object=(5, 5), horizon=max(n_steps, 1))
    scene = SyntheticScene(cfg, rng)
    for _ in range(n_steps):
        scene.push(random_push(scene.candidates(), rng))
    return scene.log()


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def _tiny_log(rng: np.random.Generator) -> InteractionLog:
    n = int(rng.integers(3, 6))
    t = int(rng.integers(1, 4))
    obs = rng.integers(0, 2, size=(t, n))
    actions = rng.integers(0, n, size=t)
    return InteractionLog(n, actions, obs)


def run(args: argparse.Namespace) -> dict:
    started = time.perf_counter()
    sizes = [int(x) for x in args.sizes.split(",")]
    steps = [int(x) for x in args.steps.split(",")]
    mi_sizes = [int(x) for x in args.mi_sizes.split(",")]
    if args.repeats < 1 or min(sizes + steps + mi_sizes) < 1:
        raise ValueError("sizes, steps and repeats must be positive")
    rng = np.random.default_rng(args.seed)
    warm = scene_log(10, 3, rng)
    sample_posterior(warm, GibbsConfig(n_samples=10, n_chains=1, burn_in=5), rng)
    figures: dict[str, float] = {}
    jobs = [(n, t) for n in sizes for t in steps]
    for n, t in tqdm(jobs, desc="sampler", unit="size"):
        log = scene_log(n, t, rng)
        sweeps = 1000
        cfg = GibbsConfig(n_samples=sweeps, n_chains=1, burn_in=0, thin=1)
        ms = _median_ms(lambda log=log, cfg=cfg: sample_posterior(log, cfg, rng), args.repeats)
        figures[f"sweeps_per_s/N{n}_T{t}"] = round(sweeps / (ms / 1e3))
        thinned = GibbsConfig(n_samples=100)
        figures[f"thinned100_ms/N{n}_T{t}"] = round(
            _median_ms(lambda log=log, cfg=thinned: sample_posterior(log, cfg, rng), args.repeats),
            1)
        figures[f"thin/N{n}_T{t}"] = sample_posterior(log, thinned, rng).thin
    for n in tqdm(mi_sizes, desc="mutual information", unit="size"):
        log = scene_log(n, 15, rng)
        post = sample_posterior(log, GibbsConfig(n_samples=100), rng)
        cand = np.arange(log.n_parts)
        mutual_information(post, cand[:2], rng)
        figures[f"mi_ms/N{n}_T15"] = round(_median_ms(
            lambda post=post, cand=cand: mutual_information(post, cand, rng, n_obs=100, n_seg=100),
            args.repeats), 1)
    errors = []
    for _ in tqdm(range(args.tiny), desc="MI vs exact", unit="case"):
        log = _tiny_log(rng)
        post = sample_posterior(log, GibbsConfig(n_samples=4000), rng)
        for c in range(log.n_parts):
            est = mutual_information(post, [c], rng, n_obs=4000, n_seg=4000)[0]
            errors.append(abs(est - exact_mutual_information(log, c)))
    figures["mi_abs_error_tiny/max"] = round(float(np.max(errors)), 4)
    figures["mi_abs_error_tiny/mean"] = round(float(np.mean(errors)), 4)
    figures["cpu_count"] = os.cpu_count() or 0
    cfg = {"sizes": sizes, "steps": steps, "mi_sizes": mi_sizes, "repeats": args.repeats,
           "seed": args.seed, "J": 100, "K": 100, "alpha": 1.0}
    return summary("speed", cfg, {}, figures, [], started, args.out)
