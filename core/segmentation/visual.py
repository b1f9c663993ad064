"""The spatial likelihood of van Hoof et al. (2014) Sec. III-D and the learning of its
parameters from segmented scenes.

Part positions of object k on the table plane are x_i ~ N(phi_k, sigma I) with
phi_k ~ N(0, v I); phi_k is integrated out in closed form. Per object with n parts and, per
coordinate, S = sum x, Q = sum x^2 (the covariance is sigma I + v 1 1^T):

    log p = -n log(2 pi sigma) - log((sigma + n v) / sigma)
            - (Q_x + Q_y - v (S_x^2 + S_y^2) / (sigma + n v)) / (2 sigma)

(the compiled sampler uses the same expression). sigma and v are variances (m^2): the
paper writes N(phi, sigma I), which makes sigma a variance. Learning maximises the summed log
marginal likelihood over labelled scenes in (log sigma, log v) with L-BFGS and the analytic
gradient. Another feature (e.g. colour) is another term of this shape: a per-object log
marginal over sufficient statistics, added to the Gibbs conditionals.

Not in the paper: the weight of the clue (`calibrate_weight`). The clue counts every part as
an independent draw around its object's centre, but parts are cut on a grid and fill their
object's outline; with push evidence on top, a clue at full weight keeps cutting a long object
into compact halves that its movement says belong together. Its log-likelihood is multiplied
by a weight w chosen on labelled sessions with pushes: the w whose posterior pair
probabilities score best (mean log probability of the true together / apart of every
labelled pair, a proper score of what the segmentation quality is computed from).

Also not in the paper: the shape clue (`ShapePrior`, `shape_log_marginal`, `learn_shape_prior`)
gives each object its own covariance under a normal-inverse-Wishart prior, integrated out in
closed form, so that the parts of a long object may lie along a line. One sigma for every
object pays for cutting a long object into two compact ones.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.special import multigammaln

from core.segmentation.gibbs import (
    GibbsConfig,
    ShapePrior,
    VisualPrior,
    check_weight,
    sample_posterior,
)
from core.segmentation.interaction_log import InteractionLog


@dataclass(frozen=True)
class ObjectStats:
    """Sufficient statistics of the centred table-plane positions of one object's parts."""

    n: int
    s2: float  # S_x^2 + S_y^2
    q: float  # Q_x + Q_y


def object_positions(xy: np.ndarray, labels: Sequence[object | None]) -> list[np.ndarray]:
    """Per labelled object, its parts' (x, y) rows of `xy` (N, 2); None = unlabelled."""
    xy = np.asarray(xy, dtype=float)
    groups: dict[object, list[int]] = {}
    for i, lab in enumerate(labels):
        if lab is not None:
            groups.setdefault(lab, []).append(i)
    return [xy[idx] for idx in groups.values()]


def object_stats(xy: np.ndarray, labels: Sequence[object | None]) -> list[ObjectStats]:
    """Per labelled object, the statistics of its parts' (x, y) (already centred), (N, 2)."""
    out = []
    for p in object_positions(xy, labels):
        s = p.sum(axis=0)
        out.append(ObjectStats(len(p), float(s @ s), float((p * p).sum())))
    return out


def log_marginal(stats: Sequence[ObjectStats], sigma: float, v: float) -> float:
    """Sum over objects of log p(positions of object k | sigma, v), phi_k integrated out."""
    total = 0.0
    for st in stats:
        a = sigma + st.n * v
        total += (-st.n * np.log(2 * np.pi * sigma) - np.log(a / sigma)
                  - (st.q - v * st.s2 / a) / (2 * sigma))
    return float(total)


def _objective(theta: np.ndarray, n: np.ndarray, s2: np.ndarray, q: np.ndarray):
    """Negative log marginal and its gradient in (log sigma, log v)."""
    sigma, v = np.exp(theta)
    a = sigma + n * v
    f = -n * np.log(2 * np.pi * sigma) - np.log(a / sigma) - (q - v * s2 / a) / (2 * sigma)
    # d/d sigma and d/d v of each object's term
    r = q - v * s2 / a
    df_ds = -n / sigma - 1 / a + 1 / sigma + r / (2 * sigma**2) - v * s2 / (2 * sigma * a**2)
    df_dv = -n / a + (s2 / a - v * s2 * n / a**2) / (2 * sigma)
    grad = np.array([df_ds.sum() * sigma, df_dv.sum() * v])
    return -float(f.sum()), -grad


