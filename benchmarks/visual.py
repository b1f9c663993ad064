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
The clue and the rates are learned in this process; the scenes of (a) and the trials of (b)
are trials of `benchmarks.runner` (`trial`: the clue and rates go in its config), each
drawing from its own stream of the root seed, so they run on local processes or Ray.
With `--weigh-pushes P` (default 0: the clue at full weight, as the paper) the training
scenes are also pushed P times at random and the weight of the clue's log-likelihood is chosen
on those labelled sessions (`core.segmentation.visual.calibrate_weight`; not in the paper).

Scene files (nudge.scene/1, `--world sim` only): with `--scene-file FILE|DIR...` every file is
both a scene of (a) and a trial of (b), in place of the built-in cluster4 and
cluster3_isolated1 scenes: one of each per file in order; `--random-scenes N` or
`--mi-trials N` (at least the number of files) go round the files again, each with a seed of
its own. A file's operator moves are not applied here (nothing is moved by hand in Sec.
IV-D). In (b) a file's isolated objects are those whose footprint stands at least
`ISOLATED_GAP_M` from every other object's (none: `on_isolated` is not counted for that
file). The train/test split: the clue is learned, weighed and the rates calibrated on
built-in cluster4 scenes (`--train-scenes`, `--calibration-scenes`), or with
`--train-scene-file FILE|DIR...` all three on those files (one scene each: its first
observation for the clue, 15 random pushes for the rates); a file in both sets (or a copy
of one) is refused. Each file's trials carry its path and content hash in their config, so
the sweep store runs an edited file again.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from benchmarks import runner, scene_files
from benchmarks.report import curve, plot_curves, summary
from benchmarks.worlds import calibrate_rates, choose, make_world
from core.segmentation.api import quality
from core.segmentation.gibbs import GibbsConfig, ShapePrior, VisualPrior, sample_posterior
from core.segmentation.movement import Rates
from core.segmentation.policy import random_push
from core.segmentation.visual import (
    WEIGHTS,
    calibrate_weight,
    centred_xy,
    learn_prior,
    learn_shape_prior,
    prior_from_dict,
    prior_to_dict,
    save_prior,
)

MODELS = ("blind", "visual")
ISOLATED = 3  # object 3 of cluster3_isolated1 stands apart
#: in a scene file, an object whose footprint is this far (metres) from every other object's
#: stands apart (the built-in isolated object is about 0.1 m from its cluster)
ISOLATED_GAP_M = 0.05
DEFAULT_RANDOM_SCENES, DEFAULT_MI_TRIALS = 10, 12


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--train-scenes", type=int, default=20)
    parser.add_argument("--random-scenes", type=int, default=None,
                        help=f"scenes of (a) (default {DEFAULT_RANDOM_SCENES}; with "
                             "--scene-file one per file, more go round the files again)")
    parser.add_argument("--random-pushes", type=int, default=15)
    parser.add_argument("--mi-trials", type=int, default=None,
                        help=f"trials of (b) (default {DEFAULT_MI_TRIALS}; with --scene-file "
                             "one per file, more go round the files again)")
    parser.add_argument("--mi-pushes", type=int, default=10)
    parser.add_argument("--calibration-scenes", type=int, default=5)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--world", choices=["sim", "synthetic"], default="sim")
    scene_files.add_argument(
        parser, "--scene-file",
        help="reported scenes from files (nudge.scene/1) or folders of them: each file is a "
             "random-push scene of (a) and an MI trial of (b), instead of the built-in "
             "cluster4 and cluster3_isolated1; --world sim")
    scene_files.add_argument(
        parser, "--train-scene-file",
        help="learn the clue and calibrate the rates on these scene files (one scene each) "
             "instead of --train-scenes and --calibration-scenes built-in cluster4 scenes; "
             "none may be a reported scene")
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
    runner.add_arguments(parser, GRID)


