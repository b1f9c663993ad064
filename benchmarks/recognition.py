"""`nudge bench recognition`: active in-hand recognition (Browatzki et al., Sec. VI, Fig. 7-12).

Every object of the set is taught once (the library is cached under --cache), then for each
object `--trials` recognition trials per method are run from a random start viewpoint and a
random grasp turn (both shared by all methods in a trial, so methods are compared on the same
starts). Methods:

- planned: the variance criterion (Eq. 21-22), the paper's planned trials;
- entropy: the expected-entropy criterion (Eq. 16-20);
- random: viewpoints drawn uniformly on the reachable region;
- planned-paper, random-paper: the same with the paper's resampling (by the current view,
  weights kept) instead of the standard bootstrap filter;
- knn1 / knn (k = 3) / knn5: vision-only k-nearest-neighbour matching on the views of the
  random trials, the views combined as independent evidence (no proprioception).

Likelihood calibration (`--calibration cell`, the default): `--calibration-views` held-out
views per object are rendered with a random grasp (cached beside the library), and each
object's map gets a per-cell likelihood scale from their distances (see
`core.recognition.calibration`); `object` gives one scale per object, `none` the single
library-wide sigma of earlier runs.

Curves (index 0 = the first view, before any rotation): "<method>/accuracy" (the most probable
object is the true one) and "<method>/entropy" (nats); a trial that stopped (H < 0.1) keeps
its last values. Figures: accuracy at iterations 3, 5, 10, 15, accuracy per object after 10
iterations, single-view kNN accuracy, iterations used, calibration (share of runs stopped at
H < 0.1 and right among them; mean P(true) and mean confidence against accuracy; a
reliability table), viewpoint-control error, and timings (medians of repeated calls: a filter
step, one planning pass over the 9 x 14 raster; with their 90th percentiles and the load
average, as the machine may be shared).

A trial (`trial`, run by `benchmarks.runner` on local processes or Ray) is one (object,
trial number) for every method: its start, grasp turn and noise come from stream
i x trials + j of the root seed, its robot's controller from the last stream, and each
worker reads the library from the cache once. The viewpoint-control error is measured on a
fresh robot from its home pose.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from benchmarks import runner
from core.recognition import particle_filter as pf
from core.recognition.background import remove_background
from core.recognition.calibration import heldout_distances, normalising_dims, scale_map, with_scale
from core.recognition.exploration import ExplorationConfig
from core.recognition.features import FeatureConfig, view_features
from core.recognition.planners import PlannerConfig, PlanningMaps, _scores
from core.recognition.recogniser import Recogniser, RecognitionConfig
from core.recognition.view_map import ViewMaps
from robots.inhand import (
    InHandConfig,
    InHandRobot,
    learned_calibration,
    learned_library,
    viewpoint_errors,
)
from robots.object_set_file import is_object_set_file, load_object_set
from robots.recognition_objects import object_set, set_label

METHODS = {
    "planned": ("variance", "bootstrap"),
    "entropy": ("entropy", "bootstrap"),
    "random": ("random", "bootstrap"),
    "planned-paper": ("variance", "paper"),
    "random-paper": ("random", "paper"),
}
KNN_K = {"knn1": 1, "knn": 3, "knn5": 5}
#: --phog: the shape descriptor (`core.recognition.features.phog`): Bosch et al.'s (Canny edge
#: pixels, L = 2: 1 + 4 + 16 cells), every object pixel over 1 + 4 cells, or over 1 + 4 + 16
PHOG = {"bosch": FeatureConfig(phog_levels=3, phog_edges="canny"),
        "sobel": FeatureConfig(phog_levels=2, phog_edges="sobel"),
        "sobel-pyramid": FeatureConfig(phog_levels=3, phog_edges="sobel")}


def _default_cache() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nudge" / "recognition"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--objects", default="cups",
                        help="object set: cups, boxes, or a set file (nudge.object-set/1, .json)")
    parser.add_argument("--trials", type=int, default=10, help="trials per object and method")
    parser.add_argument("--iterations", type=int, default=15, help="rotations per trial at most")
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"comma-separated subset of {', '.join(METHODS)}")
    parser.add_argument("--particles", type=int, default=75, help="particles per object")
    parser.add_argument("--grasp-jitter", type=float, default=10.0,
                        help="the object is turned in the hand by up to this many degrees (unknown)")
    parser.add_argument("--max-frames", type=int, default=320, help="frames per object when teaching")
    parser.add_argument("--outside-sigmas", type=float, default=6.0,
                        help="likelihood cap: a view costs a hypothesis at most this many sigmas")
    parser.add_argument("--sigma-scale", type=float, default=1.5,
                        help="likelihood scale: this times the quantile below")
    parser.add_argument("--sigma-quantile", type=float, default=0.5,
                        help="likelihood scale: this quantile of held-out view-to-map distances")
    parser.add_argument("--calibration", choices=["none", "object", "cell"], default="cell",
                        help="per-region likelihood scale from held-out views: none, per object, "
                             "or per object and view-sphere cell")
    parser.add_argument("--calibration-views", type=int, default=120,
                        help="held-out views per object rendered for the calibration (cached)")
    parser.add_argument("--calibration-neighbours", type=int, default=30,
                        help="held-out views averaged per map cell for the per-cell scale")
    parser.add_argument("--calibration-floor", type=float, default=1.0,
                        help="the per-region scale never goes below this")
    parser.add_argument("--calibration-cap", type=float, default=4.0,
                        help="the per-region scale never goes above this")
    parser.add_argument("--sigma-source", choices=["heldout", "calibration"], default="heldout",
                        help="the held-out views the likelihood scale's quantile is taken of: those "
                             "kept while teaching, or the rendered calibration views")
    parser.add_argument("--scale-dims", default="auto",
                        help="D of the likelihood's normaliser -D log s of the per-cell scale s: "
                             "auto (E[d^2] / sigma^2 of the calibration views), or a number "
                             "(0: unnormalised)")
    parser.add_argument("--phog", choices=sorted(PHOG), default="sobel",
                        help="the shape descriptor: bosch (Canny edge pixels, 1+4+16 cells), "
                             "sobel (every object pixel, 1+4 cells), sobel-pyramid (1+4+16)")
    parser.add_argument("--variance-unlearned", choices=["outside", "drop", "extrapolate"],
                        default="outside",
                        help="the variance criterion's hypotheses outside their object's learned "
                             "region: at the filter's outside distance, left out, or with the "
                             "maps' extrapolated features")
    parser.set_defaults(objects_digest="")
    parser.add_argument("--planner-temperature", type=float, default=1.0,
                        help="the expected-entropy planner divides the filter's log-likelihood by this")
    parser.add_argument("--timing-reps", type=int, default=200,
                        help="filter steps timed (planning passes: a tenth / a fortieth of it)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="bench-out/recognition", help="plots and raw results")
    parser.add_argument("--cache", default=None, help="learned libraries (default ~/.cache/nudge/recognition)")
    runner.add_arguments(parser, GRID)


def _check(args: argparse.Namespace) -> list[str]:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ValueError(f"unknown method(s) {', '.join(bad) or '(none)'}; choose from {', '.join(METHODS)}")
    if args.trials < 1 or args.iterations < 0 or args.particles < 5 or args.max_frames < 2:
        raise ValueError("need --trials >= 1, --iterations >= 0, --particles >= 5, --max-frames >= 2")
    if args.grasp_jitter < 0:
        raise ValueError("--grasp-jitter must be non-negative")
    if args.sigma_scale <= 0 or not 0 <= args.sigma_quantile <= 1 or args.outside_sigmas <= 0:
        raise ValueError("need --sigma-scale > 0, --sigma-quantile in [0, 1], --outside-sigmas > 0")
    if args.calibration_views < 1 or args.calibration_neighbours < 1 or not 0 < args.calibration_floor <= args.calibration_cap:
        raise ValueError("need --calibration-views >= 1 and 0 < --calibration-floor <= --calibration-cap")
    if args.scale_dims != "auto":
        try:
            ok = float(args.scale_dims) >= 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"--scale-dims must be auto or a number >= 0, got {args.scale_dims!r}")
    if args.phog not in PHOG:
        raise ValueError(f"--phog must be one of {', '.join(sorted(PHOG))}")
    if args.variance_unlearned not in ("outside", "drop", "extrapolate"):
        raise ValueError("--variance-unlearned must be outside, drop or extrapolate")
    object_set(args.objects)  # a bad set file: one line naming the field
    return methods


def _planner(criterion: str, temperature: float = 1.0) -> PlannerConfig:
    """The planners as benchmarked: the 9 x 14 raster refined to ~0.5 degrees (3 levels) for
    the variance criterion; 2 levels (~2 degrees) and 50 sampled observations for the
    expected entropy, whose passes cost ten times more."""
    if criterion == "entropy":
        return PlannerConfig(criterion="entropy", max_levels=2, n_observations=50, temperature=temperature)
    return PlannerConfig(criterion=criterion, max_levels=3, temperature=temperature)  # type: ignore[arg-type]


def _observe(robot: InHandRobot, target: np.ndarray, rng: np.random.Generator,
             features: FeatureConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    img, vp = robot.look(target)
    return view_features(*remove_background(img, rng), features or FeatureConfig()), vp


def _trial(robot: InHandRobot, rec: Recogniser, truth: int, start: np.ndarray,
           rng: np.random.Generator, iterations: int, features: FeatureConfig | None = None
           ) -> dict[str, Any]:
    """One recognition run; returns per-iteration records (padded after a stop)."""
    z, vp = _observe(robot, start, rng, features)
    rec.start(rng, z, vp)
    views = [z]
    while not rec.done and rec.iterations < iterations:
        prop = rec.propose(rng)
        z, vp = _observe(robot, prop.viewpoint, rng, features)
        rec.observe(rng, vp, z)
        views.append(z)
    probs = [it.probabilities for it in rec.history]
    ent = [it.entropy for it in rec.history]
    used = len(probs) - 1
    probs += [probs[-1]] * (iterations + 1 - len(probs))
    ent += [ent[-1]] * (iterations + 1 - len(ent))
    p = np.asarray(probs)
    return {
        "correct": (p.argmax(axis=1) == truth).astype(int).tolist(),
        "p_true": p[:, truth].tolist(),
        "p_max": p.max(axis=1).tolist(),
        "entropy": ent,
        "iterations_used": used,
        "viewpoints": [it.viewpoint.tolist() for it in rec.history],
        "views": views,
    }


def _curve(rows: list[list[float]]) -> dict[str, list[float]]:
    a = np.asarray(rows, float)
    se = a.std(axis=0, ddof=1) / np.sqrt(len(a)) if len(a) > 1 else np.zeros(a.shape[1])
    return {"mean": a.mean(axis=0).round(4).tolist(), "se": se.round(4).tolist()}


def _calibration(method: str, rows: list[dict[str, Any]], iterations: int) -> dict[str, Any]:
    """How far the filter's confidence can be trusted: the share of runs that stopped at
    H < 0.1 and how many of those were right; at iterations 3, 5, 10, 15 the mean P(true
    object), the mean confidence (P of the most probable object) and the accuracy (a
    calibrated filter has mean confidence = accuracy); and at the last iteration a
    reliability table (runs binned by confidence)."""
    out: dict[str, Any] = {}
    stopped = [r for r in rows if r["entropy"][r["iterations_used"]] < 0.1]
    out[f"{method}/stopped_share"] = round(len(stopped) / len(rows), 4)
    out[f"{method}/stopped_right"] = (round(float(np.mean([r["correct"][-1] for r in stopped])), 4)
                                      if stopped else None)
    for t in (3, 5, 10, 15):
        if t <= iterations:
            out[f"{method}/mean_p_true_at_{t}"] = round(float(np.mean([r["p_true"][t] for r in rows])), 4)
            out[f"{method}/mean_confidence_at_{t}"] = round(float(np.mean([r["p_max"][t] for r in rows])), 4)
    conf = np.array([r["p_max"][-1] for r in rows])
    right = np.array([r["correct"][-1] for r in rows])
    table = []
    for lo, hi in ((0.0, 0.5), (0.5, 0.8), (0.8, 0.95), (0.95, 0.99), (0.99, 1.0001)):
        sel = (conf >= lo) & (conf < hi)
        if sel.any():
            table.append({"confidence": [lo, min(hi, 1.0)], "runs": int(sel.sum()),
                          "mean_confidence": round(float(conf[sel].mean()), 4),
                          "accuracy": round(float(right[sel].mean()), 4)})
    out[f"{method}/reliability_final"] = table
    # Expected calibration error over those bins (|confidence - accuracy|, run-weighted).
    out[f"{method}/calibration_error_final"] = round(float(sum(
        b["runs"] * abs(b["mean_confidence"] - b["accuracy"]) for b in table) / len(rows)), 4)
    return out


def _timings(maps: ViewMaps, pmaps: PlanningMaps, fcfg: pf.FilterConfig, rng: np.random.Generator,
             reps: int = 200) -> dict[str, float]:
    """Milliseconds, the median of repeated single calls (so that a burst of load on a shared
    machine does not count): a filter step with 12 objects x 75 particles (maps tiled to 12
    objects if the set is smaller) over `reps` steps, and one pass over the 9 x 14 raster per
    criterion (a tenth / a fortieth as many). The 90th percentiles and the load average are
    reported beside them: the machine may be busy."""
    k = maps.n_objects
    tile = int(np.ceil(12 / k))
    m12 = ViewMaps(maps.grid, np.concatenate([maps.features] * tile)[:12],
                   np.concatenate([maps.learned] * tile)[:12],
                   None if maps.scale is None else np.concatenate([maps.scale] * tile)[:12])
    cfg = pf.FilterConfig(particles_per_object=75, sigma=fcfg.sigma)
    z = m12.features[0, 10, 60]
    state, _ = pf.init(rng, z, m12, cfg)
    state, _ = pf.step(rng, state, np.array([1.0, -2.0]), z, m12, cfg)  # warm caches
    times = []
    for _ in range(max(1, reps)):
        t0 = time.perf_counter()
        state, _ = pf.step(rng, state, np.array([1.0, -2.0]), z, m12, cfg)
        times.append(time.perf_counter() - t0)
    out = {"filter_step_ms_12x75": round(float(np.median(times)) * 1e3, 3),
           "filter_step_ms_12x75_p90": round(float(np.quantile(times, 0.9)) * 1e3, 3),
           "filter_step_reps": len(times)}
    pm12 = PlanningMaps(m12, axes_of=pmaps)
    cells = RecognitionConfig().region.grid(9, 14)
    current = np.array([45.0, 200.0])
    for crit, reps_ in (("variance", max(1, reps // 10)), ("entropy", max(1, reps // 40))):
        pc = PlannerConfig(criterion=crit)  # type: ignore[arg-type]
        _scores(state, current, cells, pm12, cfg, pc)  # warm up (allocations, caches)
        times = []
        for _ in range(reps_):
            t0 = time.perf_counter()
            _scores(state, current, cells, pm12, cfg, pc)
            times.append(time.perf_counter() - t0)
        out[f"planning_pass_ms_{crit}"] = round(float(np.median(times)) * 1e3, 2)
        out[f"planning_pass_ms_{crit}_p90"] = round(float(np.quantile(times, 0.9)) * 1e3, 2)
        out[f"planning_pass_reps_{crit}"] = len(times)
    out["load_average_1min"] = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    out["cpu_count"] = os.cpu_count()
    return out


def _plots(out: Path, curves: dict[str, dict[str, list[float]]], per_object: dict[str, dict[str, float]],
           planned_vps: dict[str, list[list[float]]], names: list[str], set_name: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for quantity, fig_no in (("accuracy", "7/9"), ("entropy", "8/10")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for key, c in curves.items():
            method, q = key.rsplit("/", 1)
            if q != quantity or method in ("knn1", "knn5"):
                continue
            x = np.arange(len(c["mean"]))
            m, s = np.asarray(c["mean"]), np.asarray(c["se"])
            ax.plot(x, m, label=method)
            ax.fill_between(x, m - s, m + s, alpha=0.2)
        ax.set_xlabel("iteration")
        ax.set_ylabel(quantity + (" (nats)" if quantity == "entropy" else ""))
        ax.set_title(f"{set_name}: {quantity} per iteration (cf. Fig. {fig_no})")
        ax.legend(fontsize=8)
        p = out / f"{quantity}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(str(p))
    fig, ax = plt.subplots(figsize=(max(6, len(names) * 0.7), 4))
    methods = list(per_object)
    w = 0.8 / max(1, len(methods))
    for i, m in enumerate(methods):
        ax.bar(np.arange(len(names)) + i * w, [per_object[m][n] for n in names], w, label=m)
    ax.set_xticks(np.arange(len(names)) + 0.4 - w / 2)
    ax.set_xticklabels(names, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("accuracy after 10 iterations")
    ax.set_title(f"{set_name}: per object (cf. Fig. 11)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = out / "per_object.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(str(p))
    if planned_vps:
        cols = min(4, len(names))
        rows = int(np.ceil(len(names) / cols))
        fig, axs = plt.subplots(rows, cols, figsize=(3 * cols, 2.6 * rows), squeeze=False)
        for ax, n in zip(axs.ravel(), names, strict=False):
            v = np.asarray(planned_vps.get(n, []), float).reshape(-1, 3)
            if len(v):
                ax.scatter(v[:, 1], v[:, 0], s=4 + 3 * v[:, 2], alpha=0.5)
            ax.set_xlim(140, 270)
            ax.set_ylim(90, 0)
            ax.set_title(n, fontsize=8)
            ax.set_xlabel("azimuth", fontsize=7)
            ax.set_ylabel("elevation", fontsize=7)
        for ax in axs.ravel()[len(names):]:
            ax.axis("off")
        fig.suptitle("planned viewpoints, dot size = iteration (cf. Fig. 12)", fontsize=9)
        fig.tight_layout()
        p = out / "planned_viewpoints.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(str(p))
    return paths


#: what --grid may sweep
GRID = {"particles": int, "iterations": int, "grasp_jitter": float, "outside_sigmas": float,
        "sigma_scale": float, "sigma_quantile": float, "calibration": str,
        "planner_temperature": float, "scale_dims": str, "variance_unlearned": str, "phog": str,
        "calibration_neighbours": int, "calibration_cap": float, "calibration_floor": float}
#: the settings a trial depends on (besides its object, trial number and seed)
SETTINGS = ("objects", "trials", "iterations", "methods", "particles", "grasp_jitter",
            "max_frames", "outside_sigmas", "sigma_scale", "sigma_quantile", "calibration",
            "calibration_views", "calibration_neighbours", "calibration_floor",
            "calibration_cap", "sigma_source", "planner_temperature", "cache", "scale_dims",
            "variance_unlearned", "objects_digest", "phog")

#: per process: the library, maps and robot of a settings key, made once per worker (they
#: are read from the library cache) and reused by every trial of that key
_PREPARED: dict[str, dict[str, Any]] = {}


def run(args: argparse.Namespace) -> dict[str, Any]:
    methods = _check(args)
    # One BLAS/OpenMP thread: the work is many small products, which threads only slow
    # down (badly so on a busy machine).
    with threadpool_limits(1):
        return _run(args, methods)


def _settings(args: argparse.Namespace, point: Mapping[str, Any], methods: list[str]
              ) -> dict[str, Any]:
    st = {k: point.get(k, getattr(args, k)) for k in SETTINGS}
    st["methods"] = methods
    st["cache"] = str(Path(args.cache) if args.cache else _default_cache())
    # A set file's trials are stored under its content (models included), not its path.
    st["objects_digest"] = (load_object_set(st["objects"]).digest
                            if is_object_set_file(st["objects"]) else "")
    _check(argparse.Namespace(**{**vars(args), **{k: v for k, v in st.items()
                                                  if k not in ("methods", "cache")}}))
    return st


def _prepare(st: Mapping[str, Any], seed: int, progress: Any = None) -> dict[str, Any]:
    """The library (taught, or read from the cache), its maps with the likelihood scale and
    calibration, the kNN matcher, and the robot whose controller the trials share."""
    specs = object_set(st["objects"])
    robot_cfg = InHandConfig()
    explore_cfg = ExplorationConfig(max_frames=st["max_frames"], region=robot_cfg.region)
    t_teach = time.perf_counter()
    lib = learned_library(set_label(st["objects"]), specs, Path(st["cache"]), seed=seed,
                          robot_config=robot_cfg, exploration=explore_cfg,
                          progress=progress or (lambda name, n: None),
                          features=PHOG[st["phog"]])
    teach_s = time.perf_counter() - t_teach
    maps = lib.maps()
    prep_maps_unscaled = maps
    sigma = lib.calibrated_sigma(st["sigma_quantile"], st["sigma_scale"])
    calibration: dict[str, Any] = {}
    if st["calibration"] != "none" or st["sigma_source"] == "calibration":
        t_cal = time.perf_counter()
        views = learned_calibration(lib.folder, specs, st["calibration_views"],
                                    st["grasp_jitter"], seed, robot_cfg, lib.features)
        d_cal = np.concatenate(heldout_distances(maps, views))
        if st["sigma_source"] == "calibration":
            sigma = st["sigma_scale"] * float(np.quantile(d_cal, st["sigma_quantile"]))
        if st["calibration"] != "none":
            scale = scale_map(maps, views, k_nearest=st["calibration_neighbours"],
                              floor=st["calibration_floor"], cap=st["calibration_cap"],
                              per_object=st["calibration"] == "object")
            maps = with_scale(maps, scale)
            inside = maps.learned & (scale > 0)
            calibration = {"scale_median": round(float(np.median(scale[inside])), 3),
                           "scale_p90": round(float(np.quantile(scale[inside], 0.9)), 3),
                           "scale_max": round(float(scale.max()), 3)}
        calibration.update({"views": int(d_cal.size),
                            "distance_median": round(float(np.median(d_cal)), 4),
                            "seconds": round(time.perf_counter() - t_cal, 1)})
    scale_dims = 0.0
    if st["calibration"] != "none":
        scale_dims = (normalising_dims(prep_maps_unscaled, views, sigma) if st["scale_dims"] == "auto"
                      else float(st["scale_dims"]))
        calibration["scale_dims"] = round(scale_dims, 4)
    n_streams = len(specs) * st["trials"] + 1
    robot_seq = np.random.SeedSequence(seed, spawn_key=(n_streams - 1,))
    return {"specs": specs, "robot_cfg": robot_cfg, "lib": lib, "maps": maps,
            "pmaps": PlanningMaps(maps), "knn": lib.knn(), "sigma": sigma,
            "calibration": calibration, "teach_s": teach_s, "robot_seq": robot_seq,
            "scale_dims": scale_dims}


def trial(config: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """Trial `config["trial"]` of object `config["object"]` (its index in the set) for every
    method, from one start viewpoint and grasp turn: {"results": {method: record}, "knn":
    {name: {"correct", "entropy"}}} (the kNN on the views of the first method of
    "random", else the first method)."""
    st = {k: config[k] for k in SETTINGS}
    i, j = int(config["object"]), int(config["trial"])
    key = json.dumps([st, seed], sort_keys=True)
    if key not in _PREPARED:
        for old in _PREPARED.values():
            old["robot"].close()
        _PREPARED.clear()
        prep = _prepare(st, seed)
        prep["robot"] = InHandRobot(prep["robot_cfg"], np.random.default_rng(prep["robot_seq"]))
        # Every run starts from the same wrist joints: the controller's solution for a
        # viewpoint depends on the joints it starts from, so a run must not inherit where the
        # previous run (another method, another trial) left the wrist.
        prep["q_home"] = prep["robot"].q.copy()
        _PREPARED[key] = prep
    prep = _PREPARED[key]
    robot, robot_cfg, spec = prep["robot"], prep["robot_cfg"], prep["specs"][i]
    methods = list(st["methods"])
    iterations = int(st["iterations"])
    knn_source = "random" if "random" in methods else methods[0]
    stream = np.random.SeedSequence(seed, spawn_key=(i * st["trials"] + j,))
    s_setup, s_filter, s_noise = stream.spawn(3)
    setup_rng = np.random.default_rng(s_setup)
    start = robot_cfg.region.sample_uniform(setup_rng, 1)[0]
    grasp = float(setup_rng.uniform(-st["grasp_jitter"], st["grasp_jitter"]))
    results: dict[str, Any] = {}
    knn_rows: dict[str, dict[str, list]] = {}
    for m in methods:
        crit, resampling = METHODS[m]
        # The same streams for every method: the same start, grasp and noise.
        rng = np.random.default_rng(s_filter)
        robot.rng = np.random.default_rng(s_noise)
        robot.hold(spec, grasp)
        robot.set_joints(prep["q_home"])
        cfg = RecognitionConfig(
            filter=pf.FilterConfig(particles_per_object=st["particles"], sigma=prep["sigma"],
                                   outside_sigmas=st["outside_sigmas"],
                                   scale_dims=prep["scale_dims"],
                                   resampling=resampling, region=robot_cfg.region),
            planner=replace(_planner(crit, st["planner_temperature"]),
                            unlearned=st["variance_unlearned"]),
            region=robot_cfg.region, max_iterations=iterations)
        rec = Recogniser(prep["maps"], cfg, prep["pmaps"])
        r = _trial(robot, rec, i, start, rng, iterations, prep["lib"].features)
        views = r.pop("views")
        r.update(object=spec.name, trial=j, grasp_yaw_deg=grasp)
        results[m] = r
        if m == knn_source:
            for name, k in KNN_K.items():
                # The kNN sees the same views, but never stops early: pad by repeating the
                # last view's verdict.
                p = prep["knn"].sequence_probabilities(np.asarray(views), k)
                p = np.concatenate([p, np.repeat(p[-1:], iterations + 1 - len(p), axis=0)])
                knn_rows[name] = {"correct": (p.argmax(axis=1) == i).astype(int).tolist(),
                                  "entropy": [float(pf.entropy(x)) for x in p]}
    return {"results": results, "knn": knn_rows}


def _run(args: argparse.Namespace, methods: list[str]) -> dict[str, Any]:
    t_start = time.perf_counter()
    out = Path(args.out)
    base = _settings(args, {}, methods)
    grid = runner.parse_grid(getattr(args, "grid", []) or [], GRID)
    for values in runner.grid_points(grid):
        _settings(args, values, methods)
    names = [s.name for s in object_set(args.objects)]
    bar = tqdm(total=len(names), desc="teach", file=sys.stderr, leave=False)
    prepared = _prepare(base, args.seed, progress=lambda name, n: bar.update(1))
    bar.close()

    def trials_at(point: Mapping[str, Any]) -> list[tuple[dict[str, Any], int]]:
        st = _settings(args, point, methods)
        return [({**st, "object": i, "trial": j}, args.seed)
                for i in range(len(names)) for j in range(st["trials"])]

    def aggregate(point: Mapping[str, Any], outcomes: list[runner.Outcome], where: Path
                  ) -> dict[str, Any]:
        st = _settings(args, point, methods)
        prep = prepared if not point else _prepare(st, args.seed)
        return _aggregate(args, st, prep, names, outcomes, where, t_start)

    spec = {"seed": args.seed, **base}
    return runner.sweep(args, experiment="recognition", ref="benchmarks.recognition:trial",
                        spec=spec, params=GRID, trials_at=trials_at, aggregate=aggregate,
                        out=out)


def _aggregate(args: argparse.Namespace, st: Mapping[str, Any], prep: Mapping[str, Any],
               names: list[str], outcomes: list[runner.Outcome], out: Path, t_start: float
               ) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    methods = list(st["methods"])
    iterations = int(st["iterations"])
    results: dict[str, list[dict[str, Any]]] = {m: [] for m in methods}
    knn_rows: dict[str, dict[str, list]] = {k: {"correct": [], "entropy": []} for k in KNN_K}
    for o in outcomes:
        for m in methods:
            results[m].append(o.rows["results"][m])
        for name, rows in o.rows["knn"].items():
            knn_rows[name]["correct"].append(rows["correct"])
            knn_rows[name]["entropy"].append(rows["entropy"])
    knn_source = "random" if "random" in methods else methods[0]
    robot = InHandRobot(prep["robot_cfg"], np.random.default_rng(prep["robot_seq"]))
    try:
        vp_err = viewpoint_errors(robot, np.random.default_rng(prep["robot_seq"]), 200)
    finally:
        robot.close()
    maps, pmaps, sigma, lib = prep["maps"], prep["pmaps"], prep["sigma"], prep["lib"]
    timings = _timings(maps, pmaps, pf.FilterConfig(sigma=sigma),
                       np.random.default_rng(args.seed), args.timing_reps)

    curves: dict[str, dict[str, list[float]]] = {}
    figures: dict[str, Any] = {}
    per_object: dict[str, dict[str, float]] = {}
    at10 = min(10, iterations)
    for m, rows in results.items():
        curves[f"{m}/accuracy"] = _curve([r["correct"] for r in rows])
        curves[f"{m}/entropy"] = _curve([r["entropy"] for r in rows])
        curves[f"{m}/p_true"] = _curve([r["p_true"] for r in rows])
        acc = np.asarray(curves[f"{m}/accuracy"]["mean"])
        for t in (3, 5, 10, 15):
            if t <= iterations:
                figures[f"{m}/accuracy_at_{t}"] = float(acc[t])
        figures[f"{m}/mean_iterations"] = float(np.mean([r["iterations_used"] for r in rows]))
        figures.update(_calibration(m, rows, iterations))
        per_object[m] = {n: float(np.mean([r["correct"][at10] for r in rows if r["object"] == n]))
                         for n in names}
        for n in names:
            figures[f"{m}/accuracy_at_{at10}/{n}"] = per_object[m][n]
    for key, rows in knn_rows.items():
        if rows["correct"]:
            curves[f"{key}/accuracy"] = _curve(rows["correct"])
            curves[f"{key}/entropy"] = _curve(rows["entropy"])
            figures[f"{key}/single_view_accuracy"] = float(np.mean([c[0] for c in rows["correct"]]))
            if iterations >= at10:
                figures[f"{key}/accuracy_at_{at10}"] = float(np.mean([c[at10] for c in rows["correct"]]))
    if "planned" in results and "random" in results:
        a_p = np.asarray(curves["planned/accuracy"]["mean"])
        a_r = np.asarray(curves["random/accuracy"]["mean"])
        figures["planned_minus_random_min_from_3"] = float(np.min(a_p[3:] - a_r[3:])) if iterations >= 3 else None
    figures.update(timings)
    figures["viewpoint_error_median_deg"] = round(float(np.median(vp_err)), 3)
    figures["viewpoint_error_p90_deg"] = round(float(np.quantile(vp_err, 0.9)), 3)
    figures["keyframes_per_object"] = {n: int(len(o.keyframe_viewpoints)) for n, o in lib.objects.items()}
    figures["likelihood_sigma"] = round(sigma, 4)
    d_ho = lib.heldout_distances()
    figures["heldout_views"] = int(d_ho.size)
    figures["heldout_distance_median"] = round(float(np.median(d_ho)), 4) if d_ho.size else None
    if prep["calibration"]:
        figures["calibration"] = prep["calibration"]
    figures["teach_seconds"] = round(prep["teach_s"], 1)

    planned_vps: dict[str, list[list[float]]] = {}
    vp_method = "planned" if "planned" in results else None
    if vp_method:
        for r in results[vp_method]:
            planned_vps.setdefault(r["object"], []).extend([[v[0], v[1], t] for t, v in enumerate(r["viewpoints"])])
    plots = _plots(out, curves, per_object, planned_vps, names, st["objects"])

    from core.provenance import code_version

    version = code_version()
    robot_cfg = prep["robot_cfg"]
    config = {"objects": st["objects"], "trials": st["trials"], "iterations": iterations,
              "methods": methods, "particles": st["particles"], "grasp_jitter_deg": st["grasp_jitter"],
              "max_frames": st["max_frames"], "seed": args.seed, "stop_entropy": 0.1,
              "sigma_quantile": st["sigma_quantile"], "sigma_scale": st["sigma_scale"],
              "outside_sigmas": st["outside_sigmas"], "calibration": st["calibration"],
              "calibration_views": st["calibration_views"],
              "calibration_neighbours": st["calibration_neighbours"],
              "calibration_floor": st["calibration_floor"],
              "calibration_cap": st["calibration_cap"], "sigma_source": st["sigma_source"],
              "scale_dims": st["scale_dims"], "scale_dims_value": prep["scale_dims"],
              "variance_unlearned": st["variance_unlearned"],
              "objects_digest": st["objects_digest"],
              "phog": st["phog"],
              "planner": {"grid": [9, 14], "n_heaviest": 300, "alpha": 1.0, "beta": 0.1,
                          "max_levels": {"variance": 3, "entropy": 2}, "entropy_observations": 50},
              "renderer": "pybullet TinyRenderer", "image": [robot_cfg.width, robot_cfg.height],
              "library": st["cache"], "knn_views_from": knn_source}
    summary = {"experiment": "recognition", "config": config, "curves": curves, "figures": figures,
               "plots": plots, "seconds": round(time.perf_counter() - t_start, 1),
               "provenance": {"code_version": version, "seed": args.seed, "settings": config}}
    with open(out / "results.json", "w") as fh:
        json.dump({"summary": summary, "trials": results}, fh)
    return summary
