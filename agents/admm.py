"""Relaxed ADMM on the s-consensus constraint (24d), one iteration per MPC step.

Agent i holds one auxiliary vector z_i[j] per neighbour j (the paper's z_ji). The local
step (25)-(26) uses their sum; after it, i sends w_i→j to each neighbour (28) and relaxes
z_i[j] toward the packet it gets back (29). A packet that never arrives leaves z_i[j]
as it was, which is what makes the relaxed iteration robust to loss.
"""

from __future__ import annotations

import numpy as np


def packet(s: np.ndarray, z_ij: np.ndarray, rho: float) -> np.ndarray:
    """w_i→j = 2ρ s_i − z_i[j], eq. (28)."""
    return 2.0 * rho * s - z_ij


def relax(z_ij: np.ndarray, w_ji: np.ndarray, alpha: float) -> np.ndarray:
    """z_i[j] ← (1 − α) z_i[j] + α w_j→i, eqs. (27), (29)."""
    return (1.0 - alpha) * z_ij + alpha * w_ji
