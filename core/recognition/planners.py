"""Choosing the next viewpoint (Sec. V-B): expected entropy (Eq. 16-20), the variance
criterion (Eq. 21-22), and a random planner, searched on a recursive 9 x 14 raster.

Both criteria look at `n_heaviest` (300) particles, moved by the candidate action (Eq. 11
without noise), and at the features the view maps expect there. The paper takes the 300
heaviest; here each object gets its share of the 300 slots by its mass (`planning_particles`):
after bootstrap resampling all weights are equal and "the heaviest" were often one object's
particles alone, so both criteria planned as if the object were already known. For speed the
features are projected on their leading principal components (`PlanningMaps`, computed once
per library); squared distances in that space approximate the full ones.

Departures from the printed equations (the evident intent is implemented):
- Eq. (21) sums signed differences z_i - z_j, which cancel to zero for a symmetric kappa.
  The criterion is the variance across hypotheses, so here the pairs contribute squared
  distances ||z_i - z_j||^2, weighted by the particle weights: D = sum_ij w_i w_j
  kappa_ij ||z_i - z_j||^2, computed in O(N D) from per-object sums.
- Eq. (22) gives alpha to i = j, but its text gives alpha to pairs on *different objects*
  and beta to pairs on the same object; kappa here follows the text.
- By default the alpha term compares the objects' *mean* expected views (weighted by the
  particles), not every pair of particles on different objects: the pairwise sum also counts
  how much each object's own view varies over its pose hypotheses, and on objects whose look
  changes fast with the pose (a box seen from above turns in the image) it then sends the
  hand to where the *pose* is uncertain rather than where the objects differ. The pairwise
  form is `between_objects=False`; the beta term (same object) is unchanged.
- Eq. (18) carries a spurious minus sign (entropies are positive); E[H] here is the
  weighted mean of the entropies. Observations z_m are the expected views of M particles
  drawn by weight (systematically, so deterministically) after the move, each with
  p(z_m | a) = 1/M as in the paper.
- The variance criterion does not use the maps' features where a hypothesis falls outside
  its object's learned region (there they are extrapolated from distant keyframes, and their
  spread is no difference between the objects). As the expected-entropy criterion scores
  such a hypothesis by the filter's fixed outside likelihood, it counts here as the filter's
  outside distance away from every learned hypothesis (`PlannerConfig.unlearned`).
- With a per-cell likelihood scale on the maps (not in the paper) the expected entropy uses
  the filter's scaled likelihood, and the variance criterion's D is divided by the planning
  particles' mean squared scale at the candidate (spreads in units of the filter's noise).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.special import logsumexp
from threadpoolctl import threadpool_limits

from core.recognition.particle_filter import (
    FilterConfig,
    FilterState,
    entropy,
    probabilities,
    scaled_log_likelihood,
)
from core.recognition.particle_filter import object_log_mass as pf_object_log_mass
from core.recognition.view_map import ViewMaps
from core.recognition.view_sphere import ViewRegion


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the viewpoint planners.

    criterion: "variance" (Eq. 21-22), "entropy" (Eq. 16-20) or "random".
    n_heaviest: particles the criteria look at (the paper: 300).
    grid: (n_el, n_az) of the raster (the paper: 9 x 14), refined recursively around the best
        cell until a cell is at most `resolution_deg` wide (the paper: +-1 degree).
    alpha, beta: kappa of Eq. (22) for pairs on different objects / on the same object.
    n_observations: at most this many sampled observations z_m for the expected entropy.
    n_alternatives: ranked alternatives reported beside the proposal.
    between_objects: the alpha term of the variance criterion compares the objects' mean
        expected views (see the module notes); False gives the pairwise sum of Eq. (21).
    unlearned: how the variance criterion treats a hypothesis whose moved viewpoint lies
        outside its object's learned region: "outside" (as the expected-entropy criterion
        does: the map's extrapolated features are not used; the filter will score it by its
        fixed outside distance, so it counts as that far from every learned hypothesis and
        alike to the other unlearned ones), "drop" (left out of the spread), "extrapolate"
        (the map's extrapolated features, as if learned).
    temperature: the expected-entropy criterion divides the filter's log-likelihood by this
        (a broader likelihood for planning only; 1 = the filter's own). Measured on the
        boxes, 4 and 16 changed nothing while the particle selection was the fault; kept as
        a setting for libraries whose maps are worse than their held-out views suggest.
    """

    criterion: Literal["variance", "entropy", "random"] = "variance"
    n_heaviest: int = 300
    grid: tuple[int, int] = (9, 14)
    resolution_deg: float = 1.0
    max_levels: int = 4
    alpha: float = 1.0
    beta: float = 0.1
    n_observations: int = 100
    n_alternatives: int = 5
    between_objects: bool = True
    temperature: float = 1.0
    unlearned: Literal["outside", "drop", "extrapolate"] = "outside"

    def __post_init__(self) -> None:
        if self.criterion not in ("variance", "entropy", "random"):
            raise ValueError(f"unknown planner criterion {self.criterion!r}")
        if self.n_heaviest < 1 or self.grid[0] < 1 or self.grid[1] < 1:
            raise ValueError("the planner needs particles and a non-empty raster")
        if not self.temperature > 0:
            raise ValueError("the planner's likelihood temperature must be positive")
        if self.unlearned not in ("outside", "drop", "extrapolate"):
            raise ValueError(f"unknown handling of unlearned hypotheses {self.unlearned!r}")


