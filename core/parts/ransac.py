"""Rigid transforms from 3-D point matches: SVD fit and RANSAC (van Hoof et al. 2014, Sec. III-B).

"We use RANSAC to find the rigid 3-D transformation of the local coordinate frame that explains
most key-point matches. In each iteration, a homogeneous transform is fitted using singular
value decomposition; 100 iterations. The transformation with the highest number of inliers is
accepted if it exceeds a fixed threshold (a quarter of all matches with a minimum of six). We
refit the transformation using all found inliers; the refitted transformation is accepted if
it has a higher number of inliers."
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class RigidFit:
    """A rigid transform q = R p + t and its support.

    Attributes:
        R: (3, 3) rotation. t: (3,) translation, metres.
        inliers: (M,) bool over the matches.
        refit_kept: True when the refit on the inliers replaced the best sample's transform.
    """

    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    refit_kept: bool

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    def apply(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) points transformed."""
        return np.asarray(p) @ self.R.T + self.t


def fit_rigid(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares R, t with Q ~ R P + t for (M, 3) matched points, M >= 3 (Kabsch/Umeyama
    by SVD of the cross-covariance, with the reflection fixed)."""
    P = np.asarray(P, float)
    Q = np.asarray(Q, float)
    if P.shape != Q.shape or P.ndim != 2 or P.shape[1] != 3 or len(P) < 3:
        raise ValueError("fit_rigid needs two (M, 3) arrays with M >= 3")
    cp, cq = P.mean(axis=0), Q.mean(axis=0)
    H = (P - cp).T @ (Q - cq)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    D = np.diag([1.0, 1.0, d if d != 0 else 1.0])
    R = Vt.T @ D @ U.T
    return R, cq - R @ cp


def rotation_degrees(R: np.ndarray) -> np.ndarray | float:
    """Angle of rotation, degrees, of a (3, 3) matrix or a (..., 3, 3) stack."""
    R = np.asarray(R, float)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    a = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    return float(a) if np.ndim(a) == 0 else a


def _fit_batch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`fit_rigid` for a batch: (I, k, 3) point sets -> (I, 3, 3) R and (I, 3) t."""
    ca, cb = A.mean(axis=1), B.mean(axis=1)
    H = np.einsum("ikx,iky->ixy", A - ca[:, None], B - cb[:, None])
    U, _, Vt = np.linalg.svd(H)
    V = np.transpose(Vt, (0, 2, 1))
    d = np.sign(np.linalg.det(V @ np.transpose(U, (0, 2, 1))))
    d[d == 0] = 1.0
    D = np.zeros((len(A), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = V @ D @ np.transpose(U, (0, 2, 1))
    return R, cb - np.einsum("kij,kj->ki", R, ca)


def ransac_rigid(
    P: np.ndarray,
    Q: np.ndarray,
    rng: np.random.Generator,
    *,
    iterations: int = 100,
    threshold: float = 0.01,
    min_inliers: int = 6,
    inlier_fraction: float = 0.25,
) -> RigidFit | None:
    """The rigid transform explaining most of the matches P[k] -> Q[k], or None.

    Each of `iterations` rounds fits a transform by SVD to 3 random matches and counts the
    inliers (residual < `threshold` m). The best is accepted when its inliers reach
    max(`min_inliers`, `inlier_fraction` * M); it is then refitted on its inliers, and the
    refit kept if it has more inliers. None when no transform is acceptable (the part is
    "not seen"). Degenerate samples (collinear points) are skipped.
    """
    P = np.asarray(P, float)
    Q = np.asarray(Q, float)
    if P.shape != Q.shape or (P.ndim != 2 or P.shape[1] != 3):
        raise ValueError("ransac_rigid needs two (M, 3) arrays of matched points")
    m = len(P)
    need = max(int(min_inliers), int(np.ceil(inlier_fraction * m)))
    if m < 3 or m < need:
        return None
    # The 100 minimal fits are done as one batch: the same result as a loop over them, an
    # order of magnitude faster in numpy.
    # 3 distinct matches per iteration: the 3 smallest of m uniform keys are a uniform draw
    # without replacement
    idx = np.argpartition(rng.random((int(iterations), m)), 2, axis=1)[:, :3]
    A, B = P[idx], Q[idx]  # (I, 3, 3): sample, point, xyz
    area = np.linalg.norm(np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0]), axis=1)
    ok = area >= 1e-8  # collinear samples define no rotation
    best_R, best_t, best_in = None, None, None
    best_n = -1
    if np.any(ok):
        R, t = _fit_batch(A[ok], B[ok])
        res = np.linalg.norm(np.einsum("kij,mj->kmi", R, P) + t[:, None, :] - Q[None], axis=2)
        inl = res < threshold
        counts = inl.sum(axis=1)
        k = int(np.argmax(counts))  # the first best, as a loop keeping strict improvements
        best_R, best_t, best_in, best_n = R[k], t[k], inl[k], int(counts[k])
    if best_in is None or best_n < need:
        return None
    refit_kept = False
    if best_n >= 3:
        R2, t2 = fit_rigid(P[best_in], Q[best_in])
        inl2 = np.linalg.norm(P @ R2.T + t2 - Q, axis=1) < threshold
        if int(inl2.sum()) > best_n:
            best_R, best_t, best_in, refit_kept = R2, t2, inl2, True
    return RigidFit(best_R, best_t, best_in, refit_kept)
