"""Fusing RGB-D views into one point cloud in the robot frame, without the table.

Van Hoof et al. (2014) Sec. III-A: percepts from several viewpoints are integrated and the
(known) table plane is removed. Each view is back-projected with its intrinsics and camera
pose; per-pixel surface normals come from the depth image (cross product of the central
differences of the back-projected points), turned towards the camera. The fused cloud is
thinned on a voxel grid (one representative point per voxel) so that later steps cost the
same however many views overlap.

Frames: camera frames follow OpenCV (x right, y down, z forward); `T_robot_camera` maps camera
to robot coordinates; metres throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True, eq=False)
class View:
    """One RGB-D image as perception sees it.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float metres along the optical axis, 0 = no depth.
        K: (3, 3) pinhole intrinsics, pixels.
        T_robot_camera: (4, 4) camera pose in the robot frame.
        valid: (H, W) bool pixels that may be used (e.g. not the robot itself), or None.
        labels: (H, W) int ground-truth link per pixel (-1 none), or None. Carried along for
            evaluation only; nothing in inference reads it.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_robot_camera: np.ndarray
    valid: np.ndarray | None = None
    labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        h, w = np.shape(self.depth)
        if np.shape(self.rgb) != (h, w, 3):
            raise ValueError(f"rgb must be {h} x {w} x 3, got {list(np.shape(self.rgb))}")
        if np.shape(self.K) != (3, 3) or np.shape(self.T_robot_camera) != (4, 4):
            raise ValueError("K must be 3 x 3 and T_robot_camera 4 x 4")
        for name in ("valid", "labels"):
            a = getattr(self, name)
            if a is not None and np.shape(a) != (h, w):
                raise ValueError(f"{name} must be {h} x {w}")


@dataclass(frozen=True, eq=False)
class Cloud:
    """A fused, table-free cloud (one point per occupied voxel).

    Attributes:
        points: (M, 3) robot frame, metres.
        normals: (M, 3) unit surface normals, towards the camera that saw the point.
        rgb: (M, 3) uint8 colours.
        hue: (M,) hue in [0, 1); chroma: (M,) max-min of RGB in [0, 1].
        labels: (M,) int ground-truth link (-1 none); all -1 when the views carry none.
    """

    points: np.ndarray
    normals: np.ndarray
    rgb: np.ndarray
    hue: np.ndarray
    chroma: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


def camera_points(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) camera-frame points of every pixel (pixel centres), metres."""
    h, w = depth.shape
    u = np.arange(w, dtype=np.float64) + 0.5
    v = np.arange(h, dtype=np.float64) + 0.5
    z = depth.astype(np.float64)
    x = (u[None, :] - K[0, 2]) / K[0, 0] * z
    y = (v[:, None] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=-1)


def pixel_normals(P_camera: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals from (H, W, 3) camera points, facing the camera; zeros where a
    neighbour lacks depth."""
    P = P_camera
    dx = np.zeros_like(P)
    dy = np.zeros_like(P)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), 0.0)
    flip = np.sum(n * P, axis=-1) > 0
    n[flip] *= -1
    z = P[..., 2]
    bad = np.zeros(z.shape, bool)
    bad[:, 1:-1] |= (z[:, 2:] <= 0) | (z[:, :-2] <= 0)
    bad[1:-1] |= (z[2:] <= 0) | (z[:-2] <= 0)
    bad[[0, -1], :] = True
    bad[:, [0, -1]] = True
    n[bad] = 0.0
    return n


def hue_chroma(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hue in [0, 1) and chroma (max - min) in [0, 1] of (..., 3) uint8 colours."""
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb.reshape(-1, 1, 3)), cv2.COLOR_RGB2HSV_FULL)
    hue = hsv[:, 0, 0].astype(np.float64) / 256.0
    c = rgb.reshape(-1, 3).astype(np.float64)
    chroma = (c.max(axis=1) - c.min(axis=1)) / 255.0
    return hue.reshape(rgb.shape[:-1]), chroma.reshape(rgb.shape[:-1])


def object_mask(view: View, table_height: float, table_margin: float) -> np.ndarray:
    """(H, W) bool: valid pixels with depth whose point lies above the table plane."""
    P = camera_points(view.depth, view.K)
    T = np.asarray(view.T_robot_camera, float)
    z_robot = P @ T[2, :3] + T[2, 3]
    mask = (view.depth > 0) & (z_robot > table_height + table_margin)
    if view.valid is not None:
        mask &= view.valid
    return mask


def fuse(views: list[View] | tuple[View, ...], *, table_height: float = 0.0,
         table_margin: float = 0.006, voxel: float = 0.004) -> Cloud:
    """Back-project every view, drop the table (points at most `table_margin` m above the
    plane z = `table_height`) and invalid pixels, and keep one point per `voxel` m cube.

    Raises ValueError for no views."""
    if len(views) == 0:
        raise ValueError("at least one view is needed")
    pts, nrm, col, lab = [], [], [], []
    for view in views:
        P = camera_points(view.depth, view.K)
        N = pixel_normals(P)
        mask = object_mask(view, table_height, table_margin)
        T = np.asarray(view.T_robot_camera, float)
        R, t = T[:3, :3], T[:3, 3]
        pts.append(P[mask] @ R.T + t)
        nrm.append(N[mask] @ R.T)
        col.append(np.asarray(view.rgb)[mask])
        lab.append(np.asarray(view.labels)[mask] if view.labels is not None
                   else np.full(int(mask.sum()), -1))
    points = np.concatenate(pts)
    normals = np.concatenate(nrm)
    rgb = np.concatenate(col).astype(np.uint8)
    labels = np.concatenate(lab).astype(np.int64)
    if len(points):
        # Prefer points with a valid normal as a voxel's representative.
        has_normal = np.linalg.norm(normals, axis=1) > 0.5
        order = np.argsort(~has_normal, kind="stable")
        keys = np.floor(points[order] / voxel).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        keep = np.sort(order[first])
        points, normals, rgb, labels = points[keep], normals[keep], rgb[keep], labels[keep]
    hue, chroma = hue_chroma(rgb) if len(rgb) else (np.zeros(0), np.zeros(0))
    return Cloud(points, normals, rgb, hue, chroma, labels)