@dataclass(frozen=True)
class Proposal:
    """The chosen viewpoint (2,) degrees and its score (expected information gain in nats for
    the entropy criterion, D of Eq. 21 for the variance criterion, 0 for random), plus ranked
    alternatives (A, 2) with their scores (A,) from the first raster."""

    viewpoint: np.ndarray
    score: float
    alternatives: np.ndarray
    alternative_scores: np.ndarray
    criterion: str


class PlanningMaps:
    """View maps projected on their leading principal components, for fast planning.

    maps: the library's ViewMaps; n_components: kept dimensions. Only learned cells enter the
    principal axes. axes_of: take the axes of another projection instead (same features).
    """

    def __init__(self, maps: ViewMaps, n_components: int = 32,
                 axes_of: PlanningMaps | None = None) -> None:
        if axes_of is not None:
            # Reuse another projection's axes (same features), skipping the SVD.
            mean, basis = axes_of.mean, axes_of.basis
        else:
            flat = maps.features[maps.learned]
            if flat.shape[0] == 0:
                raise ValueError("the view maps have no learned cell")
            # The axes of a few thousand evenly spread cells are as good and far cheaper.
            flat = flat[:: max(1, flat.shape[0] // 4000)].astype(np.float64)
            mean = flat.mean(axis=0)
            x = flat - mean
            # Principal axes from the D x D scatter matrix (eigh), on one thread: a threaded
            # SVD of a tall matrix is very slow when the cores are busy.
            with threadpool_limits(1):
                evals, evecs = np.linalg.eigh(x.T @ x)
            order = np.argsort(evals)[::-1][: min(n_components, x.shape[1])]
            basis = evecs[:, order]  # (D, P)
        self.maps = maps
        self.mean = np.asarray(mean, np.float32)
        self.basis = np.asarray(basis, np.float32)
        d = maps.features.shape[-1]
        # A 2-D product (one BLAS call), not a broadcast over the leading axes.
        proj = ((maps.features.reshape(-1, d) - self.mean) @ self.basis).reshape(
            maps.features.shape[:-1] + (self.basis.shape[1],))
        self.projected = ViewMaps(maps.grid, np.ascontiguousarray(proj, dtype=np.float32), maps.learned)


def heaviest(state: FilterState, n: int) -> np.ndarray:
    """Indices of the n heaviest particles (all when there are fewer).

    After bootstrap resampling the weights are (nearly) equal, so which particles are
    "heaviest" is decided by rounding and may be one object's alone; the planners use
    `planning_particles`, which keeps every object's share."""
    if n >= len(state.log_weights):
        return np.arange(len(state.log_weights))
    return np.argpartition(-state.log_weights, n - 1)[:n]


def planning_particles(state: FilterState, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The n particles the planners look at: indices (n',) and normalised log weights (n',).

    The paper takes the 300 heaviest. With the bootstrap filter every particle of an object
    carries the same weight, and the objects' per-particle weights differ only by rounding,
    so the plain 300 heaviest were often all on one object (measured on the 12 boxes: 300 of
    300 on the leading object at P = 0.45), and both criteria then planned as if the object
    were known. Here the n slots are shared out among objects in proportion to their mass
    (largest remainder), each object's heaviest particles fill its slots, and they are
    reweighted to carry the object's whole mass, so P(object) (Eq. 14) is kept exactly.
    With the paper's resampling (unequal weights) this still favours the heaviest particles.
    """
    lw = state.log_weights
    if n >= len(lw):
        return np.arange(len(lw)), lw - logsumexp(lw)
    k = state.n_objects
    mass = pf_object_log_mass(state.objects, lw, k)
    p = np.exp(mass - logsumexp(mass))
    avail = np.bincount(state.objects, minlength=k)
    share = p * n
    slots = np.minimum(np.floor(share).astype(np.int64), avail)
    # Largest remainder for the slots left, never more than an object has.
    rem = np.where(slots < avail, share - slots, -np.inf)
    for j in np.argsort(-rem, kind="stable")[: max(0, n - int(slots.sum()))]:
        if np.isfinite(rem[j]):
            slots[j] += 1
    picked = []
    for j in np.flatnonzero(slots):
        members = np.flatnonzero(state.objects == j)
        top = members[np.argsort(-lw[members], kind="stable")[: slots[j]]]
        picked.append(top)
    idx = np.concatenate(picked)
    obj = state.objects[idx]
    sel_mass = pf_object_log_mass(obj, lw[idx], k)
    new_lw = lw[idx] - sel_mass[obj] + mass[obj]
    return idx, new_lw - logsumexp(new_lw)


def _moved(state: FilterState, idx: np.ndarray, current_deg: np.ndarray, candidates_deg: np.ndarray) -> np.ndarray:
    """Particles idx moved by the actions current -> candidate: (C, n, 2) degrees, on the
    unnormalised chart as the filter moves them (`particle_filter.move`)."""
    d_el = candidates_deg[:, 0] - current_deg[0]
    d_az = np.mod(candidates_deg[:, 1] - current_deg[1] + 180.0, 360.0) - 180.0
    a = np.stack([d_el, d_az], axis=-1)  # (C, 2)
    v = state.viewpoints[idx][None, :, :] + a[:, None, :]
    v[..., 1] = np.mod(v[..., 1], 360.0)
    return v


def _expected_views(state: FilterState, idx: np.ndarray, current_deg: np.ndarray,
                    candidates_deg: np.ndarray, pmaps: PlanningMaps
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The projected features the maps expect for particles idx after each candidate move,
    laid out particle-major: (n, C, P) float32 (a view of one (n, C P) block), the
    inside-learned-region flags (n, C) and the flat map rows (n, C)."""
    moved = np.swapaxes(_moved(state, idx, current_deg, candidates_deg), 0, 1)  # (n, C, 2)
    n, c = moved.shape[:2]
    obj = np.repeat(state.objects[idx], c)
    proj = pmaps.projected
    rows, on = proj.flat_index(obj, moved.reshape(-1, 2))
    feats, learned, _ = proj.flat()
    z = np.take(feats, rows, axis=0)
    inside = on & learned[rows]
    return z.reshape(n, c, -1), inside.reshape(n, c), rows.reshape(n, c)


def variance_scores(state: FilterState, current_deg: np.ndarray, candidates_deg: np.ndarray,
                    pmaps: PlanningMaps, config: PlannerConfig,
                    outside_distance: float = 0.6) -> np.ndarray:
    """D of Eq. (21)-(22) (as corrected, see the module notes) for every candidate, (C,).

    With per-object weight sums W_k = sum_{i in k} w_i, S_k = sum_{i in k} w_i z_i and
    Q_k = sum_{i in k} w_i ||z_i||^2 (per candidate), the pairs on one object give
    sum_{i,j in k} w_i w_j ||z_i - z_j||^2 = 2 W_k Q_k - 2 ||S_k||^2: everything follows from
    one (K, n) x (n, C P) product, O(N C P).

    outside_distance: with `unlearned="outside"`, how far (feature units) an unlearned
    hypothesis counts from the learned ones: the filter's outside distance,
    outside_sigmas * sigma (`_scores` passes it). It is one extra coordinate: a learned
    hypothesis has (z, 0), an unlearned one (mean, outside_distance), so pairs of unlearned
    hypotheses are alike and a learned-unlearned pair differs by at least that much.
    """
    idx, lw = planning_particles(state, config.n_heaviest)
    obj = state.objects[idx]
    w = np.exp(lw)
    z, inside, rows = _expected_views(state, idx, current_deg, candidates_deg, pmaps)  # (n, C, P)
    n, c, p = z.shape
    scale = pmaps.maps.scale_at(rows.ravel())
    k = pmaps.maps.n_objects
    # A hypothesis outside its object's learned region says nothing about how that object
    # looks there: its map value was extrapolated from distant keyframes, and is not used.
    m = np.ones((n, c)) if config.unlearned == "extrapolate" else inside.astype(np.float64)
    if config.unlearned == "outside":
        out = ~inside
        # (the projected maps are centred on the learned cells' mean: 0 is that mean)
        z = np.concatenate([np.where(out[:, :, None], 0.0, z),
                            np.where(out, float(outside_distance), 0.0)[:, :, None]],
                           axis=2).astype(np.float32)
        m = np.ones((n, c))
        p = z.shape[2]
    wo = np.zeros((k, n))
    wo[obj, np.arange(n)] = w  # object-membership times weight
    wk = wo @ m  # (K, C): each object's weight inside the learned region at each candidate
    # float64 products: the sums below are differences of large terms.
    z64 = (z * m[:, :, None]).reshape(n, c * p).astype(np.float64)
    s_k = (wo @ z64).reshape(k, c, p)  # (K, C, P)
    q_k = wo @ (m * np.einsum("ncp,ncp->nc", z, z, dtype=np.float64))  # (K, C)
    s_same = np.sum(2.0 * wk * q_k - 2.0 * np.einsum("kcp,kcp->kc", s_k, s_k), axis=0)
    wm = w[:, None] * m  # (n, C)
    if not config.between_objects:
        s_tot = s_k.sum(axis=0)  # (C, P)
        s_all = 2.0 * wk.sum(axis=0) * q_k.sum(axis=0) - 2.0 * np.einsum("cp,cp->c", s_tot, s_tot)
        return _per_noise(config.alpha * (s_all - s_same) + config.beta * s_same, wm, scale, n, c)
    # Between objects: the weighted spread of the objects' mean expected features m_k,
    # sum_kl W_k W_l ||m_k - m_l||^2 = 2 (sum W)(sum W ||m||^2) - 2 ||sum W m||^2, and
    # W_k ||m_k||^2 = ||S_k||^2 / W_k, sum W m = sum S (per candidate).
    with np.errstate(divide="ignore", invalid="ignore"):
        per = np.where(wk > 0, np.einsum("kcp,kcp->kc", s_k, s_k) / wk, 0.0)
    wmsq = per.sum(axis=0)
    s_tot = s_k.sum(axis=0)
    between = 2.0 * wk.sum(axis=0) * wmsq - 2.0 * np.einsum("cp,cp->c", s_tot, s_tot)
    return _per_noise(config.alpha * between + config.beta * s_same, wm, scale, n, c)


def _per_noise(d: np.ndarray, wm: np.ndarray, scale: np.ndarray | None, n: int, c: int) -> np.ndarray:
    """With a per-cell likelihood scale s, the spread D of a candidate counts in units of the
    particles' mean squared scale there, sum_i w_i s_i^2 / sum_i w_i (over the particles
    counted at that candidate, weights wm (n, C)): where the maps of the hypotheses are
    unreliable (a box seen from above, views just outside the taught region) the filter
    trusts a view less, and a large spread there tells less. A mark that only one object's
    map renders poorly hardly changes the mean. (Not in the paper.)"""
    if scale is None:
        return d
    s2 = (scale * scale).reshape(n, c)
    tot = wm.sum(axis=0)
    mean = np.where(tot > 0, np.sum(wm * s2, axis=0) / np.where(tot > 0, tot, 1.0), 1.0)
    return d / mean


def expected_entropy(state: FilterState, current_deg: np.ndarray, candidates_deg: np.ndarray,
                     pmaps: PlanningMaps, filter_config: FilterConfig, config: PlannerConfig) -> np.ndarray:
    """E[H_{t+1}] of Eq. (17)-(20) for every candidate, (C,) nats.

    For candidate a: particles x~_i moved by a; observations z_m = V_est[x~_m] of M of them
    (weighted by w_m); P^k(m) proportional to sum_{i in k} w_i p(z_m | x~_i) (Eq. 19), with the
    filter's likelihood; E[H] = sum_m w_m H(P(m)) / sum_m w_m.
    """
    idx, lw = planning_particles(state, config.n_heaviest)
    obj = state.objects[idx]
    zt, inside_t, rows = _expected_views(state, idx, current_deg, candidates_deg, pmaps)
    n, c = inside_t.shape
    z = np.ascontiguousarray(np.swapaxes(zt, 0, 1), dtype=np.float64)  # (C, n, P)
    inside = inside_t.T
    # Observations: M particles drawn by weight, systematically (evenly spaced quantiles of
    # the cumulative weight, so deterministic), each with probability 1/M -- the paper's
    # p(z_m | a) = 1/M. (The M heaviest were one object's when the weights are equal.)
    m = min(config.n_observations, n)
    cum = np.cumsum(np.exp(lw))
    obs = np.minimum(np.searchsorted(cum, (np.arange(m) + 0.5) / m * cum[-1]), n - 1)
    w_obs = np.full(m, 1.0 / m)
    zo = z[:, obs, :]  # (C, M, P)
    sq = np.sum(z * z, axis=2)
    d2 = sq[:, obs][:, :, None] + sq[:, None, :] - 2.0 * np.matmul(zo, np.swapaxes(z, 1, 2))
    d2 = np.maximum(d2, 0.0)
    scale = pmaps.maps.scale_at(rows.T.ravel())  # the filter's per-cell scale of each hypothesis
    ll = scaled_log_likelihood(d2, None if scale is None else scale.reshape(c, 1, n),
                               inside[:, None, :], filter_config)
    loglik = ll / config.temperature + lw[None, None, :]  # (C, M, n)
    k = pmaps.maps.n_objects
    mx = loglik.max(axis=2, keepdims=True)
    lik = np.exp(loglik - mx)
    onehot = np.zeros((n, k))
    onehot[np.arange(n), obj] = 1.0
    pk = lik @ onehot  # (C, M, K)
    pk /= pk.sum(axis=2, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.sum(np.where(pk > 0, pk * np.log(pk), 0.0), axis=2)  # (C, M)
    return h @ w_obs


def _scores(state: FilterState, current_deg: np.ndarray, candidates: np.ndarray, pmaps: PlanningMaps,
            filter_config: FilterConfig, config: PlannerConfig) -> np.ndarray:
    """Higher is better: expected information gain (entropy) or D (variance)."""
    if config.criterion == "variance":
        return variance_scores(state, current_deg, candidates, pmaps, config,
                               filter_config.outside_sigmas * filter_config.sigma)
    h_now = entropy(probabilities(state, pmaps.maps.n_objects))
    return h_now - expected_entropy(state, current_deg, candidates, pmaps, filter_config, config)


def plan(rng: np.random.Generator, state: FilterState, current_deg: np.ndarray, region: ViewRegion,
         pmaps: PlanningMaps, filter_config: FilterConfig, config: PlannerConfig = PlannerConfig()) -> Proposal:
    """The next viewpoint inside `region`, by the configured criterion (Eq. 16 or 21).

    Grid search on a recursive raster: score the 9 x 14 cell centres of the region, then lay
    a new 9 x 14 raster over the best cell and its half-cell surroundings, until cells are at
    most `resolution_deg` wide (or `max_levels`). current_deg: (2,) the commanded viewpoint.
    """
    current = np.asarray(current_deg, dtype=float)
    if config.criterion == "random":
        v = region.sample_uniform(rng, 1)[0]
        return Proposal(v, 0.0, np.empty((0, 2)), np.empty(0), "random")
    n_el, n_az = config.grid
    cells = region.grid(n_el, n_az)
    scores = _scores(state, current, cells, pmaps, filter_config, config)
    order = np.argsort(-scores, kind="stable")
    alts = cells[order[: config.n_alternatives]]
    alt_scores = scores[order[: config.n_alternatives]]
    best, best_score = cells[order[0]], float(scores[order[0]])
    el_w = (region.el_max - region.el_min) / n_el
    az_w = region.az_span / n_az
    for _ in range(config.max_levels - 1):
        if max(el_w, az_w) <= config.resolution_deg:
            break
        el_lo = max(region.el_min, best[0] - el_w)
        el_hi = min(region.el_max, best[0] + el_w)
        off = np.mod(best[1] - region.az_min, 360.0)
        az_lo = region.az_min + max(0.0, off - az_w)
        az_hi = region.az_min + min(region.az_span, off + az_w)
        sub = ViewRegion(el_lo, el_hi, az_lo % 360.0, az_hi % 360.0 if az_hi % 360.0 != az_lo % 360.0 else az_lo % 360.0 + 1e-6)
        cells = sub.grid(n_el, n_az)
        scores = _scores(state, current, cells, pmaps, filter_config, config)
        i = int(np.argmax(scores))
        if scores[i] >= best_score:
            best, best_score = cells[i], float(scores[i])
        el_w = (el_hi - el_lo) / n_el
        az_w = (az_hi - az_lo) / n_az
    return Proposal(np.asarray(best, dtype=float), best_score, alts, alt_scores, config.criterion)