def learn(kind: str, n: int, seed_seq: np.random.SeedSequence, bar: tqdm,
          clue: str = "compact", pushes: int = 0, push_seq: np.random.SeedSequence | None = None,
          scene_names: list[str] | None = None) -> tuple[VisualPrior | ShapePrior, list]:
    """The clue learned on the first observation of `n` labelled cluster4 scenes (or of each
    scene of `scene_names`, layout names or scene files: `n` is then their number), and
    (with `pushes`) the logs of the same scenes after that many random pushes, for weighing
    the clue."""
    chosen = list(scene_names) if scene_names else ["cluster4"] * n
    n = len(chosen)
    scenes, logs = [], []
    push_ss = (push_seq or np.random.SeedSequence(0)).spawn(n)
    for ss, pss, name in zip(seed_seq.spawn(n), push_ss, chosen, strict=True):
        world = make_world(kind, name, ss, max(pushes, 15))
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


#: what --grid may sweep (each point learns its own clue and rates first, in this process)
GRID = {"samples": int, "sampler_runs": int, "clue": str, "weigh_pushes": int,
        "random_pushes": int, "mi_pushes": int}
#: the root seed's streams: training, calibration, (a), (b), weighing (the fifth is new: the
#: first four are those of runs without weighing)
TRAIN, CALIBRATION, RANDOM, MI, WEIGH = range(5)


def isolated_objects(path: str | Path, gap: float = ISOLATED_GAP_M) -> list[int]:
    """The objects of a scene file (indices over its `objects`, then its cluster's) whose
    footprint is at least `gap` metres from every other object's footprint, sorted."""
    from scipy.spatial import cKDTree

    from robots.scene import footprint_points
    from robots.scene_file import load_scene_file

    objs = load_scene_file(path).objects
    feet = [footprint_points(p.shape(), p.x, p.y, p.yaw) for p in objs]
    apart = []
    for k, f in enumerate(feet):
        others = [g for j, g in enumerate(feet) if j != k]
        if not others or cKDTree(np.vstack(others)).query(f)[0].min() >= gap:
            apart.append(k)
    return apart


