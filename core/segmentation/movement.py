"""The movement and observation models of van Hoof et al. (2014), Sec. III-C.

Objects move with unknown rates theta_p (pushed) and theta_np (not pushed); a part is seen
moving with rate theta_m if its object moved and theta_nm if not. Each rate has a Beta(1, 1)
prior and is marginalised in closed form: for n1 successes and n0 failures,
int theta^n1 (1 - theta)^n0 dtheta = B(1 + n1, 1 + n0).

The sufficient statistics are eight counts, always in this order:
    (pushed & moved, pushed & still, not pushed & moved, not pushed & still,
     seen moving | moved, seen still | moved, seen moving | still, seen still | still)
over (object, step) pairs for the first four and observed (part, step) pairs for the rest.
Unseen parts (-1) are left out of the observation counts, not counted as still.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import betaln

RATE_NAMES = ("theta_p", "theta_np", "theta_m", "theta_nm")


@dataclass(frozen=True)
class Rates:
    """Fixed movement/observation rates (probabilities in (0, 1)), e.g. MAP values (Sec. IV-C)."""

    theta_p: float
    theta_np: float
    theta_m: float
    theta_nm: float

    def __post_init__(self) -> None:
        for name in RATE_NAMES:
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"{name} must lie strictly between 0 and 1, got {v}")

    def as_array(self) -> np.ndarray:
        return np.array([self.theta_p, self.theta_np, self.theta_m, self.theta_nm])


def log_marginal(counts: np.ndarray, rates: Rates | None = None) -> np.ndarray:
    """log p(m | a, s) + log p(o | m) from the eight counts (..., 8).

    Collapsed (Beta(1,1) priors) when `rates` is None, else the plain Bernoulli likelihood.
    """
    c = np.asarray(counts, dtype=float)
    n1, n0 = c[..., 0::2], c[..., 1::2]
    if rates is None:
        return betaln(1.0 + n1, 1.0 + n0).sum(axis=-1)
    th = rates.as_array()
    return (n1 * np.log(th) + n0 * np.log1p(-th)).sum(axis=-1)


def canonical_rates(rates: np.ndarray) -> np.ndarray:
    """Resolve the label-switching symmetry m <-> 1 - m of the model.

    With symmetric priors, (theta_p, theta_np, theta_m, theta_nm) and
    (1 - theta_p, 1 - theta_np, theta_nm, theta_m) explain the data equally well. The canonical
    orientation is the one in which a moved object's parts are seen moving more often than a
    still object's (theta_m >= theta_nm). Works row-wise on (..., 4).
    """
    r = np.array(rates, dtype=float, copy=True)
    flip = r[..., 2] < r[..., 3]
    flipped = np.stack([1 - r[..., 0], 1 - r[..., 1], r[..., 3], r[..., 2]], axis=-1)
    r[flip] = flipped[flip]
    return r


def posterior_mean_rates(counts: np.ndarray) -> np.ndarray:
    """(..., 4) posterior means (1 + n1) / (2 + n1 + n0) of the rates given the counts."""
    c = np.asarray(counts, dtype=float)
    return (1.0 + c[..., 0::2]) / (2.0 + c[..., 0::2] + c[..., 1::2])