def learn_prior(scenes: Sequence[tuple[np.ndarray, Sequence[object | None]]]) -> VisualPrior:
    """sigma, v maximising the marginal likelihood of labelled scenes.

    scenes: (xy (N, 2) centred on the scene, labels per part, None = unlabelled).
    """
    stats = [st for xy, labels in scenes for st in object_stats(xy, labels)]
    if not stats or sum(st.n for st in stats) < 2:
        raise ValueError("learning the visual prior needs at least one labelled scene with parts")
    n = np.array([st.n for st in stats], float)
    s2 = np.array([st.s2 for st in stats])
    q = np.array([st.q for st in stats])
    spread = max(float(q.sum() / (2 * n.sum())), 1e-6)
    x0 = np.log([spread / 4, spread])
    res = minimize(_objective, x0, args=(n, s2, q), jac=True, method="L-BFGS-B",
                   bounds=[(-25.0, 5.0), (-25.0, 5.0)])
    sigma, v = np.exp(res.x)
    return VisualPrior(sigma=float(sigma), v=float(v))


# ---- the per-object shape clue (normal-inverse-Wishart; not in the paper) ----------------


def shape_log_marginal(xy: np.ndarray, prior: ShapePrior) -> float:
    """log p(positions (n, 2) of one object | k0, nu0, psi), its mean and covariance
    integrated out (normal-inverse-Wishart, mean 0). With S the sum and Q the sum of outer
    products, Psi_n = psi I + Q - S S^T / (k0 + n), nu_n = nu0 + n:

        log p = -n log pi + log G2(nu_n / 2) - log G2(nu0 / 2) + nu0 log psi
                - (nu_n / 2) log det Psi_n + log k0 - log(k0 + n)

    (G2 the bivariate gamma function); the compiled sampler uses the same expression."""
    x = np.asarray(xy, float).reshape(-1, 2)
    n = len(x)
    if n == 0:
        return 0.0
    k0, nu0, psi = prior.k0, prior.nu0, prior.psi
    kn, nun = k0 + n, nu0 + n
    sv = x.sum(axis=0)
    psin = psi * np.eye(2) + x.T @ x - np.outer(sv, sv) / kn
    return float(-n * np.log(np.pi) + multigammaln(nun / 2, 2) - multigammaln(nu0 / 2, 2)
                 + nu0 * np.log(psi) - nun / 2 * np.linalg.slogdet(psin)[1]
                 + np.log(k0) - np.log(kn))


def learn_shape_prior(scenes: Sequence[tuple[np.ndarray, Sequence[object | None]]]
                      ) -> ShapePrior:
    """k0, nu0, psi maximising the marginal likelihood of labelled scenes (as `learn_prior`).

    Three parameters (log k0, log(nu0 - 1), log psi) by L-BFGS with a finite-difference
    gradient: the objective is smooth, cheap and low-dimensional."""
    objects = [p for xy, labels in scenes for p in object_positions(xy, labels)]
    if not objects or sum(len(o) for o in objects) < 2:
        raise ValueError("learning the shape prior needs at least one labelled scene with parts")
    spread = max(float(np.mean([np.mean(o * o) for o in objects])), 1e-6)

    def f(theta: np.ndarray) -> float:
        prior = ShapePrior(float(np.exp(theta[0])), 1.0 + float(np.exp(theta[1])),
                           float(np.exp(theta[2])))
        return -sum(shape_log_marginal(o, prior) for o in objects)

    x0 = np.array([np.log(0.3), np.log(2.0), np.log(2 * spread)])
    res = minimize(f, x0, method="L-BFGS-B", bounds=[(-12.0, 6.0), (-8.0, 6.0), (-20.0, 3.0)])
    return ShapePrior(float(np.exp(res.x[0])), 1.0 + float(np.exp(res.x[1])),
                      float(np.exp(res.x[2])))