def trial(config: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """Trial `config["index"]` of part `config["part"]` ("random": (a), "mi": (b)) of root
    seed `seed`, with the clue `config["prior"]` and the fixed rates `config["rates"]`:
    {"quality": {model: [pushes + 1]}} and, for (b), {"isolated": {model: [pushes]}}.
    `config["scene"]` (a scene file; optional) replaces the built-in scene of the part, with
    `config["isolated"]` its isolated objects for (b) (empty: the isolated shares are NaN)."""
    part, i, kind = config["part"], int(config["index"]), config["world"]
    stream = RANDOM if part == "random" else MI
    world_ss, rng_ss = np.random.SeedSequence(seed, spawn_key=(stream, i)).spawn(2)
    rng = np.random.default_rng(rng_ss)
    samples, runs = int(config["samples"]), int(config["sampler_runs"])
    gibbs = GibbsConfig(n_samples=samples, fixed_rates=Rates(*config["rates"]))
    visual_of = {"blind": None, "visual": prior_from_dict(config["prior"])}
    if part == "random":
        pushes = int(config["random_pushes"])
        q = {m: [0.0] * (pushes + 1) for m in MODELS}
        world = make_world(kind, config.get("scene", "cluster4"), world_ss, max(pushes, 1))
        try:
            for t in range(pushes + 1):
                chosen = choose("random", world, None, rng)[0] if t else None
                if chosen is not None:
                    world.push(chosen)
                log = world.log()
                for m in MODELS:
                    post = sample_posterior(log, gibbs, rng, visual=visual_of[m])
                    q[m][t] = _quality(log, post, runs, gibbs, rng, visual_of[m])
        finally:
            world.close()
        return {"quality": q}
    pushes = int(config["mi_pushes"])
    q = {m: [0.0] * (pushes + 1) for m in MODELS}
    iso = {m: [0.0] * pushes for m in MODELS}
    world = make_world(kind, config.get("scene", "cluster3_isolated1"), world_ss, max(pushes, 1))
    isolated = config.get("isolated", [ISOLATED])
    try:
        saved = world.save()
        for m in MODELS:
            world.restore(saved)
            for t in range(pushes + 1):
                log = world.log()
                post = sample_posterior(log, gibbs, rng, visual=visual_of[m])
                q[m][t] = _quality(log, post, runs, gibbs, rng, visual_of[m])
                if t == pushes:
                    break
                chosen, _ = choose("mi", world, post, rng)
                if chosen is None:  # nothing within reach any more: the log stands
                    iso[m][t] = float("nan")
                else:
                    # a scene with no object apart has no share to count
                    iso[m][t] = (float(log.ground_truth[chosen] in isolated) if isolated
                                 else float("nan"))
                    world.push(chosen)
    finally:
        world.close()
    return {"quality": q, "isolated": iso}


def _settings(args: argparse.Namespace, point: Mapping[str, Any]) -> dict[str, Any]:
    st = {k: point.get(k, getattr(args, k, None)) for k in GRID}
    st["clue"] = st["clue"] or "compact"
    st["weigh_pushes"] = st["weigh_pushes"] or 0
    st["sampler_runs"] = 1 if st["sampler_runs"] is None else st["sampler_runs"]
    if st["clue"] not in ("compact", "shape"):
        raise ValueError(f"--grid clue={st['clue']!r}: use compact or shape")
    if st["sampler_runs"] < 1:
        raise ValueError("--sampler-runs must be >= 1")
    if st["weigh_pushes"] < 0:
        raise ValueError("--weigh-pushes must be >= 0")
    if st["samples"] < 1 or min(st["random_pushes"], st["mi_pushes"]) < 0:
        raise ValueError("scene and trial counts and samples must be >= 1, pushes >= 0")
    return st


@dataclass(frozen=True)
class _Scenes:
    """What the run is on: the reported scene files (`files`; [] for the built-in scenes),
    the file of each trial of (a) and (b), the training files, the counts, and each reported
    file's isolated objects (`isolated_objects`)."""

    files: list[Path]
    random_files: list[Path]
    mi_files: list[Path]
    train_files: list[Path]
    n_random: int
    n_mi: int
    n_train: int
    n_calibration: int
    isolated: dict[Path, list[int]]

    @classmethod
    def of(cls, args: argparse.Namespace) -> _Scenes:
        """The checked scene sets of `args`; ValueError (one line) for a bad file, files with
        the synthetic world, a file in both sets or fewer trials than files."""
        files = scene_files.scene_files(args, "--scene-file")
        train = scene_files.scene_files(args, "--train-scene-file")
        scene_files.refuse_synthetic(args.world, files, "--scene-file")
        scene_files.refuse_synthetic(args.world, train, "--train-scene-file")
        scene_files.refuse_overlap(files, train, "--scene-file", "--train-scene-file")
        rand = scene_files.cycle(files, args.random_scenes, "--scene-file", "--random-scenes")
        mi = scene_files.cycle(files, args.mi_trials, "--scene-file", "--mi-trials")
        n_rand = len(rand) if files else (args.random_scenes or DEFAULT_RANDOM_SCENES)
        n_mi = len(mi) if files else (args.mi_trials or DEFAULT_MI_TRIALS)
        return cls(files, rand, mi, train, n_rand, n_mi,
                   len(train) or args.train_scenes, len(train) or args.calibration_scenes,
                   {f: isolated_objects(f) for f in files})

    def config(self) -> dict[str, Any]:
        """The scene files (name and content hash), for the spec and the summary's config."""
        cfg: dict[str, Any] = {}
        if self.files:
            cfg["scene_files"] = [{**d, "isolated_objects": self.isolated[f]} for d, f in
                                  zip(scene_files.describe(self.files), self.files, strict=True)]
        if self.train_files:
            cfg["train_scene_files"] = scene_files.describe(self.train_files)
        return cfg


def _learned(args: argparse.Namespace, st: Mapping[str, Any], out: Path, scenes: _Scenes
             ) -> tuple[VisualPrior | ShapePrior, Rates, dict[str, Any]]:
    """The clue (learned, perhaps weighed) and the MAP rates of a grid point, here: on the
    training files when given, else on built-in cluster4 scenes."""
    train_ss, cal_ss, _, _, weigh_ss = np.random.SeedSequence(args.seed).spawn(5)
    train = [str(f) for f in scenes.train_files] or None
    with tqdm(total=scenes.n_train + scenes.n_calibration, desc="learning",
              unit="scene") as bar:
        prior, train_logs = learn(args.world, args.train_scenes, train_ss, bar, st["clue"],
                                  st["weigh_pushes"], weigh_ss, train)
        rates = calibrate_rates(args.world, args.calibration_scenes, 15, cal_ss, bar,
                                scenes=train)
    weight_scores: dict[float, float] = {}
    if st["weigh_pushes"]:
        with tqdm(total=len(WEIGHTS) * len(train_logs), desc="weighing the clue",
                  unit="session") as bar:
            prior, weight_scores = calibrate_weight(
                prior, train_logs, np.random.default_rng(weigh_ss.spawn(1)[0]),
                config=GibbsConfig(n_samples=st["samples"], fixed_rates=rates), progress=bar)
    out.mkdir(parents=True, exist_ok=True)
    save_prior(prior, out / "visual_prior.json", scenes=scenes.n_train, world=args.world,
               **({"scene_files": [f.name for f in scenes.train_files]}
                  if scenes.train_files else {}))
    if isinstance(prior, VisualPrior):
        learned: dict[str, Any] = {"sigma_m2": prior.sigma, "v_m2": prior.v}
    else:
        learned = {"shape_k0": prior.k0, "shape_nu0": prior.nu0, "shape_psi_m2": prior.psi}
    learned["clue_weight"] = prior.weight
    if weight_scores:
        learned["weight_pair_log_score"] = {str(w): round(v, 4) for w, v in weight_scores.items()}
    return prior, rates, learned


def run(args: argparse.Namespace) -> dict:
    counts = (args.train_scenes, args.calibration_scenes, args.samples,
              DEFAULT_RANDOM_SCENES if args.random_scenes is None else args.random_scenes,
              DEFAULT_MI_TRIALS if args.mi_trials is None else args.mi_trials)
    if min(counts) < 1 or min(args.random_pushes, args.mi_pushes) < 0:
        raise ValueError("scene and trial counts and samples must be >= 1, pushes >= 0")
    scenes = _Scenes.of(args)
    started = time.perf_counter()
    base = _settings(args, {})
    out = Path(args.out)
    grid = runner.parse_grid(getattr(args, "grid", []) or [], GRID)
    learned_at: dict[str, tuple[Any, Rates, dict[str, Any]]] = {}

    def folder(point: Mapping[str, Any]) -> Path:
        return out / runner.point_label(point).replace(",", "_") if grid else out

    def trials_at(point: Mapping[str, Any]) -> list[tuple[dict[str, Any], int]]:
        st = _settings(args, point)
        label = runner.point_label(point)
        if label not in learned_at:
            learned_at[label] = _learned(args, st, folder(point), scenes)
        prior, rates, _ = learned_at[label]
        common = {"world": args.world, "samples": st["samples"],
                  "sampler_runs": st["sampler_runs"], "prior": prior_to_dict(prior),
                  "rates": [float(x) for x in rates.as_array()]}

        def on_file(files: list[Path], i: int, mi: bool) -> dict[str, Any]:
            # a file's trial names the file and its content (an edited file is a new trial)
            if not files:
                return {}
            f = files[i]
            return {"scene": str(f), "scene_sha1": scene_files.file_sha1(f),
                    **({"isolated": scenes.isolated[f]} if mi else {})}

        return ([({**common, "part": "random", "index": s,
                   "random_pushes": st["random_pushes"],
                   **on_file(scenes.random_files, s, False)}, args.seed)
                 for s in range(scenes.n_random)]
                + [({**common, "part": "mi", "index": i, "mi_pushes": st["mi_pushes"],
                     **on_file(scenes.mi_files, i, True)}, args.seed)
                   for i in range(scenes.n_mi)])

    def aggregate(point: Mapping[str, Any], outcomes: list[runner.Outcome], where: Path
                  ) -> dict[str, Any]:
        st = _settings(args, point)
        _, rates, learned = learned_at[runner.point_label(point)]
        return _aggregate(args, st, rates, learned, outcomes, where, started, scenes)

    # the learning runs while the trials are listed: validate the grid before any of it
    for values in runner.grid_points(grid):
        _settings(args, values)
    spec = {"world": args.world, "seed": args.seed, "train_scenes": scenes.n_train,
            "calibration_scenes": scenes.n_calibration, "random_scenes": scenes.n_random,
            "mi_trials": scenes.n_mi, **base, **scenes.config()}
    return runner.sweep(args, experiment="visual", ref="benchmarks.visual:trial", spec=spec,
                        params=GRID, trials_at=trials_at, aggregate=aggregate, out=out)


def _share(a: np.ndarray) -> float | None:
    """The mean of the finite entries of `a`, rounded; None when there is none."""
    finite = a[np.isfinite(a)]
    return round(float(finite.mean()), 3) if finite.size else None


def _aggregate(args: argparse.Namespace, st: Mapping[str, Any], rates: Rates,
               learned: dict[str, Any], outcomes: list[runner.Outcome], out: Path,
               started: float, scenes: _Scenes) -> dict[str, Any]:
    rand = [o.rows for o in outcomes if o.trial.config["part"] == "random"]
    mi = [o.rows for o in outcomes if o.trial.config["part"] == "mi"]
    q_rand = {m: np.array([r["quality"][m] for r in rand], float).reshape(
        len(rand), st["random_pushes"] + 1) for m in MODELS}
    q_mi = {m: np.array([r["quality"][m] for r in mi], float).reshape(
        len(mi), st["mi_pushes"] + 1) for m in MODELS}
    iso = {m: np.array([r["isolated"][m] for r in mi], float).reshape(len(mi), st["mi_pushes"])
           for m in MODELS}
    curves = {f"random/{m}": curve(q_rand[m]) for m in MODELS}
    curves.update({f"mi/{m}": curve(q_mi[m]) for m in MODELS})
    curves.update({f"mi/{m}/on_isolated": curve(iso[m]) for m in MODELS})
    blind, vis = np.array(curves["random/blind"]["mean"]), np.array(curves["random/visual"]["mean"])
    figures = {
        **learned, "clue": st["clue"], "train_scenes": scenes.n_train,
        "random/quality_before_push/blind": float(blind[0]),
        "random/quality_before_push/visual": float(vis[0]),
        "random/visual_at_or_above_blind_every_push": bool(np.all(vis >= blind - 1e-9)),
        "mi/visual_at_or_above_blind_every_push": bool(np.all(
            np.array(curves["mi/visual"]["mean"]) >= np.array(curves["mi/blind"]["mean"]) - 1e-9)),
        **{f"mi/{m}/share_on_isolated_first5": _share(iso[m][:, :5]) for m in MODELS},
        "map_rates": [round(float(x), 4) for x in rates.as_array()],
    }
    plots = [
        plot_curves(out / "visual_random.png",
                    {m: curves[f"random/{m}"] for m in MODELS}, xlabel="pushes",
                    ylabel="Fowlkes-Mallows", ylim=(0, 1.02),
                    title=("scene files" if scenes.files else "cluster of four")
                    + ", random pushes (Fig. 14)"),
        plot_curves(out / "visual_mi.png", {m: curves[f"mi/{m}"] for m in MODELS},
                    xlabel="pushes", ylabel="Fowlkes-Mallows", ylim=(0, 1.02),
                    title=("scene files" if scenes.files else "three + one isolated")
                    + ", MI pushes (Fig. 15)"),
        plot_curves(out / "visual_isolated.png",
                    {m: curves[f"mi/{m}/on_isolated"] for m in MODELS}, xlabel="push",
                    ylabel="share on an isolated object", ylim=(0, 1.02),
                    title="pushes at the isolated object (Fig. 16)"),
    ]
    cfg = {"world": args.world, "clue": st["clue"], "seed": args.seed,
           "train_scenes": scenes.n_train, "random_scenes": len(rand),
           "random_pushes": st["random_pushes"], "mi_trials": len(mi),
           "mi_pushes": st["mi_pushes"], "samples": st["samples"],
           "calibration_scenes": scenes.n_calibration, "weigh_pushes": st["weigh_pushes"],
           "sampler_runs": st["sampler_runs"], "J": 100, "K": 100, "alpha": 1.0}
    if scenes.files or scenes.train_files:
        cfg.update(scenes.config())
        cfg["scene"] = "scene files" if scenes.files else "cluster4, cluster3_isolated1"
        cfg["train_scene"] = "scene files" if scenes.train_files else "cluster4"
    raw = {"random": {m: q_rand[m].tolist() for m in MODELS},
           "mi": {m: q_mi[m].tolist() for m in MODELS},
           "on_isolated": {m: iso[m].tolist() for m in MODELS}}
    return summary("visual", cfg, curves, figures, plots, started, out, raw)
