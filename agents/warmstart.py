"""The warm start's map, which every agent iterates on what it carries from one MPC
step to the next, and the check that it cannot blow up (Algorithm 1).

y and s are re-solved every step, so their warm start only has to be a good guess. The
ADMM variables z are not: each step shifts them onto the new horizon and relaxes them
(29), so the shift map M is applied to them once a step for the whole run, and any
eigenvalue of M above 1 compounds. A scenario whose map has one is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.config import HorizonConfig
from agents.sampled import shift_samples
from agents.splines import Basis

# Round-off allowance on the spectral radius; the stable maps measure ≤ 1 − 1e-3.
RADIUS_TOLERANCE = 1e-9
WARM_STARTS = ("projected", "extrapolated")


@dataclass(frozen=True, eq=False)
class CarriedMap:
    """M, iterated on the coefficients of z (and of y and s), and the polynomials it
    shifts exactly (the columns of V, an invariant subspace: M V = V C)."""

    M: np.ndarray
    V: np.ndarray

    @property
    def radius(self) -> float:
        """The spectral radius of M, by its two diagonal blocks in the basis of V and an
        orthonormal complement. On V the map is the exact shift of polynomials: C is
        triangular with ones on its diagonal, a Jordan block whose computed eigenvalues
        would scatter by ε^(1/3) (6e-6), so C's eigenvalues are read off its diagonal."""
        Q, _ = np.linalg.qr(self.V, mode="complete")
        k = self.V.shape[1]
        Vp = np.linalg.pinv(self.V)
        C = Vp @ self.M @ self.V
        invariant = np.linalg.norm(self.M @ self.V - self.V @ C) <= 1e-9 * np.linalg.norm(self.V)
        if not invariant or np.abs(np.tril(C, -1)).max(initial=0.0) > 1e-9:
            return float(np.abs(np.linalg.eigvals(self.M)).max())
        W = Q[:, k:]
        rest = np.abs(np.linalg.eigvals(W.T @ self.M @ W)).max(initial=0.0)
        return float(max(np.abs(np.diag(C)).max(), rest))


def carried_map(h: HorizonConfig) -> CarriedMap:
    """The map of the scenario's parametrisation and `horizon.warm_start`."""
    if h.parametrisation == "collocation":
        n = round(h.T / h.dt) + 1
        tau = h.dt * np.arange(n)
        return CarriedMap(shift_samples(n).toarray(), np.vander(tau, 2, increasing=True))
    basis = Basis.clamped_uniform(h.T, h.breakpoints - 1, h.degree)
    if h.warm_start == "extrapolated":
        return CarriedMap(*basis.extrapolated_shift_map(h.dt))
    return CarriedMap(*basis.shift_map(h.dt))


def checked_map(h: HorizonConfig) -> CarriedMap:
    """`carried_map`, refused with the reason where its spectral radius exceeds 1 (unless
    `horizon.check_warm_start = false`, for comparison runs of an unstable map)."""
    if h.warm_start not in WARM_STARTS:
        raise ValueError(f"must be one of {', '.join(WARM_STARTS)}, got {h.warm_start!r}")
    cm = carried_map(h)
    r = cm.radius
    if r > 1 + RADIUS_TOLERANCE and h.check_warm_start:
        raise ValueError(
            f"the {h.warm_start} warm start at ΔT = {h.dt:g} has spectral radius {r:.6f} > 1: "
            f"z, shifted by it every step, would grow like {r:.4f}^k and the fleet come "
            f'apart; use horizon.warm_start = "projected" (or set '
            f"horizon.check_warm_start = false to run it anyway, for comparison)"
        )
    return cm
