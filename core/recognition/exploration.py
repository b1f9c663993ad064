"""Learning an object in the hand: exploration (Eq. 6-8) and keyframes (Sec. IV).

The explorer keeps the viewpoints it has visited and picks the next target by Eq. (6): the
candidate that is close to the current viewpoint but adds much new information. The driver
`explore` moves there in small steps through a caller-supplied `look(viewpoint) -> (image,
measured viewpoint)` function (so core never touches a robot), keeps a frame as a keyframe
when its low-dimensional Lab/Fourier feature has changed enough since the last keyframe, and
records each keyframe's measured viewpoint and recognition features.

Departures from the printed text (the evident intent is implemented):
- Eq. (7) prints a product alpha tau(phi') * (1 - alpha) Phi<phi', phi_t>, which is 0 for
  phi' = phi_t (stand still forever). The text describes a trade-off, so the cost here is the
  sum e = alpha tau(phi') + (1 - alpha) Phi<phi', phi_t> / 180 (angle scaled to [0, 1]).
- Eq. (8) gives values below 0 for views farther than fov from every visited one; they are
  clipped to 0 ("a completely unknown view"), as the text says.
- The text marks a keyframe when the feature distance "drops below" a threshold; a keyframe
  is meant to capture visual change, so here it is kept when the distance *exceeds* it. A
  frame far (in angle) from every keyframe is kept as well (see `keyframe_gap_deg`).
- Not in the paper: once Eq. (8)'s coverage of the candidate raster is reached, exploration
  goes on to every point of a fine (~3 degree) raster still farther than `fill_gap_deg` from
  every keyframe (`ExplorationConfig.fill_gap_deg`): coverage checked at the candidates
  alone left holes between them, and the map there showed a view from 12-16 degrees away.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from core.recognition.background import BackgroundConfig, rectangles, remove_background
from core.recognition.features import FeatureConfig, keyframe_feature, view_features
from core.recognition.view_sphere import (
    PAPER_REGION,
    ViewRegion,
    angle_between,
    from_unit,
    normalize,
    to_unit,
)


def seen_score(candidates_deg: np.ndarray, visited_deg: np.ndarray, fov_deg: float) -> np.ndarray:
    """tau of Eq. (8): max over visited v of 1 - Phi<phi, phi_v> / fov, clipped to [0, 1].

    candidates_deg: (C, 2); visited_deg: (V, 2); returns (C,). 0 = never seen, 1 = seen exactly.
    """
    c = np.asarray(candidates_deg, dtype=float).reshape(-1, 2)
    v = np.asarray(visited_deg, dtype=float).reshape(-1, 2)
    if fov_deg <= 0:
        raise ValueError("the field of view must be positive")
    if v.shape[0] == 0:
        return np.zeros(len(c))
    dots = np.clip(to_unit(c) @ to_unit(v).T, -1.0, 1.0)
    nearest = np.degrees(np.arccos(dots.max(axis=1)))
    return np.clip(1.0 - nearest / fov_deg, 0.0, 1.0)


def exploration_cost(candidates_deg: np.ndarray, current_deg: np.ndarray, visited_deg: np.ndarray,
                     alpha: float, fov_deg: float) -> np.ndarray:
    """e(phi', phi_t) of Eq. (7) as a sum (see the module notes), (C,), lower is better."""
    if not 0.0 <= alpha <= 1.0:
        raise ValueError("alpha must lie in [0, 1]")
    tau = seen_score(candidates_deg, visited_deg, fov_deg)
    dist = angle_between(np.asarray(candidates_deg, float), np.asarray(current_deg, float)) / 180.0
    return alpha * tau + (1.0 - alpha) * dist


def next_target(current_deg: np.ndarray, visited_deg: np.ndarray, candidates_deg: np.ndarray,
                alpha: float, fov_deg: float) -> np.ndarray:
    """Eq. (6): the candidate viewpoint (2,) of least exploration cost."""
    cost = exploration_cost(candidates_deg, current_deg, visited_deg, alpha, fov_deg)
    return np.asarray(candidates_deg, float)[int(np.argmin(cost))]


def path(from_deg: np.ndarray, to_deg: np.ndarray, step_deg: float) -> np.ndarray:
    """Viewpoints along the great circle from `from` to `to`, every <= step_deg: (S, 2),
    the end point included, the start excluded (S >= 1)."""
    a = to_unit(np.asarray(from_deg, float))
    b = to_unit(np.asarray(to_deg, float))
    ang = float(np.arccos(np.clip(a @ b, -1.0, 1.0)))
    n = max(1, int(np.ceil(np.degrees(ang) / step_deg)))
    if ang < 1e-9:
        return normalize(np.asarray(to_deg, float)[None, :])
    ts = np.arange(1, n + 1) / n
    # Spherical linear interpolation: equal angular steps along the great circle.
    pts = (np.sin((1 - ts)[:, None] * ang) * a + np.sin(ts[:, None] * ang) * b) / np.sin(ang)
    return from_unit(pts)


@dataclass(frozen=True)
class ExplorationConfig:
    """Settings of the in-hand exploration.

    alpha: Eq. (7) trade-off (high = coarse, fast exploration). fov_deg: Eq. (8)'s field of
    view. step_deg: the largest viewpoint change between two frames. candidates: (n_el, n_az)
    raster of targets over the region. max_frames: frames to look at in all. keyframe_threshold:
    Lab/Fourier feature distance from the last keyframe that makes a new keyframe.
    keyframe_gap_deg: a frame farther than this from every keyframe is kept too (not in the
    paper: where an object looks alike over a wide range, e.g. the side of a plain cup turned
    about its axis, visual change alone leaves the range without keyframes, and the
    view-estimate map there would be interpolated from views that look different).
    coverage: stop once every candidate has tau >= coverage.
    fill_gap_deg: then (not in the paper) go on to every point of a `fill_grid` raster of the
        region that is farther than this from every keyframe, nearest first, until none is
        or max_frames is reached (0 turns it off). Eq. (8)'s coverage is only checked at the
        candidates, and the holes between them stayed without keyframes: measured on one cup,
        the side views at elevation 80-90 and azimuth 180-225 were 12-16 degrees from its
        nearest keyframe, whose view (from elevation 75, the opening in sight) its map showed
        there, and the variance criterion kept sending the hand to that spurious difference.
    fill_grid: (n_el, n_az) of that raster (about 3 degrees, the maps' own cell size).
    """

    alpha: float = 0.7
    fov_deg: float = 25.0
    step_deg: float = 4.0
    candidates: tuple[int, int] = (10, 14)
    max_frames: int = 320
    keyframe_threshold: float = 0.5
    keyframe_gap_deg: float = 8.0
    coverage: float = 0.6
    fill_gap_deg: float = 8.0
    fill_grid: tuple[int, int] = (31, 44)
    region: ViewRegion = field(default_factory=lambda: PAPER_REGION)


@dataclass
class Exploration:
    """What exploring one object yields.

    keyframe_viewpoints (F, 2) degrees (measured); keyframe_features (F, D) float32;
    frame_viewpoints (T, 2) every frame looked at; heldout_viewpoints (H, 2) and
    heldout_features (H, D): some non-keyframe views, for calibrating the likelihood scale.
    """

    keyframe_viewpoints: np.ndarray
    keyframe_features: np.ndarray
    frame_viewpoints: np.ndarray
    heldout_viewpoints: np.ndarray
    heldout_features: np.ndarray


LookFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""look(commanded viewpoint (2,) degrees) -> (RGB image (H, W, 3) uint8, measured viewpoint (2,))."""


def explore(rng: np.random.Generator, look: LookFn, start_deg: np.ndarray,
            config: ExplorationConfig = ExplorationConfig(),
            features: FeatureConfig | None = None,
            background: BackgroundConfig | None = None,
            heldout_every: int = 5) -> Exploration:
    """Explore one object (Sec. IV): targets by Eq. (6), keyframes by visual change.

    Every `heldout_every`-th non-keyframe frame is segmented too and kept as a held-out
    observation (to calibrate the likelihood scale against the learned maps).
    """
    features = features or FeatureConfig()
    background = background or BackgroundConfig()
    cands = config.region.grid(*config.candidates)
    current = np.asarray(start_deg, float)
    img, measured = look(current)
    visited = [measured]
    kf_vp, kf_feat = [measured], [view_features(*remove_background(img, rng, background), features)]
    last_key = keyframe_feature(img[_inner(img.shape, background)])
    ho_vp: list[np.ndarray] = []
    ho_feat: list[np.ndarray] = []
    frames = 1
    since = 0

    def take(vp: np.ndarray) -> np.ndarray:
        """Look at vp; keep the frame as a keyframe, a held-out view, or neither."""
        nonlocal last_key, frames, since
        img, measured = look(vp)
        frames += 1
        visited.append(measured)
        kf = keyframe_feature(img[_inner(img.shape, background)])
        gap = float(np.min(angle_between(np.asarray(kf_vp), measured)))
        if np.linalg.norm(kf - last_key) > config.keyframe_threshold or gap > config.keyframe_gap_deg:
            last_key = kf
            kf_vp.append(measured)
            kf_feat.append(view_features(*remove_background(img, rng, background), features))
        else:
            since += 1
            if since % heldout_every == 0:
                ho_vp.append(measured)
                ho_feat.append(view_features(*remove_background(img, rng, background), features))
        return measured

    while frames < config.max_frames:
        tau = seen_score(cands, np.asarray(visited), config.fov_deg)
        if np.all(tau >= config.coverage):
            break
        target = next_target(measured, np.asarray(visited), cands, config.alpha, config.fov_deg)
        for vp in path(current, target, config.step_deg):
            measured = take(vp)
            if frames >= config.max_frames:
                break
        current = target
    if config.fill_gap_deg > 0:
        # Fill the holes between the candidates: the nearest raster point still farther than
        # fill_gap_deg from every keyframe, until there is none. A point is tried once (a
        # target the wrist cannot reach closely must not hold the loop).
        fine = config.region.grid(*config.fill_grid)
        tried = np.zeros(len(fine), bool)
        while frames < config.max_frames:
            gap = np.min(angle_between(fine[:, None, :], np.asarray(kf_vp)[None, :, :]), axis=1)
            open_ = (gap > config.fill_gap_deg) & ~tried
            if not open_.any():
                break
            cand = np.flatnonzero(open_)
            i = cand[int(np.argmin(angle_between(fine[cand], current)))]
            tried[i] = True
            for vp in path(current, fine[i], config.step_deg):
                measured = take(vp)
                if frames >= config.max_frames:
                    break
            current = fine[i]
    d = features.size
    return Exploration(np.asarray(kf_vp, float), np.asarray(kf_feat, np.float32),
                       np.asarray(visited, float), np.asarray(ho_vp, float).reshape(-1, 2),
                       np.asarray(ho_feat, np.float32).reshape(-1, d))


def _inner(shape: tuple[int, ...], background: BackgroundConfig) -> tuple[slice, slice]:
    (i0, i1, j0, j1), _ = rectangles(shape[:2], background)
    return slice(i0, i1), slice(j0, j1)
