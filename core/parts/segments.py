"""Smooth surface segments of a cloud: the regions a part must not cross.

A naive part (every point within r of a centre) straddles two objects wherever they touch.
Parts are kept inside one *segment*: a connected region of the cloud in which neighbouring
points (closer than `neighbour` m) have similar normals (no crease, e.g. a box edge or the
step between a tall and a short object) and similar hue (no colour edge). Depth
discontinuities separate points in 3-D already. This is an addition to van Hoof et al.
(2014), whose parts were plain balls; it rests on the assumption that touching objects
differ in surface orientation or colour where they meet, as most household objects do.
Segments smaller than `min_size` points (a dark texture blob, a sliver) are merged into the
neighbouring segment they share most neighbours with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from core.parts.cloud import Cloud


@dataclass(frozen=True)
class SegmentConfig:
    """Attributes:
        neighbour: points closer than this are neighbours, metres.
        max_normal_deg: largest normal change between neighbours, degrees.
        max_hue: largest hue difference between neighbours (hue in [0, 1)), when both are
            coloured (chroma >= min_chroma).
        min_chroma: below this chroma a point's hue is not trusted and it joins any neighbour.
        min_size: smaller segments are merged into a neighbour.
    """

    neighbour: float = 0.0085
    max_normal_deg: float = 35.0
    max_hue: float = 0.04
    min_chroma: float = 0.02
    min_size: int = 25


def segment(cloud: Cloud, config: SegmentConfig | None = None) -> np.ndarray:
    """(M,) int64 segment id per point (0..S-1), by the rules of the module docstring."""
    cfg = config or SegmentConfig()
    m = len(cloud)
    if m == 0:
        return np.zeros(0, np.int64)
    pairs = cKDTree(cloud.points).query_pairs(cfg.neighbour, output_type="ndarray")
    if len(pairs) == 0:
        return np.arange(m, dtype=np.int64)
    i, j = pairs[:, 0], pairs[:, 1]
    n = cloud.normals
    ok_normal = np.sum(n[i] * n[j], axis=1) >= np.cos(np.deg2rad(cfg.max_normal_deg))
    dh = np.abs(cloud.hue[i] - cloud.hue[j])
    dh = np.minimum(dh, 1.0 - dh)
    coloured = (cloud.chroma[i] >= cfg.min_chroma) & (cloud.chroma[j] >= cfg.min_chroma)
    ok_hue = ~coloured | (dh <= cfg.max_hue)
    keep = ok_normal & ok_hue
    g = coo_matrix((np.ones(int(keep.sum())), (i[keep], j[keep])), shape=(m, m))
    _, lab = connected_components(g, directed=False)
    # Merge small segments into the big neighbour they share most neighbour pairs with
    # (geometric adjacency only); a few rounds reach small segments inside small segments.
    a, b = np.r_[i, j], np.r_[j, i]
    for _ in range(3):
        sizes = np.bincount(lab)
        small = sizes < cfg.min_size
        sel = small[lab[a]] & ~small[lab[b]]
        if not np.any(sel):
            break
        s_small, s_big = lab[a[sel]], lab[b[sel]]
        pair, count = np.unique(np.c_[s_small, s_big], axis=0, return_counts=True)
        # for every small segment, the big one with the largest count
        order = np.lexsort((-count, pair[:, 0]))
        pair = pair[order]
        first = np.r_[True, pair[1:, 0] != pair[:-1, 0]]
        target = np.arange(len(sizes))
        target[pair[first, 0]] = pair[first, 1]
        lab = target[lab]
    _, lab = np.unique(lab, return_inverse=True)
    return lab.astype(np.int64)