def centred_xy(positions: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) table-plane coordinates centred on the (masked) scene."""
    xy = np.asarray(positions, float)[:, :2]
    keep = np.ones(len(xy), bool) if mask is None else np.asarray(mask, bool)
    return xy - xy[keep].mean(axis=0) if keep.any() else xy


def prior_to_dict(prior: VisualPrior | ShapePrior) -> dict[str, object]:
    """The prior's parameters: {"clue": "compact", "sigma", "v", "weight"} for the paper's
    clue, {"clue": "shape", "k0", "nu0", "psi", "weight"} for the shape clue."""
    if isinstance(prior, ShapePrior):
        return {"clue": "shape", "k0": prior.k0, "nu0": prior.nu0, "psi": prior.psi,
                "weight": prior.weight}
    return {"clue": "compact", "sigma": prior.sigma, "v": prior.v, "weight": prior.weight}


def prior_from_dict(obj: Mapping[str, Any]) -> VisualPrior | ShapePrior:
    """The prior `prior_to_dict` wrote (other keys ignored; "clue" defaults to the paper's,
    "weight" to 1); ValueError (one line, without the source's name) if malformed."""
    clue = obj.get("clue", "compact")
    try:
        weight = check_weight(float(obj.get("weight", 1.0)))
    except (TypeError, ValueError):
        raise ValueError("weight must be a number in (0, 10]") from None
    if clue == "shape":
        try:
            return ShapePrior(k0=float(obj["k0"]), nu0=float(obj["nu0"]), psi=float(obj["psi"]),
                              weight=weight)
        except (KeyError, TypeError, ValueError):
            raise ValueError("a shape prior needs k0 > 0, nu0 > 1 and psi > 0") from None
    if clue != "compact":
        raise ValueError(f"unknown clue {clue!r} (compact or shape)")
    try:
        return VisualPrior(sigma=float(obj["sigma"]), v=float(obj["v"]), weight=weight)
    except (KeyError, TypeError, ValueError):
        raise ValueError("sigma and v must be positive numbers") from None


def save_prior(prior: VisualPrior | ShapePrior, path: str | Path, **info: object) -> None:
    """Write a prior file: {"format": "nudge.visual-prior/1", "sigma", "v"} for the paper's
    clue, with "clue": "shape" and "k0", "nu0", "psi" for the shape clue; "weight" (optional
    on reading, default 1) multiplies the clue's log-likelihood."""
    body = prior_to_dict(prior)
    if body["clue"] == "compact":
        del body["clue"]  # the paper's clue: files written before the shape clue had none
    Path(path).write_text(json.dumps({"format": "nudge.visual-prior/1", **body, **info}))


def load_prior(path: str | Path) -> VisualPrior | ShapePrior:
    """Read a prior file; ValueError (one line) if malformed."""
    try:
        obj = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot be read ({exc.__class__.__name__})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg})") from None
    if not isinstance(obj, dict) or obj.get("format") != "nudge.visual-prior/1":
        raise ValueError(f"{path}: not a visual prior (format nudge.visual-prior/1)")
    try:
        return prior_from_dict(obj)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def builtin_prior(n_scenes: int = 20, seed: int = 0, clue: str = "compact"
                  ) -> VisualPrior | ShapePrior:
    """The prior (the paper's clue, or with `clue="shape"` the shape clue) learned on
    `n_scenes` labelled synthetic scenes (`synthetic.py`, four objects in one cluster),
    deterministic given the seed."""
    from core.segmentation.synthetic import SyntheticConfig, SyntheticScene

    if clue not in ("compact", "shape"):
        raise ValueError(f"unknown spatial clue {clue!r}: compact or shape")
    scenes = []
    for ss in np.random.SeedSequence(seed).spawn(n_scenes):
        scene = SyntheticScene(SyntheticConfig(), np.random.default_rng(ss))
        scenes.append((centred_xy(scene.first_seen), scene.ground_truth))
    return learn_prior(scenes) if clue == "compact" else learn_shape_prior(scenes)


