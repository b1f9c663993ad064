"""The vision-only baseline: k-nearest-neighbour matching against all keyframes (Sec. VI).

The paper's "without proprioception": each view is matched alone against the keyframes of
every object, with no use of how the views relate on the view sphere. Over a sequence the
per-view votes are combined as independent evidence (a naive-Bayes product of smoothed vote
shares), which gives an object distribution and an entropy per iteration comparable with the
particle filter's.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class KnnRecogniser:
    """k-NN over keyframe features (Euclidean = Hellinger, see features.py).

    features: (F, D) keyframe features of all objects; labels: (F,) object indices 0..K-1.
    smoothing: pseudo-votes per object, so a single view never rules an object out.
    """

    def __init__(self, features: np.ndarray, labels: np.ndarray, n_objects: int,
                 smoothing: float = 0.2) -> None:
        f = np.asarray(features, dtype=np.float64)
        lab = np.asarray(labels, dtype=np.int64)
        if f.ndim != 2 or lab.shape != (f.shape[0],) or f.shape[0] == 0:
            raise ValueError(f"need (F, D) features and (F,) labels, got {f.shape}, {lab.shape}")
        if lab.min() < 0 or lab.max() >= n_objects:
            raise ValueError("labels must lie in 0..n_objects-1")
        if smoothing <= 0:
            raise ValueError("smoothing must be positive")
        self.tree = cKDTree(f)
        self.labels = lab
        self.n_objects = int(n_objects)
        self.smoothing = float(smoothing)

    def votes(self, z: np.ndarray, k: int) -> np.ndarray:
        """Vote counts (K,) of the k nearest keyframes of one view z (D,)."""
        if k < 1:
            raise ValueError("k must be at least 1")
        kk = min(k, len(self.labels))
        _, idx = self.tree.query(np.asarray(z, dtype=np.float64), k=kk)
        return np.bincount(self.labels[np.atleast_1d(idx)], minlength=self.n_objects).astype(float)

    def view_log_probabilities(self, z: np.ndarray, k: int) -> np.ndarray:
        """log of the smoothed vote shares (K,) of one view."""
        v = self.votes(z, k) + self.smoothing
        return np.log(v / v.sum())

    def sequence_probabilities(self, views: np.ndarray, k: int) -> np.ndarray:
        """P(object) after each prefix of a sequence of views (T, D): (T, K), rows sum to 1."""
        views = np.asarray(views, dtype=np.float64)
        acc = np.zeros(self.n_objects)
        out = np.empty((len(views), self.n_objects))
        for t, z in enumerate(views):
            acc = acc + self.view_log_probabilities(z, k)
            p = np.exp(acc - acc.max())
            out[t] = p / p.sum()
        return out

    def classify(self, z: np.ndarray, k: int) -> int:
        """The majority object of one view (ties go to the nearest keyframe's object)."""
        kk = min(k, len(self.labels))
        _, idx = self.tree.query(np.asarray(z, dtype=np.float64), k=kk)
        idx = np.atleast_1d(idx)
        v = np.bincount(self.labels[idx], minlength=self.n_objects)
        best = np.flatnonzero(v == v.max())
        if len(best) == 1:
            return int(best[0])
        for i in idx:  # nearest first
            if self.labels[i] in best:
                return int(self.labels[i])
        return int(best[0])
