"""SIFT key points lifted to 3-D, and descriptor matching (van Hoof et al. 2014, Sec. III-B).

Key points are detected on each view's grey image, only where the pixel shows an object above
the table (the table and the robot carry no parts), and placed in the robot frame with the
pixel's depth. Matching uses Lowe's ratio test on L2 distances.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.parts.cloud import View, camera_points, object_mask


@dataclass(frozen=True, eq=False)
class Keypoints:
    """Attributes:
        points: (M, 3) robot frame, metres. descriptors: (M, 128) float32.
        view: (M,) index of the view each came from.
    """

    points: np.ndarray
    descriptors: np.ndarray
    view: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def take(self, index: np.ndarray) -> Keypoints:
        return Keypoints(self.points[index], self.descriptors[index], self.view[index])

    @staticmethod
    def empty() -> Keypoints:
        return Keypoints(np.zeros((0, 3)), np.zeros((0, 128), np.float32), np.zeros(0, np.int64))


def detect(views: list[View] | tuple[View, ...], *, table_height: float = 0.0,
           table_margin: float = 0.006, n_features: int = 0,
           contrast_threshold: float = 0.03) -> Keypoints:
    """SIFT key points of all views (object pixels only), in the robot frame.

    `n_features` = 0 keeps all; `contrast_threshold` is OpenCV's (its default 0.04; lower
    gives denser key points on small image regions)."""
    sift = cv2.SIFT_create(nfeatures=n_features, contrastThreshold=contrast_threshold)
    pts, desc, vid = [], [], []
    for k, view in enumerate(views):
        mask = object_mask(view, table_height, table_margin)
        # Key points on the silhouette describe the background as much as the object.
        mask_u8 = cv2.erode(mask.astype(np.uint8) * 255, np.ones((3, 3), np.uint8))
        grey = cv2.cvtColor(np.ascontiguousarray(view.rgb), cv2.COLOR_RGB2GRAY)
        kps, d = sift.detectAndCompute(grey, mask_u8)
        if not kps:
            continue
        uv = np.array([kp.pt for kp in kps])
        ui = np.clip(np.floor(uv[:, 0]).astype(int), 0, view.depth.shape[1] - 1)
        vi = np.clip(np.floor(uv[:, 1]).astype(int), 0, view.depth.shape[0] - 1)
        ok = mask[vi, ui]
        if not np.any(ok):
            continue
        P = camera_points(view.depth, view.K)[vi[ok], ui[ok]]
        T = np.asarray(view.T_robot_camera, float)
        pts.append(P @ T[:3, :3].T + T[:3, 3])
        desc.append(d[ok].astype(np.float32))
        vid.append(np.full(int(ok.sum()), k, np.int64))
    if not pts:
        return Keypoints.empty()
    return Keypoints(np.concatenate(pts), np.concatenate(desc), np.concatenate(vid))


def match(query: np.ndarray, train: np.ndarray, ratio: float = 0.8) -> np.ndarray:
    """(K, 2) index pairs (query, train) passing Lowe's ratio test, for (Mq, 128) and
    (Mt, 128) float32 descriptors."""
    if len(query) == 0 or len(train) < 2:
        return np.zeros((0, 2), np.int64)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    knn = bf.knnMatch(np.ascontiguousarray(query, np.float32),
                      np.ascontiguousarray(train, np.float32), k=2)
    out = [(m[0].queryIdx, m[0].trainIdx) for m in knn
           if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    return np.array(out, np.int64).reshape(-1, 2)
