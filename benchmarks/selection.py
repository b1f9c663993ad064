"""`nudge bench selection`: pushes chosen by mutual information go where the uncertainty is
(van Hoof et al. 2014, Sec. IV-C, Fig. 13).

Each trial: five objects, two of them out of reach; ten random pushes; an operator move puts
the two within reach (not a push: nothing is logged); then five pushes chosen by each policy
of `--policies`, every one from the same saved state. The rates are fixed to values
estimated beforehand on separate scenes, as the paper does for fast selection: posterior
means (`map_rates` of the posterior, each sample canonicalised), as the dashboard's
`Posterior.map_rates`; the `mi-map` policy ranks with the mode instead.

Policies (`--policies`, default `mi,random`):

- `mi`: the dashboard's ranking (`core.segmentation.policy.rank_pushes`: the Rao-Blackwellised
  estimate, the expected-observable rule), 200 samples, J = K = 100;
- `random`: a part uniformly among the candidates;
- `mi-nested`: the paper's nested estimator (`estimator="nested"`);
- `mi-all-seen`: every born part counted on to be seen next (no expected-observable rule);
- `mi-map`: the posterior it ranks on has the rates fixed to their mode, not their mean;
- `mi-born-before`: the candidates only the parts that existed at the operator move (the
  parts the tracker makes after later pushes are left out);
- `mi-precise`: 800 posterior samples and J = K = 400 for the ranking (less noise);
- `mi-collapsed`: the posterior it ranks on marginalises the rates (Beta priors, as a
  dashboard session's sampler does) instead of fixing them.

Every policy draws on its own stream (by name), so a policy's trials are the same whichever
others run beside it; quality is always judged by the same model (the mean rates, 200
samples).

Curves (index = pushes done): `<policy>` quality (Fowlkes-Mallows), identical for the first
ten; `<policy>/on_new`: the share of trials whose k-th push of the last five went to a newly
introduced object; `<policy>-random`: the paired difference from random (mean and its SE
over trials). Figures: per policy the share of the last five pushes on the new objects, on
parts of old objects first seen at the operator move or later (`on_old_new_parts`) and on
the old objects' older parts; the paired difference after the first three selected pushes
(`pushes_11_13`: pushes 11-13 with the default ten random pushes; each trial's mean of the
three, then mean and SE over trials), the pushes where it is below zero, the final
qualities, the trials won and lost at the end, the seconds per MI selection, and the new
objects' parts at the operator move: the share of those seen before it that the rescan found
again (`new_object_parts_found_again_at_move`; the rest keep where they were and are not
counted on to report a push) and the parts born on them at the rescan per trial.
A trial (`trial`) is one scene with every policy's branch, run by `benchmarks.runner` on
local processes (`--workers`) or Ray and kept in the sweep store as it finishes, so a long
run stopped at any point goes on where it stopped; trial k draws on
`SeedSequence(seed).spawn(trials + 1)[k + 1]` whatever else runs (child 0 calibrates).

Scene files (`--scene-file FILE|DIR...`, nudge.scene/1, `--world sim` only): the files replace
the built-in cluster3_far2 trial scene, one trial per file in order; `--trials N` (at least the
number of files) goes round the files again, each trial with a seed of its own (a file places
its objects itself: the seed drives the tracker and the pushes). The operator move is all of
the file's `operator_moves`, one rescan each, and the new objects are the objects those moves
name; a file without operator_moves is refused before anything runs. The train/test split:
the rates are calibrated on built-in cluster4 scenes (`--calibration-scenes`), or with
`--calibration-scene-file FILE|DIR...` on those files (one calibration scene each, 15 random
pushes, no operator move); a file in both sets (or a copy of one) is refused.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks import runner, scene_files
from benchmarks.report import curve, plot_curves, summary
from benchmarks.worlds import calibration_posteriors, make_world
from core.segmentation.api import quality
from core.segmentation.gibbs import GibbsConfig, Posterior, sample_posterior
from core.segmentation.interaction_log import InteractionLog
from core.segmentation.movement import Rates
from core.segmentation.mutual_information import estimate_mutual_information
from core.segmentation.policy import random_push, rank_pushes

#: every policy, in the order their streams are spawned (a fixed order: same stream per name)
ALL_POLICIES = ("mi", "random", "mi-nested", "mi-all-seen", "mi-map", "mi-born-before",
                "mi-precise", "mi-collapsed")
N_IN_REACH = 3  # objects 3 and 4 of cluster3_far2 start out of reach
DEFAULT_TRIALS = 10
#: --grid is refused (the bench has no swept settings); the runner's flags need the table
GRID: dict = {}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=None,
                        help=f"trials (default {DEFAULT_TRIALS}; with --scene-file one per file, "
                             "and more go round the files again with new seeds)")
    parser.add_argument("--random-pushes", type=int, default=10)
    parser.add_argument("--selected-pushes", type=int, default=5)
    parser.add_argument("--calibration-scenes", type=int, default=5)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--policies", default="mi,random",
                        help=f"comma-separated, from {','.join(ALL_POLICIES)}; must hold random")
    parser.add_argument("--world", choices=["sim", "synthetic"], default="sim")
    scene_files.add_argument(
        parser, "--scene-file",
        help="trial scenes from files (nudge.scene/1) or folders of them, instead of the "
             "built-in cluster3_far2: one trial per file; the operator move is the file's "
             "operator_moves (required) and the new objects the ones they move; --world sim")
    scene_files.add_argument(
        parser, "--calibration-scene-file",
        help="calibrate the rates on these scene files (one scene each) instead of "
             "--calibration-scenes built-in cluster4 scenes; none may be a trial scene")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/selection"))
    runner.add_arguments(parser, GRID)


def _calibrate(kind: str, n_scenes: int, pushes: int, seed_seq: np.random.SeedSequence,
               progress, scenes: list[str] | None = None) -> tuple[Rates, Rates]:
    """Rates from earlier data (Sec. IV-C): `n_scenes` cluster4 scenes (or the scene files
    `scenes`) with random pushes. Returns (posterior means, each sample canonicalised,
    averaged over scenes; the mode of the rates given the canonicalised counts averaged over
    samples, averaged over scenes). The same scenes and streams as
    `benchmarks.worlds.calibrate_rates`."""
    means, modes = [], []
    for post in calibration_posteriors(kind, n_scenes, pushes, seed_seq, progress, scenes):
        means.append(post.map_rates().as_array())
        modes.append(_mode_rates(post))
    return Rates(*map(float, np.mean(means, axis=0))), Rates(*map(float, np.mean(modes, axis=0)))


def _mode_rates(post: Posterior) -> np.ndarray:
    """(4,) the mode n1 / (n1 + n0) of each rate (Beta(1, 1) prior) given the posterior-mean
    counts, each sample's counts flipped first where its movement bits are the mirror image
    (theta_m < theta_nm); kept half a count away from 0 and 1."""
    c = np.asarray(post.counts, float).copy()
    mean = (1 + c[:, 0::2]) / (2 + c[:, 0::2] + c[:, 1::2])
    flip = mean[:, 2] < mean[:, 3]
    # m <-> 1 - m swaps pushed moved/still, not pushed moved/still, and the two seen rates
    c[flip] = c[flip][:, [1, 0, 3, 2, 6, 7, 4, 5]]
    n1, n0 = c[:, 0::2].mean(axis=0), c[:, 1::2].mean(axis=0)
    n = n1 + n0
    return np.clip(n1 / np.maximum(n, 1e-12), 0.5 / (n + 1), 1 - 0.5 / (n + 1))


def _choose(policy: str, world, log: InteractionLog, post: Posterior | None,
            rank_post: Posterior | None, n_at_move: int, rng: np.random.Generator
            ) -> int | None:
    """The part `policy` pushes next; None when no part can be pushed."""
    cand = world.candidates()
    if policy == "mi-born-before":
        cand = cand[cand < n_at_move]
    if len(cand) == 0:
        return None
    if policy == "random":
        return random_push(cand, rng)
    target = rank_post if rank_post is not None else post
    assert target is not None
    if policy == "mi-all-seen":
        # as rank_pushes, but every born part counted on to be seen next
        gains = estimate_mutual_information(target, cand, rng,
                                            observable=log.born_by(log.n_steps)).gain
        return int(cand[np.lexsort((cand, -gains))[0]])
    kwargs = {}
    if policy == "mi-nested":
        kwargs["estimator"] = "nested"
    if policy == "mi-precise":
        kwargs.update(n_obs=400, n_seg=400)
    return rank_pushes(target, log, cand, rng, found=world.found(), **kwargs)[0].part


def _new_parts_at_move(log: InteractionLog, found: np.ndarray | None, n_before: int,
                       new: list[int] | None) -> dict:
    """The new objects' parts right after the operator move: those seen before it
    (`seen_before`), how many of them the rescan found again (`found_again`; None where the
    world does not say) and the parts born on the new objects at the rescan (`born`)."""
    gt = np.array([-1 if g is None else g for g in log.ground_truth], np.int64)
    on_new = (gt >= 0) & _is_new(gt, new)
    before = np.arange(log.n_parts) < n_before
    return {"seen_before": int(np.sum(on_new & before)),
            "found_again": None if found is None else int(np.sum(on_new & before & found)),
            "born": int(np.sum(on_new & ~before))}


def _is_new(gt: np.ndarray, new: list[int] | None) -> np.ndarray:
    """Which object labels (-1: none) are new objects: those the scene's operator moves bring
    (`new`, a scene file's), or for cluster3_far2 objects N_IN_REACH and on."""
    gt = np.asarray(gt)
    if new is None:
        return gt >= N_IN_REACH
    return np.isin(gt, new)


def _trial_scenes(args: argparse.Namespace) -> tuple[list, dict, list]:
    """(trial scene files, one per trial, or [] for the built-in scene; each distinct trial
    file's new objects (`scene_files.moved_objects`); the calibration files), all checked:
    ValueError (one line) for a bad file, a trial file without operator moves, a file in
    both sets, fewer trials than files, or files with the synthetic world."""
    files = scene_files.scene_files(args, "--scene-file")
    cal_files = scene_files.scene_files(args, "--calibration-scene-file")
    scene_files.refuse_synthetic(args.world, files, "--scene-file")
    scene_files.refuse_synthetic(args.world, cal_files, "--calibration-scene-file")
    new_of = {f: scene_files.moved_objects(f) for f in files}
    for f, new in new_of.items():
        if not new:
            raise ValueError(f"{f.name}: no operator_moves (the selection experiment needs an "
                             "operator move bringing objects within reach)")
    scene_files.refuse_overlap(files, cal_files, "--scene-file", "--calibration-scene-file")
    per_trial = scene_files.cycle(files, args.trials, "--scene-file", "--trials")
    return per_trial, new_of, cal_files


def _rank_configs(samples: int, rates: Rates, mode_rates: Rates) -> tuple[GibbsConfig,
                                                                           dict[str, GibbsConfig]]:
    """The judging posterior's config and the ranking posteriors' of the policies that rank on
    their own."""
    return (GibbsConfig(n_samples=samples, fixed_rates=rates),
            {"mi-map": GibbsConfig(n_samples=samples, fixed_rates=mode_rates),
             "mi-precise": GibbsConfig(n_samples=4 * samples, fixed_rates=rates),
             "mi-collapsed": GibbsConfig(n_samples=samples)})


def trial(config: dict, seed: int) -> dict:
    """One trial (run by `benchmarks.runner`): trial `config["index"]` of the run with root
    seed `seed`, its streams `SeedSequence(seed).spawn(trials + 1)[index + 1]` (child 0 is the
    calibration's), so a trial is the same whichever others run. Rows: per policy the quality
    after 0..P pushes, where each selected push went ([new object, an old object's part born
    at the move or later, an old object's older part], None when nothing could be pushed) and
    the seconds of each selection; the parts born on old objects after the move (random's
    branch) and the selections that found nothing in reach."""
    policies = list(config["policies"])
    n_random, n_selected = int(config["random_pushes"]), int(config["selected_pushes"])
    gibbs, rank_config = _rank_configs(int(config["samples"]), Rates(*config["rates"]),
                                       Rates(*config["mode_rates"]))
    new = config.get("new_objects")
    ss = np.random.SeedSequence(seed, spawn_key=(int(config["index"]) + 1,))
    world_ss, rng_ss, policy_ss = ss.spawn(3)
    streams = dict(zip(ALL_POLICIES, policy_ss.spawn(len(ALL_POLICIES)), strict=True))
    rng = np.random.default_rng(rng_ss)
    rows: dict = {"q": {}, "where": {}, "select_s": {}, "late_parts": None, "no_push": 0}
    world = make_world(config["world"], config["scene"], world_ss, n_random + n_selected)
    try:
        prefix = [quality(world.log(), sample_posterior(world.log(), gibbs, rng).coassignment())]
        for _ in range(n_random):
            part = random_push(world.candidates(), rng) if len(world.candidates()) else None
            if part is not None:  # else every object is out of reach: the log stands
                world.push(part)
            log = world.log()
            prefix.append(quality(log, sample_posterior(log, gibbs, rng).coassignment()))
        n_before = world.log().n_parts
        world.operator_move()
        saved = world.save()
        at_move = world.log()
        t_move = at_move.n_steps
        rows["new_parts_at_move"] = _new_parts_at_move(at_move, world.found(), n_before, new)
        for policy in policies:
            world.restore(saved)
            prng = np.random.default_rng(streams[policy])
            q, where, secs = list(prefix), [], []
            post = None  # the posterior of the current log: judged for quality, ranked on
            for _ in range(n_selected):
                log = world.log()
                t0 = time.perf_counter()
                if policy != "random" and post is None:  # after the operator move
                    post = sample_posterior(log, gibbs, prng)
                rank_post = None
                if policy in rank_config:
                    rank_post = sample_posterior(log, rank_config[policy], prng)
                part = _choose(policy, world, log, post, rank_post, at_move.n_parts, prng)
                if policy != "random":
                    secs.append(time.perf_counter() - t0)
                if part is None:
                    rows["no_push"] += 1
                    where.append(None)
                else:
                    gt = log.ground_truth[part]
                    new_obj = gt is not None and bool(_is_new(gt, new))
                    late = bool(log.born[part] >= t_move)
                    where.append([new_obj, (not new_obj) and late, (not new_obj) and not late])
                    world.push(part)
                log = world.log()
                post = sample_posterior(log, gibbs, prng)
                q.append(quality(log, post.coassignment()))
            rows["q"][policy], rows["where"][policy] = q, where
            if policy != "random":
                rows["select_s"][policy] = secs
            if policy == "random":
                gt = np.array([-1 if g is None else g for g in world.log().ground_truth])
                rows["late_parts"] = int(np.sum((world.log().born >= t_move)
                                                & (gt >= 0) & ~_is_new(gt, new)))
    finally:
        world.close()
    return rows


def run(args: argparse.Namespace) -> dict:
    if min(DEFAULT_TRIALS if args.trials is None else args.trials, args.random_pushes,
           args.selected_pushes, args.calibration_scenes, args.samples) < 1:
        raise ValueError("trials, pushes, calibration scenes and samples must be >= 1")
    policies = tuple(p.strip() for p in args.policies.split(",") if p.strip())
    unknown = sorted(set(policies) - set(ALL_POLICIES))
    if unknown or "random" not in policies or len(set(policies)) != len(policies):
        raise ValueError(f"--policies: distinct names from {', '.join(ALL_POLICIES)}, "
                         f"random among them (got {args.policies!r})")
    runner.parse_grid(getattr(args, "grid", []) or [], GRID)  # refused now, not after calibrating
    per_trial, new_of, cal_files = _trial_scenes(args)
    n_trials = len(per_trial) if per_trial else (args.trials or DEFAULT_TRIALS)
    started = time.perf_counter()
    runner.check_executor(getattr(args, "executor", "local"), getattr(args, "workers", None),
                          getattr(args, "address", None))
    cal_ss = np.random.SeedSequence(args.seed).spawn(1)[0]
    with tqdm(total=len(cal_files) or args.calibration_scenes, desc="rates", unit="scene") as bar:
        rates, mode_rates = _calibrate(args.world, args.calibration_scenes, 15, cal_ss, bar,
                                       [str(f) for f in cal_files] or None)
    common = {"world": args.world, "policies": list(policies),
              "random_pushes": args.random_pushes, "selected_pushes": args.selected_pushes,
              "samples": args.samples, "rates": [float(x) for x in rates.as_array()],
              "mode_rates": [float(x) for x in mode_rates.as_array()]}

    def on_scene(k: int) -> dict:
        if not per_trial:
            return {"scene": "cluster3_far2"}
        f = per_trial[k]  # a file's trial names the file and its content, and its new objects
        return {"scene": str(f), "scene_sha1": scene_files.file_sha1(f),
                "new_objects": new_of[f]}

    def trials_at(point: dict) -> list[tuple[dict, int]]:
        return [({**common, "index": k, **on_scene(k)}, args.seed) for k in range(n_trials)]

    def aggregate(point: dict, outcomes: list[runner.Outcome], where_to: Path) -> dict:
        horizon = args.random_pushes + args.selected_pushes
        n = len(outcomes)
        q = {p: np.zeros((n, horizon + 1)) for p in policies}
        where = {p: np.full((n, args.selected_pushes, 3), np.nan) for p in policies}
        select_s: dict[str, list[float]] = {p: [] for p in policies if p != "random"}
        late_parts, no_push, at_move = [], 0, []
        for t, o in enumerate(outcomes):
            r = o.rows
            if r.get("new_parts_at_move") is not None:  # (trials stored before it lack it)
                at_move.append(r["new_parts_at_move"])
            for p in policies:
                q[p][t] = r["q"][p]
                for k, w in enumerate(r["where"][p]):
                    if w is not None:
                        where[p][t, k] = w
                if p != "random":
                    select_s[p] += r["select_s"][p]
            late_parts.append(r["late_parts"])
            no_push += r["no_push"]
        gibbs, _ = _rank_configs(args.samples, rates, mode_rates)
        return _report(args, policies, q, where, select_s, late_parts, no_push, rates,
                       mode_rates, gibbs, started, n,
                       _scenes_config(per_trial, cal_files, new_of), at_move)

    spec = {"world": args.world, "seed": args.seed, "trials": n_trials, **common}
    return runner.sweep(args, experiment="selection", ref="benchmarks.selection:trial",
                        spec=spec, params=GRID, trials_at=trials_at, aggregate=aggregate,
                        out=Path(args.out))


def _scenes_config(per_trial: list, cal_files: list, new_of: dict) -> dict:
    """What the trials and the calibration ran on, for the summary's config: the built-in
    scene names, or each file's name, content hash and new objects (and which file each
    trial ran on)."""
    cfg: dict = {"scene": "cluster3_far2"}
    if new_of:
        files = list(new_of)
        cfg = {"scene": "scene files",
               "scene_files": [{**d, "new_objects": new_of[f]}
                               for d, f in zip(scene_files.describe(files), files, strict=True)],
               "trial_scene_files": [f.name for f in per_trial]}
    cfg["calibration_scene"] = "scene files" if cal_files else "cluster4"
    if cal_files:
        cfg["calibration_scene_files"] = scene_files.describe(cal_files)
    return cfg


def _report(args, policies, q, where, select_s, late_parts, no_push, rates, mode_rates,
            config, started, n_trials, scenes, at_move) -> dict:
    first = args.random_pushes + 1
    span = slice(first, min(first + 3, args.random_pushes + args.selected_pushes + 1))
    curves = {p: curve(q[p]) for p in policies}
    curves.update({f"{p}/on_new": curve(where[p][:, :, 0]) for p in policies})
    figures: dict = {}
    for p in policies:
        figures[f"{p}/share_on_new"] = round(float(np.nanmean(where[p][:, :, 0])), 3)
        figures[f"{p}/share_on_old_new_parts"] = round(float(np.nanmean(where[p][:, :, 1])), 3)
        figures[f"{p}/share_on_old_parts"] = round(float(np.nanmean(where[p][:, :, 2])), 3)
        figures[f"{p}/final_quality"] = curves[p]["mean"][-1]
        if p == "random":
            continue
        diff = q[p] - q["random"]
        curves[f"{p}-random"] = curve(diff)
        per_trial = diff[:, span].mean(axis=1)
        figures[f"{p}-random/pushes_11_13"] = round(float(per_trial.mean()), 4)
        figures[f"{p}-random/pushes_11_13_se"] = round(
            float(per_trial.std(ddof=1) / np.sqrt(len(per_trial))) if len(per_trial) > 1 else 0.0, 4)
        after = np.asarray(curves[f"{p}-random"]["mean"][first:])
        figures[f"{p}-random/below_zero_at"] = [first + int(i) for i in np.flatnonzero(after < 0)]
        figures[f"{p}-random/final"] = round(float(diff[:, -1].mean()), 4)
        figures[f"{p}/better_than_random_trials"] = int(np.sum(diff[:, -1] > 0))
        figures[f"{p}/worse_than_random_trials"] = int(np.sum(diff[:, -1] < 0))
        figures[f"{p}/seconds_per_selection"] = round(float(np.median(select_s[p])), 3)
    figures["selections_with_nothing_in_reach"] = no_push
    figures["parts_born_on_old_objects_after_move"] = round(float(np.mean(late_parts)), 2)
    seen = sum(a["seen_before"] for a in at_move)
    known = at_move and all(a["found_again"] is not None for a in at_move)
    figures["new_object_parts_found_again_at_move"] = (
        round(sum(a["found_again"] for a in at_move) / seen, 3) if known and seen else None)
    figures["new_object_parts_born_at_move"] = (
        round(float(np.mean([a["born"] for a in at_move])), 2) if at_move else None)
    figures["map_rates"] = [round(float(x), 4) for x in rates.as_array()]
    figures["mode_rates"] = [round(float(x), 4) for x in mode_rates.as_array()]
    plots = [
        plot_curves(args.out / "selection_quality.png", {p: curves[p] for p in policies},
                    xlabel="pushes", ylabel="Fowlkes-Mallows", ylim=(0, 1.02),
                    title=f"operator move after {args.random_pushes} random pushes"),
        plot_curves(args.out / "selection_on_new.png",
                    {p: curves[f"{p}/on_new"] for p in policies},
                    xlabel="push after the operator move", ylabel="share on new objects",
                    ylim=(0, 1.02), title="where the selected pushes go"),
    ]
    cfg = {"trials": n_trials, "random_pushes": args.random_pushes,
           "selected_pushes": args.selected_pushes, "world": args.world, "seed": args.seed,
           "samples": args.samples, "J": 100, "K": 100, "alpha": config.alpha,
           "calibration_scenes": len(scenes.get("calibration_scene_files", ()))
           or args.calibration_scenes, "policies": list(policies), **scenes}
    raw = {"quality": {p: q[p].tolist() for p in policies},
           "where": {p: where[p].tolist() for p in policies}}
    return summary("selection", cfg, curves, figures, plots, started, args.out, raw)
