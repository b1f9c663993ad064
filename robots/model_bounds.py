"""Bounding boxes of the user's models, measured on the bodies pybullet builds from them.

The scene builder needs a footprint for every object (to place clusters touching, to refuse
overlaps) before any simulation runs, so each model is loaded once in a throw-away DIRECT
client with its origin at 0 and yaw 0, and the union of its links' boxes is kept. Cached by
(kind, path, scale, file time).
"""

from __future__ import annotations

import functools
import os
from typing import Any

import numpy as np


def spawn_model(pb: Any, cid: int, kind: str, path: str, scale: float, mass: float,
                position: list[float], quat: list[float]) -> int:
    """The body of a model in client `cid` (a URDF keeps its own masses; a mesh is one rigid
    body of `mass` kg with the mesh as its collision and visual shape)."""
    if kind == "urdf":
        return pb.loadURDF(path, position, quat, globalScaling=float(scale), physicsClientId=cid)
    col = pb.createCollisionShape(pb.GEOM_MESH, fileName=path, meshScale=[scale] * 3,
                                  physicsClientId=cid)
    vis = pb.createVisualShape(pb.GEOM_MESH, fileName=path, meshScale=[scale] * 3,
                               physicsClientId=cid)
    if col < 0 or vis < 0:
        raise RuntimeError("pybullet could not read the mesh")
    return pb.createMultiBody(float(mass), col, vis, position, quat, physicsClientId=cid)


@functools.lru_cache(maxsize=256)
def _box(kind: str, path: str, scale: float, mtime: float) -> tuple[float, ...]:
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        try:
            body = spawn_model(pb, cid, kind, path, scale, 0.0, [0, 0, 0], [0, 0, 0, 1])
        except pb.error as exc:
            raise RuntimeError(str(exc)) from None
        if body < 0:
            raise RuntimeError("pybullet could not load it")
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for link in range(-1, pb.getNumJoints(body, physicsClientId=cid)):
            a, b = pb.getAABB(body, link, physicsClientId=cid)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        # pybullet pads boxes by its collision margin; a few millimetres do not matter here
        ext = hi - lo
        if not np.all(np.isfinite(ext)) or np.any(ext <= 1e-4) or np.any(ext > 2.0):
            raise ValueError(f"its size {np.round(ext, 4).tolist()} m is not a tabletop object's")
        centre = (lo + hi) / 2
        return (float(ext[0]), float(ext[1]), float(ext[2]), float(centre[0]), float(centre[1]),
                float(lo[2]))
    finally:
        pb.disconnect(physicsClientId=cid)


def model_box(model: Any) -> tuple[float, ...]:
    """(length, width, height, dx, dy, z_bottom) of a `robots.scene.Model` at yaw 0 with its
    origin at 0 (metres). RuntimeError when pybullet cannot load it; ValueError for a size no
    tabletop object has (a model in millimetres, say: give `scale`)."""
    return _box(model.kind, model.path, float(model.scale), os.path.getmtime(model.path))
