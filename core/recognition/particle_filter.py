"""Recognition by localisation on the view spheres: the particle filter of Alg. 1 (Sec. V-A).

A particle is a hypothesis x = (object o, viewpoint phi). The filter is an explicit state and
pure functions, `init(rng, z0, maps, config) -> (state, info)` and
`step(rng, state, action, z, maps, config) -> (state, info)`; diagnostics go in `info`.

Where this departs from the printed paper, and why:

- Eq. (12) prints p(z|x) = (V_est[x] - z)^2, which grows with the mismatch. A likelihood must
  fall with distance: here log p(z|x) = -d^2 / (2 sigma^2) with d = ||z - V_est[x]|| the
  (Hellinger) feature distance and sigma its scale (calibrated per library).
- Eq. (15) drops the minus sign of the entropy: H = -sum_k P_k log P_k (nats).
- Resampling. The paper resamples in proportion to the *current* likelihood while keeping the
  accumulated weights, which counts the current view twice. The default here is the standard
  bootstrap (SIR) filter: resample in proportion to the accumulated weight, then reset
  weights. `resampling="paper"` gives the paper's variant for comparison.
- No hypothesis dies out. Resampling is stratified by object: every object keeps at least
  `floor` particles, the rest are allotted in proportion to the object's weight, particles are
  resampled within each object, and (bootstrap) each object's particles share its total
  weight. So P(object) (Eq. 14) is carried through resampling unchanged and an early wrong
  lock-in can be undone by later views. In addition an object's mass is kept at least
  `log_mass_floor` nats below the best object's (re-injection: an object whose particles all
  have zero weight is revived at that level), so undoing a lock-in never needs more than that
  much contrary evidence.
- Particles outside the learned region get a fixed low likelihood (the distance
  `outside_sigmas * sigma`), not removal (Sec. V-A). The same level caps the cost of any one
  view (a robust likelihood; the paper has none): the maps are interpolated from keyframes,
  and a badly learned cell must not rule out the true object for good.
- Optionally (not in the paper) the maps carry a per-cell scale s (`ViewMaps.scale`, from
  held-out views, `core.recognition.calibration`): the distance is divided by s, so views
  where an object's map is known to be unreliable count less. The likelihood stays a
  normalised one: a Gaussian of scale sigma s in D dimensions carries -D log s, without which
  a hypothesis in an unreliable cell (s > 1) would score higher than one at the same distance
  in a reliable cell. D is `scale_dims`, in the units of the tempered likelihood used here:
  sigma is wider than the features' noise, and exp(-d^2 / 2 sigma^2) is the Gaussian density
  raised to tau^2 / sigma^2 (tau the noise per dimension), so its normaliser is
  D_features tau^2 / sigma^2 = E[d^2 at s = 1] / sigma^2
  (`core.recognition.calibration.normalising_dims`); with the true noise as sigma it is the
  features' dimension.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from core.recognition.view_map import ViewMaps
from core.recognition.view_sphere import PAPER_REGION, ViewRegion


@dataclass(frozen=True)
class FilterConfig:
    """Settings of the recognition filter.

    particles_per_object: N/K of Alg. 1 (the paper: 75).
    motion_sigma_deg: standard deviation of the Gaussian of Eq. (11), degrees per axis.
    sigma: feature-distance scale of the likelihood (Hellinger units).
    outside_sigmas: particles outside the learned region are scored as if their features
        were this many sigmas away.
    scale_dims: D of the normaliser -D log s of a per-cell likelihood scale s (see the module
        notes; 0 gives the unnormalised likelihood). Ignored for maps without a scale.
    floor: particles every object keeps after resampling.
    log_mass_floor: an object's mass is kept at least this many nats below the best one's
        (None: no floor; then an object can reach P = 0 only if all its weights are zero).
    resampling: "bootstrap" (standard SIR, the default) or "paper" (by the current view,
        weights kept).
    region: where the initial particles are drawn (uniform in area).
    """

    particles_per_object: int = 75
    motion_sigma_deg: float = 3.0
    sigma: float = 0.1
    outside_sigmas: float = 6.0
    scale_dims: float = 0.25
    floor: int = 5
    log_mass_floor: float | None = 30.0
    resampling: Literal["bootstrap", "paper"] = "bootstrap"
    region: ViewRegion = field(default_factory=lambda: PAPER_REGION)

    def __post_init__(self) -> None:
        if self.particles_per_object < 1:
            raise ValueError("need at least one particle per object")
        if not (0 <= self.floor <= self.particles_per_object):
            raise ValueError("the particle floor must lie in [0, particles_per_object]")
        if self.sigma <= 0 or self.motion_sigma_deg < 0 or self.outside_sigmas <= 0:
            raise ValueError("sigma and outside_sigmas must be positive, motion noise >= 0")
        if not self.scale_dims >= 0:
            raise ValueError("scale_dims must be non-negative")
        if self.log_mass_floor is not None and not self.log_mass_floor > 0:
            raise ValueError("log_mass_floor must be positive (or None)")
        if self.resampling not in ("bootstrap", "paper"):
            raise ValueError(f"unknown resampling {self.resampling!r} (bootstrap or paper)")


@dataclass(frozen=True)
class FilterState:
    """What the filter carries from one iteration to the next.

    objects: (N,) int, the object index pi_i of each particle (grouped by object);
    viewpoints: (N, 2) degrees (elevation, azimuth) on the unnormalised chart (see `move`;
    `view_sphere.normalize` gives the canonical point); log_weights: (N,) normalised so that
    logsumexp(log_weights) == 0; t: iterations done (0 after the first view).
    """

    objects: np.ndarray
    viewpoints: np.ndarray
    log_weights: np.ndarray
    t: int = 0

    @property
    def n_objects(self) -> int:
        return int(self.objects.max()) + 1 if self.objects.size else 0


@dataclass(frozen=True)
class StepInfo:
    """Diagnostics of one update: P(object) (K,), entropy (nats), mean log-likelihood of the
    observation under the particles, the effective sample size before resampling, and the
    fraction of particles inside the learned region."""

    probabilities: np.ndarray
    entropy: float
    log_evidence: float
    ess: float
    inside_fraction: float


def entropy(p: np.ndarray) -> float:
    """H = -sum_k p_k log p_k in nats (Eq. 15 with its minus sign); 0 log 0 = 0."""
    p = np.asarray(p, dtype=float)
    nz = p[p > 0]
    # max(., 0) turns the -0.0 of a certain distribution into 0.0.
    return max(0.0, float(-np.sum(nz * np.log(nz))))


def log_likelihood(z: np.ndarray, objects: np.ndarray, viewpoints: np.ndarray, maps: ViewMaps,
                   config: FilterConfig) -> tuple[np.ndarray, np.ndarray]:
    """log p(z | x_i) for every particle (N,), and the inside-learned-region flags (N,).

    The corrected Eq. (12), normalised for the per-cell scale s (sigma times the map's scale,
    if it has one): -min(d^2 / (2 sigma^2 s^2) + D log s, outside_sigmas^2 / 2) with
    d = ||z - V_est[x_phi]_{x_o}|| and D = `scale_dims`; outside the learned region the cost
    is outside_sigmas^2 / 2 (so that is also the most one view can cost a hypothesis: a
    robust likelihood, not in the paper).
    """
    z = np.asarray(z, dtype=np.float32)
    if z.shape != (maps.dim,):
        raise ValueError(f"observation has shape {z.shape}, the maps expect ({maps.dim},)")
    rows, on = maps.flat_index(objects, viewpoints)
    feats, learned, sq = maps.flat()
    inside = on & learned[rows]
    # ||e - z||^2 = ||e||^2 - 2 e.z + ||z||^2 with the cells' norms precomputed: one gather and
    # one matrix-vector product instead of a (N, D) difference (float32 products, float64
    # sums; the rounding is ~1e-6 of a squared distance, far below what matters here).
    ez = np.take(feats, rows, axis=0) @ z
    zz = float(np.dot(z.astype(np.float64), z.astype(np.float64)))
    d2 = np.maximum(sq[rows] - 2.0 * ez.astype(np.float64) + zz, 0.0)
    return scaled_log_likelihood(d2, maps.scale_at(rows), inside, config), inside


def scaled_log_likelihood(d2: np.ndarray, scale: np.ndarray | None, inside: np.ndarray,
                          config: FilterConfig) -> np.ndarray:
    """The filter's log-likelihood (see `log_likelihood`) from squared feature distances d2
    (...), per-cell scales s (the same shape, or None for 1) and inside-learned-region flags.
    Shared with the expected-entropy planner."""
    cost = 0.5 * d2 / config.sigma**2
    if scale is not None:
        cost = cost / (scale * scale) + config.scale_dims * np.log(scale)
    # Robust: one view never costs a hypothesis more than being outside the learned region.
    # The maps are interpolated from keyframes and are poor in places; without the cap a
    # single badly learned view could rule out the true object for good.
    cap = 0.5 * config.outside_sigmas**2
    return -np.where(inside, np.minimum(cost, cap), cap)


def _lse(x: np.ndarray) -> float:
    """log sum exp of a 1-D array (-inf when empty or all -inf); scipy's logsumexp costs ~50
    microseconds a call in argument handling, a third of a filter step."""
    if x.size == 0:
        return -np.inf
    m = float(np.max(x))
    if not np.isfinite(m):
        return m
    return m + float(np.log(np.sum(np.exp(x - m))))


def _group_log_mass(lw: np.ndarray, starts: np.ndarray, ids: np.ndarray, n_objects: int) -> np.ndarray:
    """log of each group's summed weight, (K,) (-inf for objects without particles): lw (N,)
    grouped by object, groups beginning at `starts` (G,) holding objects `ids` (G,)."""
    out = np.full(n_objects, -np.inf)
    m = np.maximum.reduceat(lw, starts)
    # An object whose weights are all zero has m = -inf; shift by 0 there to avoid inf - inf.
    shift = np.where(np.isfinite(m), m, 0.0)
    s = np.add.reduceat(np.exp(lw - np.repeat(shift, np.diff(np.r_[starts, len(lw)]))), starts)
    with np.errstate(divide="ignore"):
        out[ids] = shift + np.log(s)
    return out


def object_log_mass(objects: np.ndarray, log_weights: np.ndarray, n_objects: int) -> np.ndarray:
    """log sum_{i: pi_i = k} w_i for every object, (K,); -inf for an object without particles."""
    if objects.size == 0:
        return np.full(n_objects, -np.inf)
    order = _grouping(objects)
    obj = objects[order]
    starts = np.flatnonzero(np.r_[True, obj[1:] != obj[:-1]])
    return _group_log_mass(log_weights[order], starts, obj[starts], n_objects)


def _grouping(objects: np.ndarray) -> np.ndarray | slice:
    """An index that groups particles by object: all of them as they are when they are
    grouped already (the filter keeps them so), else a stable argsort."""
    if objects.size < 2 or bool(np.all(objects[1:] >= objects[:-1])):
        return slice(None)
    return np.argsort(objects, kind="stable")


def probabilities(state: FilterState, n_objects: int) -> np.ndarray:
    """P_t^k of Eq. (14): the normalised weight of each object's particles, (K,)."""
    lm = object_log_mass(state.objects, state.log_weights, n_objects)
    return np.exp(lm - _lse(lm))