def learn_prior_from_logs(logs: Sequence[InteractionLog], kind: str = "compact"
                          ) -> tuple[VisualPrior | ShapePrior, int]:
    """Learn the clue (kind "compact": sigma, v of Sec. III-D; "shape": the per-object
    `ShapePrior`) from the labelled parts of interaction logs (e.g. the operators' ground
    truth of earlier sessions), those that existed before the first push. Logs without
    positions or with fewer than two such labelled parts are left out. Returns the prior and
    the number of scenes used; ValueError if none or for an unknown kind."""
    if kind not in ("compact", "shape"):
        raise ValueError(f"unknown spatial clue {kind!r}: compact or shape")
    scenes = []
    for log in logs:
        if log.positions is None or log.ground_truth is None:
            continue
        # the clue is the arrangement at the start: parts that existed before the first push
        initial = log.born == 0
        labels = [g if initial[i] else None for i, g in enumerate(log.ground_truth)]
        labelled = np.array([g is not None for g in labels])
        if labelled.sum() < 2:
            continue
        scenes.append((centred_xy(log.positions, labelled), labels))
    if not scenes:
        raise ValueError("no labelled scene with part positions to learn the visual prior from")
    return (learn_prior(scenes) if kind == "compact" else learn_shape_prior(scenes)), len(scenes)


#: The weights `calibrate_weight` chooses from.
WEIGHTS = (0.25, 0.35, 0.5, 0.7, 1.0)


def pair_log_score(C: np.ndarray, labels: Sequence[object | None], mask: np.ndarray
                   ) -> tuple[float, int]:
    """Sum over the labelled pairs i < j within `mask` of log C_ij if they are one object, else
    log(1 - C_ij) (C clipped to [1e-3, 1 - 1e-3]), and the number of pairs."""
    idx = np.flatnonzero(np.asarray(mask, bool) & np.array([g is not None for g in labels]))
    if len(idx) < 2:
        return 0.0, 0
    lab = [labels[i] for i in idx]
    same = np.array([[a == b for b in lab] for a in lab])
    P = np.clip(np.asarray(C, float)[np.ix_(idx, idx)], 1e-3, 1 - 1e-3)
    iu = np.triu_indices(len(idx), 1)
    return float(np.where(same, np.log(P), np.log1p(-P))[iu].sum()), len(iu[0])


def calibrate_weight(prior: VisualPrior | ShapePrior, logs: Sequence[InteractionLog],
                     rng: np.random.Generator, *, weights: Sequence[float] = WEIGHTS,
                     every: int = 3, config: GibbsConfig | None = None, progress=None
                     ) -> tuple[VisualPrior | ShapePrior, dict[float, float]]:
    """The weight of the clue's log-likelihood (not in the paper; see the module docstring),
    chosen from `weights` on labelled sessions with pushes: for each weight the sampler is run
    on every log after 0, `every`, 2 `every`, ... pushes (and after the last), and the weight
    with the best mean `pair_log_score` over all labelled pairs is kept. Every weight sees the
    same random numbers. Returns the prior with that weight and each weight's mean score.
    ValueError if no log has two labelled parts."""
    config = config or GibbsConfig(n_samples=200)
    usable = [lg for lg in logs if lg.ground_truth is not None and lg.positions is not None
              and sum(g is not None for g in lg.ground_truth) >= 2]
    if not usable:
        raise ValueError("no labelled session with part positions to weigh the clue on")
    if not weights:
        raise ValueError("no weights to choose from")
    weights = [check_weight(w) for w in weights]
    seed = int(rng.integers(2**63))
    scores: dict[float, float] = {}
    for w in weights:
        r = np.random.default_rng(seed)
        candidate = dataclasses.replace(prior, weight=w)
        total, n = 0.0, 0
        for lg in usable:
            steps = sorted(set(range(0, lg.n_steps + 1, max(1, every))) | {lg.n_steps})
            for t in steps:
                post = sample_posterior(lg.prefix(t), config, r, visual=candidate)
                sc, k = pair_log_score(post.coassignment(), lg.ground_truth, lg.born_by(t))
                total, n = total + sc, n + k
            if progress is not None:
                progress.update(1)
        scores[float(w)] = total / max(1, n)
    best = max(scores, key=lambda w: scores[w])
    return dataclasses.replace(prior, weight=best), scores
