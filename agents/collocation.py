"""The collocation baseline: the local problem (24)-(26) with y_i and s_i sampled at
the MPC rate instead of parametrised by splines.

Grid: τ_k = k ΔT, k = 0 … N, N = T/ΔT (51 samples at ΔT = 1 s, 501 at 0.1 s for
T = 50 s). Marine vehicle only: its flat output is the hand position, ÿ = u (36)
through the autopilot, with no input bounds (§4.1).

Decision vector: vec(Y), Y = [y_0 … y_N; ẏ_0 … ẏ_N] of shape (2(N+1), 2), then the
samples σ_k = s_i(τ_k) − s_i(t) (relative, as in agents.problem). The dynamics are
discretised exactly for ÿ constant on each sampling interval (multiple shooting of
the double integrator):

    y_{k+1} = y_k + ΔT (ẏ_k + ẏ_{k+1})/2,

so the planned trajectory is the C¹ quadratic spline with a knot at every sample,
and that spline is what the command carries (agents.command): the plant flies
exactly the plan. s_i is linear between samples.

Cost (16a) by Simpson's rule on every interval: the path error at the samples and at
the interval midpoints, where y is y(τ_{k+½}) = (y_k + y_{k+1})/2 + ΔT (ẏ_k − ẏ_{k+1})/8
(exact for the quadratic) and σ the mean of its neighbours. The midpoints matter: the
samples alone cannot see a velocity that zig-zags between them, and the optimum
would fly one. The speed term is exact for the piecewise linear s.

Relaxed ADMM acts on the samples: the packets w = 2ρ s − z (28) have N+1 entries.
Same constraints as the spline problem, sample by sample: y_0, ẏ_0 from the measured
state (16c), σ_0 = 0 (C3), 0 ≤ σ_k ≤ s_T (23).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np
import scipy.sparse as sp

from agents.command import samples
from agents.config import ControllerConfig, MarineModel
from agents.flat import Frame
from agents.hand import hand_state
from agents.problem import LocalLayout, Solver, horner
from agents.splines import apply
from agents.sqp import NlpSpec


@dataclass(frozen=True)
class CollocationLayout(LocalLayout):
    """As LocalLayout with n = N + 1 samples of s, and Y holding y and ẏ samples."""

    @property
    def n_y(self) -> int:
        return 2 * self.n * self.n_q


@dataclass(frozen=True, eq=False)
class SampledMarine:
    """The marine flat model (32)-(36) on the sample grid: q = y, no input bounds."""

    tau: np.ndarray  # (N+1,) sample times
    model: MarineModel

    @property
    def n(self) -> int:
        return len(self.tau)

    def _hand(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, vel = hand_state(x[None, :], self.model.L, np.asarray(self.model.current))
        return pos[0], vel[0]

    def frame(self, x: np.ndarray) -> Frame:
        return Frame(np.zeros(2), 0.0)

    def reframe(self, Y: np.ndarray, old: Frame, new: Frame) -> np.ndarray:
        return Y

    def fixed(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """C2 (16c): y_0 and ẏ_0 from (32)-(33); flat indices into vec(Y)."""
        pos, vel = self._hand(x)
        n = self.n
        return np.array([0, n, 2 * n, 3 * n]), np.array([pos[0], vel[0], pos[1], vel[1]])

    def initial_guess(self, x: np.ndarray) -> np.ndarray:
        """Straight on at the measured velocity: feasible for the dynamics."""
        pos, vel = self._hand(x)
        return np.vstack([pos + self.tau[:, None] * vel, np.tile(vel, (self.n, 1))])


def _shift_s(n: int) -> sp.csr_matrix:
    """Warm start (Algorithm 1) of a sampled s or z: drop the first sample, extrapolate
    the last linearly. Exact on affine sequences (the shape of s and z ≈ ρ s) and of
    spectral radius 1, so z, which is only relaxed, does not drift when iterated."""
    M = sp.lil_matrix((n, n))
    for k in range(n - 1):
        M[k, k + 1] = 1.0
    M[n - 1, n - 1], M[n - 1, n - 2] = 2.0, -1.0
    return M.tocsr()


def _shift_y(n: int, dt: float) -> sp.csr_matrix:
    """Warm start of [y; ẏ]: one sample on, the last one extended at constant velocity."""
    M = sp.lil_matrix((2 * n, 2 * n))
    for k in range(n - 1):
        M[k, k + 1] = 1.0
        M[n + k, n + k + 1] = 1.0
    M[n - 1, n - 1], M[n - 1, 2 * n - 1] = 1.0, dt
    M[2 * n - 1, 2 * n - 1] = 1.0
    return M.tocsr()


def _command_maps(n: int, dt: float) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Coefficients of the clamped quadratic B-spline with knots at the samples
    (agents.command) from [y; ẏ] and from s.

    The Bézier points of a quadratic on [τ_k, τ_k+1] are y_k, y_k + ΔT ẏ_k/2, y_k+1; for
    this basis the middle one is coefficient k+1 and the first and last coefficients
    are the end values, so y's map is exact. s, linear between samples, is not in the
    C¹ quadratic space: its coefficients are the interval midpoints (exact for affine
    s, monotone, off by a quarter of the second difference at the samples)."""
    N = n - 1
    Gy = sp.lil_matrix((N + 2, 2 * n))
    Gs = sp.lil_matrix((N + 2, n))
    Gy[0, 0], Gs[0, 0] = 1.0, 1.0
    for k in range(N):
        Gy[k + 1, k], Gy[k + 1, n + k] = 1.0, dt / 2
        Gs[k + 1, k], Gs[k + 1, k + 1] = 0.5, 0.5
    Gy[N + 1, N], Gs[N + 1, N] = 1.0, 1.0
    return Gy.tocsr(), Gs.tocsr()


