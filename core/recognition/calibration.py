"""Per-region likelihood scales from held-out views (not in the paper).

The filter's likelihood (the corrected Eq. 12) divides the feature distance by one scale
sigma. How far a view falls from its own map is not the same everywhere: where the map is
interpolated well the distance is small, but near the pole of a box (the lid turns in the image
with the wrist's roll, which the (elevation, azimuth) view sphere does not model) and just
outside the taught region (the unknown grasp turn shifts the view by up to 10 degrees) it is
two to three times larger. One sigma for all makes the filter overconfident there: a wrong
object that happens to match better wins by many nats.

Here held-out views (taken as recognition takes them, with a random grasp, annotated with
their true viewpoint on the object) give each object a map of how large its distances are,
and the likelihood scale of a cell is that local size relative to the set's typical one:

    s[k, cell] = clip( rms_local(d) / rms_all(d), floor, cap )

with rms_local the root-mean-square distance of the `k_nearest` held-out views of object k
nearest the cell (weights 1 / (angle + smoothing_deg)), rms_all that of every held-out view of
the set. The floor (1 by default) means a region is never trusted *more* than the library's
sigma says; the cap bounds what a few bad views can do. `per_object=True` gives one scale per
object instead (its rms over the set's).

The average is broad on purpose (30 neighbours: with 120 views on the paper's region about
25 degrees around a cell). The regions to distrust are broad (the pole, a 10-degree band
at the region's edges); a distinguishing mark shows in a small patch, and its partly visible
views are far from the map too, so a fine-grained scale would also discount the very views
that tell the objects apart. The defaults (30 neighbours, floor 1, cap 4) were chosen on the
training set `robots/object_sets/tins.json`: 12 and 60 neighbours and caps 2 and 8 were
within 0.02 of them in mean planned accuracy, floor 0.5 within 0.04 either way
(docs/experiments.md).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from core.recognition.view_map import ViewMaps
from core.recognition.view_sphere import to_unit

HeldOut = tuple[np.ndarray, np.ndarray]
"""One object's held-out views: viewpoints (n, 2) degrees on its own view sphere, features (n, D)."""


def heldout_distances(maps: ViewMaps, views: list[HeldOut]) -> list[np.ndarray]:
    """||z - V_est[k, viewpoint]|| of every held-out view of object k against its own map,
    one (n_k,) array per object (views[k] belongs to object k)."""
    if len(views) != maps.n_objects:
        raise ValueError(f"need held-out views for each of the {maps.n_objects} objects, got {len(views)}")
    out = []
    for k, (vp, f) in enumerate(views):
        vp = np.asarray(vp, float).reshape(-1, 2)
        f = np.asarray(f, np.float32)
        if f.ndim != 2 or len(f) != len(vp):
            raise ValueError(f"object {k}: need (n, 2) viewpoints and (n, D) features, got {vp.shape}, {f.shape}")
        if len(vp) and f.shape[1] != maps.dim:
            raise ValueError(f"held-out features of object {k} have {f.shape[1]} dimensions, the maps {maps.dim}")
        exp, _ = maps.lookup(np.full(len(vp), k), vp)
        out.append(np.linalg.norm(exp.astype(np.float64) - f, axis=1))
    return out


def _local_rms(maps: ViewMaps, views: list[HeldOut], dists: list[np.ndarray], k_nearest: int,
               smoothing_deg: float) -> list[np.ndarray | None]:
    """Per object the weighted rms held-out distance of its `k_nearest` views nearest each map
    cell (weights 1 / (angle + smoothing_deg)), (n_el, n_az) float64; None without views."""
    grid = maps.grid
    cells = to_unit(grid.centres().reshape(-1, 2))
    out: list[np.ndarray | None] = []
    for (vp, _), d in zip(views, dists, strict=True):
        if d.size == 0:
            out.append(None)
            continue
        kk = min(k_nearest, d.size)
        chord, idx = cKDTree(to_unit(np.asarray(vp, float).reshape(-1, 2))).query(cells, k=kk)
        chord = np.asarray(chord).reshape(len(cells), kk)
        idx = np.asarray(idx).reshape(len(cells), kk)
        angle = np.degrees(2.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0)))
        w = 1.0 / (angle + smoothing_deg)
        local = np.sqrt(np.sum(w * d[idx] ** 2, axis=1) / np.sum(w, axis=1))
        out.append(local.reshape(grid.n_el, grid.n_az))
    return out


def _rms_all(dists: list[np.ndarray]) -> float:
    every = np.concatenate(dists) if dists else np.zeros(0)
    if every.size == 0:
        raise ValueError("no held-out views to calibrate the likelihood scale with")
    rms_all = float(np.sqrt(np.mean(every**2)))
    if rms_all <= 0:
        raise ValueError("held-out views match their maps exactly: nothing to calibrate")
    return rms_all


def scale_map(maps: ViewMaps, views: list[HeldOut], k_nearest: int = 30, smoothing_deg: float = 5.0,
              floor: float = 1.0, cap: float = 4.0, per_object: bool = False) -> np.ndarray:
    """The per-cell likelihood scale (K, n_el, n_az) float32 (see the module notes).

    views: per object its held-out views (objects without any get the floor); k_nearest and
    smoothing_deg: the local average; floor <= cap: the clip of the relative scale.
    """
    if not 0 < floor <= cap or k_nearest < 1 or smoothing_deg <= 0:
        raise ValueError("need 0 < floor <= cap, k_nearest >= 1 and smoothing_deg > 0")
    dists = heldout_distances(maps, views)
    rms_all = _rms_all(dists)
    out = np.full(maps.learned.shape, floor, np.float32)
    if per_object:
        for k, d in enumerate(dists):
            if d.size:
                out[k] = np.clip(np.sqrt(np.mean(d**2)) / rms_all, floor, cap)
        return out
    for k, local in enumerate(_local_rms(maps, views, dists, k_nearest, smoothing_deg)):
        if local is not None:
            out[k] = np.clip(local / rms_all, floor, cap)
    return out


def normalising_dims(maps: ViewMaps, views: list[HeldOut], sigma: float) -> float:
    """The D of the likelihood's normaliser -D log s (`particle_filter.FilterConfig.scale_dims`)
    that goes with the filter's sigma: E[d^2] / sigma^2 over the held-out views, d their
    distance to their own map. exp(-d^2 / 2 sigma^2) is a Gaussian density in D_f feature
    dimensions of noise tau per dimension raised to tau^2 / sigma^2, and D_f tau^2 = E[d^2]
    (at s = 1, where the scale map is measured relative to the set's rms distance)."""
    if not sigma > 0:
        raise ValueError("sigma must be positive")
    return _rms_all(heldout_distances(maps, views)) ** 2 / sigma**2


def with_scale(maps: ViewMaps, scale: np.ndarray | None) -> ViewMaps:
    """The same maps with a per-cell likelihood scale (None: without one)."""
    return ViewMaps(maps.grid, maps.features, maps.learned, scale)
