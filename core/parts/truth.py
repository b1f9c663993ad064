"""Ground truth for evaluating the tracker, from the simulator's per-pixel link labels.

Never used by inference: the simulator (or a labelled recording) gives each cloud point the
rigid link it lies on and every link's pose; from these a part gets its object (the majority
over its points; an articulated object is one object), its purity, the link that carries it
and so its true motion and position.
"""

from __future__ import annotations

import numpy as np

from core.parts.ransac import rotation_degrees


def part_links(members: list[np.ndarray], point_links: np.ndarray, link_object: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per part: majority link (-1 if none), majority object (-1), and purity (share of the
    part's labelled points on its majority object; NaN for a part with no points).

    Args:
        members: N arrays of cloud indices. point_links: (M,) link per cloud point (-1 none).
        link_object: (L,) object of each link.
    """
    n = len(members)
    link = np.full(n, -1, np.int64)
    obj = np.full(n, -1, np.int64)
    purity = np.full(n, np.nan)
    for i, idx in enumerate(members):
        lab = point_links[idx]
        lab = lab[lab >= 0]
        if len(lab) == 0:
            continue
        objs = link_object[lab]
        counts = np.bincount(objs)
        obj[i] = int(np.argmax(counts))
        purity[i] = counts[obj[i]] / len(lab)
        on = lab[objs == obj[i]]
        link[i] = int(np.argmax(np.bincount(on)))
    return link, obj, purity


def anchor_points(centres: np.ndarray, links: np.ndarray, link_poses: np.ndarray) -> np.ndarray:
    """(N, 3) part centres in their links' frames (NaN where the link is -1)."""
    out = np.full((len(centres), 3), np.nan)
    for i, lk in enumerate(links):
        if lk >= 0:
            T = link_poses[lk]
            out[i] = T[:3, :3].T @ (centres[i] - T[:3, 3])
    return out


def true_positions(anchors: np.ndarray, links: np.ndarray, link_poses: np.ndarray) -> np.ndarray:
    """(N, 3) where the anchors are now, robot frame (NaN where unknown)."""
    out = np.full((len(anchors), 3), np.nan)
    ok = links >= 0
    T = link_poses[links[ok]]
    out[ok] = np.einsum("nij,nj->ni", T[:, :3, :3], anchors[ok]) + T[:, :3, 3]
    return out


def true_rotations(links: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(N,) degrees each part's link turned between two sets of link poses (NaN where the
    link is -1)."""
    out = np.full(len(links), np.nan)
    ok = links >= 0
    R = after[links[ok], :3, :3] @ np.swapaxes(before[links[ok], :3, :3], -1, -2)
    out[ok] = rotation_degrees(R)
    return out