def simpson(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Simpson weights of the samples and of the N interval midpoints."""
    w = np.full(n, dt / 3)
    w[0] = w[-1] = dt / 6
    return w, np.full(n - 1, 2 * dt / 3)


@dataclass(eq=False)
class CollocationProblem:
    """min J_i − (Σ_j z_i[j])ᵀ s_i + (ρ/2) d_i ‖s_i‖² over the samples, eqs. (25)-(26).

    Exposes what agents.core.AgentCore needs of a parametrisation: the layout, the
    nodes of s, the warm-start maps, s at ΔT, and the command."""

    cfg: ControllerConfig
    flat: SampledMarine = field(init=False)
    layout: CollocationLayout = field(init=False)

    def __post_init__(self) -> None:
        cfg, h = self.cfg, self.cfg.horizon
        if cfg.vehicle != "marine":
            raise ValueError("horizon.parametrisation: collocation supports the marine vehicle")
        N, dt, m = samples(h), h.dt, h.m
        n = N + 1
        self.s_nodes = dt * np.arange(n)
        self.flat = SampledMarine(self.s_nodes, cfg.marine)
        self.layout = L = CollocationLayout(n, 2, m)
        self.shift_y, self.shift = _shift_y(n, dt), _shift_s(n)
        self.s_at_dt = np.eye(n)[1]
        self._Gy, self._Gs = _command_maps(n, dt)
        self.command_degree = 2

        x, p = ca.SX.sym("x", L.n_x), ca.SX.sym("p", L.n_p)
        Y, S = ca.reshape(x[: L.n_y], 2 * n, 2), x[L.n_y :]
        y, v = Y[:n, :], Y[n:, :]
        o = 2 * (m + 1)
        C = ca.reshape(p[:o], m + 1, 2)
        Qh, zsum, d = p[o : o + 3], p[o + 3 : o + 3 + n], p[o + 3 + n]

        # Nodes of Simpson's rule: the samples, then the midpoints.
        mid = 0.5 * (np.eye(n)[:-1] + np.eye(n)[1:])
        dif = np.eye(n)[1:] - np.eye(n)[:-1]
        q = ca.vertcat(y, apply(mid, y) - dt / 8 * apply(dif, v))
        sig = ca.vertcat(S, apply(mid, S)) / h.s_T
        w_s, w_m = simpson(n, dt)
        sw = np.sqrt(np.concatenate([w_s, w_m]))
        e1, e2 = q[:, 0] - horner(C[:, 0], sig), q[:, 1] - horner(C[:, 1], sig)
        r = ca.vertcat(sw * (Qh[0] * e1 + Qh[1] * e2), sw * (Qh[1] * e1 + Qh[2] * e2))
        speed = apply(dif, S) / dt - cfg.cost.U_d
        phi = (
            cfg.cost.Q_s * dt * ca.dot(speed, speed)
            - ca.dot(zsum, S)
            + cfg.admm.rho / 2 * d * ca.dot(S, S)
        )
        g = ca.vec(apply(dif, y) - dt * apply(mid, v))  # the shooting equalities, 2N
        z = np.zeros(g.shape[0])
        # IPOPT with its sparse linear solver whatever solver.plugin says: the dense
        # Gauss-Newton SQP of agents.sqp took 20-120 ms a solve already at ΔT = 1 s
        # (255 variables, 100 equalities), IPOPT 4 ms; at ΔT = 0.1 s (2505 variables)
        # a dense QP is out of the question. max_iter and tol apply.
        self.solver = Solver(NlpSpec(x, p, r, phi, g, z, z), replace(cfg.solver, plugin="ipopt"))
        self.n_g = self.solver.n_g

    def command(self, Y: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The command spline's coefficients (agents.command) of the sampled plan."""
        return self._Gy @ Y, self._Gs @ S
