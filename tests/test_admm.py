"""Relaxed ADMM (25)-(29) on a small consensus problem converges to the central optimum."""

import numpy as np

from agents.admm import packet, relax
from agents.formation import neighbours


def _run(loss: float, rounds: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n, dim, rho, alpha = 5, 3, 2.0, 0.6
    a = rng.uniform(0.5, 3.0, size=n)
    b = rng.normal(size=(n, dim))
    edges = [(i, (i + 1) % n) for i in range(n)] + [(0, 2)]
    nb = neighbours(n, edges)
    z = {(i, j): np.zeros(dim) for i in range(n) for j in nb[i]}
    for _ in range(rounds):
        # argmin ½ a_i ‖s − b_i‖² − (Σ_j z_i[j])ᵀ s + (ρ/2) d_i ‖s‖²  (25)-(26)
        s = [
            (a[i] * b[i] + sum(z[i, j] for j in nb[i])) / (a[i] + rho * len(nb[i]))
            for i in range(n)
        ]
        w = {(i, j): packet(s[i], z[i, j], rho) for i in range(n) for j in nb[i]}
        for i in range(n):
            for j in nb[i]:
                if rng.random() >= loss:
                    z[i, j] = relax(z[i, j], w[j, i], alpha)
    optimum = (a[:, None] * b).sum(0) / a.sum()
    return np.abs(np.array(s) - optimum).max()


def test_relaxed_admm_converges_to_the_central_optimum() -> None:
    assert _run(loss=0.0, rounds=400) < 1e-8


def test_relaxed_admm_converges_under_packet_loss() -> None:
    assert _run(loss=0.3, rounds=1500) < 1e-6


def test_packet_and_relaxation_formulas() -> None:
    s, z, w = np.array([1.0, 2.0]), np.array([0.5, -1.0]), np.array([3.0, 4.0])
    assert np.allclose(packet(s, z, 10.0), 20 * s - z)
    assert np.allclose(relax(z, w, 0.6), 0.4 * z + 0.6 * w)