def _systematic(rng: np.random.Generator, cum: np.ndarray, n: int) -> np.ndarray:
    """n systematic draws from a cumulative distribution `cum` (ending at 1): indices (n,)."""
    pos = (rng.uniform() + np.arange(n)) / n
    return np.minimum(np.searchsorted(cum, pos, side="right"), len(cum) - 1)


def resample(rng: np.random.Generator, objects: np.ndarray, viewpoints: np.ndarray,
             log_weights: np.ndarray, log_select: np.ndarray, n_objects: int, floor: int,
             keep_weights: bool, log_mass_floor: float | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stratified-by-object systematic resampling with a floor of particles per object.

    objects (N,) int, viewpoints (N, 2), log_weights (N,): the accumulated (normalised) log
    weights; log_select (N,): the log scores that choose particles (the same as log_weights for
    the bootstrap filter, the current log-likelihood for the paper's variant); -inf is a zero
    weight. Every object that has particles gets n_k >= floor of them, the N - sum floor others
    in proportion to its selection mass; within k, particles are drawn in proportion to
    log_select (uniformly when all of k's scores are zero). Weights after: bootstrap
    (keep_weights False) gives each of k's particles mass_k / n_k, so P(object) is unchanged;
    the paper's variant keeps each drawn particle's accumulated weight. With `log_mass_floor`,
    object masses are then raised to at least (best mass - log_mass_floor). Returns (objects,
    viewpoints, log_weights), grouped by object, weights normalised.
    """
    n = len(objects)
    present = np.bincount(objects, minlength=n_objects) > 0
    if floor * int(present.sum()) > n:
        raise ValueError(f"a floor of {floor} particles for {n_objects} objects needs more than {n} particles")
    if not np.any(np.isfinite(log_select)) and log_mass_floor is None:
        raise ValueError("every particle has zero weight: nothing to resample from")
    sel_mass = object_log_mass(objects, log_select, n_objects)
    alive = np.isfinite(sel_mass)
    counts = np.where(present, floor, 0).astype(np.int64)
    rest = n - counts.sum()
    if rest > 0:
        if alive.any():
            p_sel = np.where(alive, np.exp(sel_mass - _lse(sel_mass[alive])), 0.0)
        else:
            p_sel = present / present.sum()
        counts += np.bincount(_systematic(rng, np.cumsum(p_sel), rest), minlength=n_objects)
    # Within-object cumulative selection weights laid end to end: object k spans (k, k+1].
    order = _grouping(objects)
    obj = objects[order]
    ls = log_select[order]
    # An object whose particles all have zero weight is re-injected uniformly over them.
    dead = ~alive[obj]
    ls = np.where(dead, 0.0, ls)
    grp_mass = np.where(alive, sel_mass, object_log_mass(objects, np.zeros(n), n_objects))
    local = np.exp(ls - grp_mass[obj])
    cum = np.cumsum(local)
    starts = np.flatnonzero(np.r_[True, obj[1:] != obj[:-1]])
    group_offset = np.repeat(cum[starts] - local[starts], np.diff(np.r_[starts, len(obj)]))
    cum = obj + (cum - group_offset)
    new_obj = np.repeat(np.arange(n_objects), counts)
    u = rng.uniform()
    rank = np.arange(n) - np.repeat(np.cumsum(counts) - counts, counts)
    pos = new_obj + (u + rank) / np.maximum(counts[new_obj], 1)
    idx = np.searchsorted(cum, pos, side="left")
    # Keep every draw inside its own object's block despite rounding at the block edges.
    first = np.searchsorted(obj, new_obj, side="left")
    last = np.searchsorted(obj, new_obj, side="right") - 1
    idx = np.clip(idx, first, last)
    src = idx if isinstance(order, slice) else order[idx]
    if keep_weights:
        lw = log_weights[src].astype(float)
    else:
        mass = object_log_mass(objects, log_weights, n_objects)
        lw = mass[new_obj] - np.log(counts[new_obj])
    if log_mass_floor is not None:
        lw = _floor_masses(new_obj, lw, n_objects, log_mass_floor)
    lw = lw - _lse(lw)
    return new_obj, viewpoints[src].copy(), lw


def _floor_masses(objects: np.ndarray, log_weights: np.ndarray, n_objects: int,
                  log_mass_floor: float) -> np.ndarray:
    """Raise every object's mass to at least (best - log_mass_floor); a zero-mass object gets
    that mass spread evenly over its particles. Returns new (unnormalised) log weights."""
    mass = object_log_mass(objects, log_weights, n_objects)
    present = np.bincount(objects, minlength=n_objects) > 0
    finite = np.isfinite(mass)
    top = mass[finite].max() if finite.any() else 0.0
    target = np.maximum(np.where(finite, mass, -np.inf), top - log_mass_floor)
    lw = np.asarray(log_weights, float).copy()
    raise_ = present & (target > np.where(finite, mass, -np.inf))
    for k in np.flatnonzero(raise_):
        sel = objects == k
        if finite[k]:
            lw[sel] += target[k] - mass[k]
        else:
            lw[sel] = target[k] - np.log(sel.sum())
    return lw


def _bootstrap_grouped(rng: np.random.Generator, objects: np.ndarray, viewpoints: np.ndarray,
                       log_weights: np.ndarray, n_objects: int, floor: int,
                       log_mass_floor: float | None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`resample(..., log_weights, log_weights, keep_weights=False, log_mass_floor)` for
    particles grouped by object (as the filter keeps them), in fewer array passes: the same
    random draws and the same particles drawn; the new weights and P(object) follow from the
    object masses directly instead of being summed back from the particles (equal up to
    rounding, ~1e-15). Returns (objects, viewpoints, log_weights, probabilities (K,))."""
    n = len(objects)
    have = np.bincount(objects, minlength=n_objects)
    present = have > 0
    if floor * int(present.sum()) > n:
        raise ValueError(f"a floor of {floor} particles for {n_objects} objects needs more than {n} particles")
    block = np.cumsum(have) - have  # where each object's particles begin
    ids = np.flatnonzero(present)
    mass = _group_log_mass(log_weights, block[ids], ids, n_objects)
    alive = np.isfinite(mass)
    if not alive.any() and log_mass_floor is None:
        raise ValueError("every particle has zero weight: nothing to resample from")
    counts = np.where(present, floor, 0).astype(np.int64)
    rest = n - counts.sum()
    if rest > 0:
        p_sel = np.exp(mass - _lse(mass[alive])) if alive.any() else present / present.sum()
        counts += np.bincount(_systematic(rng, np.cumsum(p_sel), rest), minlength=n_objects)
    # Within-object cumulative weights laid end to end (object k spans (k, k+1]); an object
    # whose particles all have zero weight is drawn from uniformly (re-injection).
    with np.errstate(divide="ignore"):
        grp = np.where(alive, mass, np.log(np.maximum(have, 1)))
    local = np.exp(np.where(alive[objects], log_weights, 0.0) - grp[objects])
    cum = np.cumsum(local)
    st = block[ids]
    cum = objects + (cum - np.repeat(cum[st] - local[st], have[ids]))
    new_obj = np.repeat(np.arange(n_objects), counts)
    u = rng.uniform()
    rank = np.arange(n) - np.repeat(np.cumsum(counts) - counts, counts)
    c_new = counts[new_obj]
    idx = np.searchsorted(cum, new_obj + (u + rank) / c_new, side="left")
    # Keep every draw inside its own object's block despite rounding at the block edges.
    first = block[new_obj]
    idx = np.clip(idx, first, first + have[new_obj] - 1)
    kept = counts > 0
    with np.errstate(invalid="ignore"):
        new_mass = np.where(kept, mass, -np.inf)
        if log_mass_floor is not None:
            fin = np.isfinite(new_mass)
            top = float(new_mass[fin].max()) if fin.any() else 0.0
            new_mass = np.where(kept, np.maximum(new_mass, top - log_mass_floor), -np.inf)
    new_mass = new_mass - _lse(new_mass[kept])
    lw = new_mass[new_obj] - np.log(c_new)
    return new_obj, viewpoints[idx], lw, np.exp(new_mass)


def _update(rng: np.random.Generator, objects: np.ndarray, viewpoints: np.ndarray,
            log_weights: np.ndarray, z: np.ndarray, maps: ViewMaps, config: FilterConfig,
            t: int) -> tuple[FilterState, StepInfo]:
    loglik, inside = log_likelihood(z, objects, viewpoints, maps, config)
    lw = log_weights + loglik
    evidence = _lse(lw)
    lw = lw - evidence
    ess = float(1.0 / np.sum(np.exp(2 * lw)))
    if config.resampling == "bootstrap" and isinstance(_grouping(objects), slice):
        o, v, w, p = _bootstrap_grouped(rng, objects, viewpoints, lw, maps.n_objects, config.floor,
                                        config.log_mass_floor)
        state = FilterState(o, v, w, t=t)
    else:
        if config.resampling == "bootstrap":
            new = resample(rng, objects, viewpoints, lw, lw, maps.n_objects, config.floor,
                           keep_weights=False, log_mass_floor=config.log_mass_floor)
        else:
            new = resample(rng, objects, viewpoints, lw, loglik, maps.n_objects, config.floor,
                           keep_weights=True, log_mass_floor=config.log_mass_floor)
        state = FilterState(*new, t=t)
        p = probabilities(state, maps.n_objects)
    return state, StepInfo(p, entropy(p), float(evidence), ess, float(inside.mean()))


def init(rng: np.random.Generator, z0: np.ndarray, maps: ViewMaps,
         config: FilterConfig = FilterConfig()) -> tuple[FilterState, StepInfo]:
    """Alg. 1's initialisation: N/K particles per object uniform on its view sphere region,
    weighted by the first observation z0 (D,), then resampled."""
    k = maps.n_objects
    n = config.particles_per_object
    objects = np.repeat(np.arange(k), n)
    viewpoints = config.region.sample_uniform(rng, k * n)
    log_weights = np.full(k * n, -np.log(k * n))
    return _update(rng, objects, viewpoints, log_weights, z0, maps, config, t=0)


def move(rng: np.random.Generator, viewpoints: np.ndarray, action_deg: np.ndarray,
         motion_sigma_deg: float) -> np.ndarray:
    """Eq. (11): x_t = x_{t-1} + a_t + N(0, sigma^2 I), on the (elevation, azimuth) chart.

    action_deg: (2,) the commanded viewpoint change (degrees). The particles stay on the
    *unnormalised* chart (the elevation may leave [0, 180]; the azimuth is taken mod 360):
    a pose hypothesis is the offset between the hand's chart and the object's (the grasp
    turns the object about the hand's z axis), and Eq. (11) adds the same increment to both.
    Normalising a particle whose noise took it across the pole (elevation -1 becomes +1 on
    the opposite azimuth) names the same point on the sphere but a different offset, 180
    degrees off, and the next large move then takes it to the far side of the sphere: near
    the pole about half of every object's particles were lost that way, at random, and the
    objects' masses with them. Map lookups normalise (`MapGrid.cell_index`).
    """
    noise = rng.normal(0.0, motion_sigma_deg, size=viewpoints.shape) if motion_sigma_deg > 0 else 0.0
    v = np.asarray(viewpoints, dtype=float) + np.asarray(action_deg, dtype=float) + noise
    v[..., 1] = np.mod(v[..., 1], 360.0)
    return v


def step(rng: np.random.Generator, state: FilterState, action_deg: np.ndarray, z: np.ndarray,
         maps: ViewMaps, config: FilterConfig = FilterConfig()) -> tuple[FilterState, StepInfo]:
    """One iteration of Alg. 1: move by the commanded change (Eq. 11), weight by the new view z
    (corrected Eq. 12-13), resample (see the module notes), P(object) (Eq. 14) and H (Eq. 15)."""
    a = np.asarray(action_deg, dtype=float)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"an action is a finite (d_elevation, d_azimuth) pair, got {a!r}")
    vp = move(rng, state.viewpoints, a, config.motion_sigma_deg)
    return _update(rng, state.objects, vp, state.log_weights, z, maps, config, t=state.t + 1)


def viewpoint_change(from_deg: np.ndarray, to_deg: np.ndarray) -> np.ndarray:
    """The action a_t taking viewpoint `from` to `to` on the chart: (d_el, d_az), d_az in
    [-180, 180) degrees. Broadcasts over (..., 2)."""
    f = np.asarray(from_deg, dtype=float)
    t = np.asarray(to_deg, dtype=float)
    d_el = t[..., 0] - f[..., 0]
    d_az = np.mod(t[..., 1] - f[..., 1] + 180.0, 360.0) - 180.0
    return np.stack([d_el, d_az], axis=-1)


def with_sigma(config: FilterConfig, sigma: float) -> FilterConfig:
    """A copy of `config` with another likelihood scale."""
    return replace(config, sigma=float(sigma))
