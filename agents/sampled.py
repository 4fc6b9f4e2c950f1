"""The vehicles' flat models on the sample grid of the collocation baseline
(agents.collocation): the sampled counterparts of agents.flat.

Both hold Y of shape (2(N+1), 2): the flat output's samples, then a second block of
samples that the dynamics tie to them. Every map is a matrix applied to the samples
(as agents.splines does for coefficients), so numpy arrays and CasADi symbols go
through the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.sparse as sp

from agents.config import MarineModel, UnicycleModel
from agents.flat import Frame, rotation
from agents.hand import hand_state
from agents.splines import Coeffs, apply


@dataclass(frozen=True, eq=False)
class Grid:
    """Samples τ_k = k ΔT, k = 0 … N, and the matrices that take samples to the N
    interval midpoints and to the N differences."""

    tau: np.ndarray

    @property
    def n(self) -> int:
        return len(self.tau)

    @property
    def dt(self) -> float:
        return float(self.tau[1] - self.tau[0])

    @cached_property
    def mid(self) -> np.ndarray:
        eye = np.eye(self.n)
        return 0.5 * (eye[:-1] + eye[1:])

    @cached_property
    def dif(self) -> np.ndarray:
        eye = np.eye(self.n)
        return eye[1:] - eye[:-1]


def _advance(n: int, extrapolate: bool) -> sp.lil_matrix:
    """One sample on; the last one held, or extrapolated linearly."""
    M = sp.lil_matrix((n, n))
    for k in range(n - 1):
        M[k, k + 1] = 1.0
    if extrapolate:
        M[n - 1, n - 1], M[n - 1, n - 2] = 2.0, -1.0
    else:
        M[n - 1, n - 1] = 1.0
    return M


def shift_samples(n: int) -> sp.csr_matrix:
    """Warm start (Algorithm 1) of a sampled s or z: drop the first sample, extrapolate
    the last linearly. Exact on affine sequences (the shape of s and z ≈ ρ s) and of
    spectral radius 1, so z, which is only relaxed, does not drift when iterated."""
    return _advance(n, extrapolate=True).tocsr()


@dataclass(frozen=True, eq=False)
class SampledMarine:
    """Marine (32)-(36): Y = [y; ẏ], ÿ constant on each interval, q = y, no input
    bounds. The command is the C¹ quadratic spline this defines, exactly."""

    grid: Grid
    model: MarineModel
    command_degree: int = 2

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
        n = self.grid.n
        return np.array([0, n, 2 * n, 3 * n]), np.array([pos[0], vel[0], pos[1], vel[1]])

    def initial_guess(self, x: np.ndarray) -> np.ndarray:
        """Straight on at the measured velocity: feasible for the dynamics."""
        pos, vel = self._hand(x)
        g = self.grid
        return np.vstack([pos + g.tau[:, None] * vel, np.tile(vel, (g.n, 1))])

    def positions(self, Y: Coeffs) -> Coeffs:
        """q at the samples, then at the midpoints (y_k + y_k+1)/2 + ΔT (ẏ_k − ẏ_k+1)/8,
        exact for the quadratic."""
        g = self.grid
        y, v = Y[: g.n, :], Y[g.n :, :]
        return ca.vertcat(y, apply(g.mid, y) - g.dt / 8 * apply(g.dif, v))

    def constraints(self, Y: ca.SX) -> tuple[ca.SX, np.ndarray, np.ndarray]:
        """y_k+1 = y_k + ΔT (ẏ_k + ẏ_k+1)/2: the exact step of ÿ constant, 2N equalities."""
        g = self.grid
        y, v = Y[: g.n, :], Y[g.n :, :]
        eq = ca.vec(apply(g.dif, y) - g.dt * apply(g.mid, v))
        z = np.zeros(eq.shape[0])
        return eq, z, z

    @cached_property
    def shift_y(self) -> sp.csr_matrix:
        """One sample on; the last y moves on at the last velocity, which is held."""
        n, dt = self.grid.n, self.grid.dt
        M = sp.block_diag([_advance(n, False), _advance(n, False)]).tolil()
        M[n - 1, 2 * n - 1] = dt
        return M.tocsr()

    @cached_property
    def command_maps(self) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """Coefficients of the clamped quadratic B-spline with knots at the samples
        (agents.command) from [y; ẏ] and from s.

        The Bézier points of a quadratic on [τ_k, τ_k+1] are y_k, y_k + ΔT ẏ_k/2, y_k+1;
        for this basis the middle one is coefficient k+1 and the first and last
        coefficients are the end values, so y's map is exact. s, linear between
        samples, is not in the C¹ quadratic space: its coefficients are the interval
        midpoints (exact for affine s, monotone, off by a quarter of the second
        difference at the samples)."""
        n, dt = self.grid.n, self.grid.dt
        N = n - 1
        Gy = sp.lil_matrix((N + 2, 2 * n))
        Gs = sp.lil_matrix((N + 2, n))
        Gy[0, 0], Gs[0, 0] = 1.0, 1.0
        for k in range(N):
            Gy[k + 1, k], Gy[k + 1, n + k] = 1.0, dt / 2
            Gs[k + 1, k], Gs[k + 1, k + 1] = 0.5, 0.5
        Gy[N + 1, N], Gs[N + 1, N] = 1.0, 1.0
        return Gy.tocsr(), Gs.tocsr()


def _unicycle_velocity(y: Coeffs) -> Coeffs:
    """q̇ = [ū1 (1 − z²), 2 ū1 z] (40a,b) in the heading frame, row by row."""
    u, z = y[:, 0], y[:, 1]
    return ca.horzcat(u * (1 - z * z), 2 * u * z)


@dataclass(frozen=True, eq=False)
class SampledUnicycle:
    """Unicycle (38)-(42): Y = [y; q], y = [ū1, z] linear between samples, q the
    position in the frame rotated to the heading at the step's start (agents.flat).
    The command is the piecewise linear y itself, a degree-1 spline.

    q̇ = f(y) (40a,b) is integrated by Simpson's rule on every interval (Hermite–Simpson
    collocation), with q at the midpoint from the Hermite cubic. The input bounds (41)
    hold at the samples and the midpoints, in the form (42) that is linear in ż."""

    grid: Grid
    model: UnicycleModel
    command_degree: int = 1

    def frame(self, x: np.ndarray) -> Frame:
        return Frame(np.asarray(x[:2], float).copy(), float(x[2]))

    def fixed(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """C2 (16c): q_0 = 0 (the frame origin) and z_0 = tan(0/2) = 0."""
        n = self.grid.n
        return np.array([n, 2 * n, 3 * n]), np.zeros(3)

    def initial_guess(self, x: np.ndarray) -> np.ndarray:
        """Straight ahead at half the top speed: feasible for (41)."""
        g = self.grid
        u = 0.5 * self.model.u1_max
        y = np.column_stack([np.full(g.n, u), np.zeros(g.n)])
        return np.vstack([y, np.column_stack([u * g.tau, np.zeros(g.n)])])

    def reframe(self, Y: np.ndarray, old: Frame, new: Frame) -> np.ndarray:
        """The plan of frame `old` in frame `new`: u1 and the heading are facts of the
        world, ū1 and z are recomputed from them; positions are moved and rotated."""
        n = self.grid.n
        y, q = Y[:n], Y[n:]
        u1 = y[:, 0] * (1 + y[:, 1] ** 2)
        z = np.tan(np.arctan(y[:, 1]) - (new.theta - old.theta) / 2)
        world = old.to_world(q)
        local = (world - new.origin) @ rotation(new.theta)
        return np.vstack([np.column_stack([u1 / (1 + z**2), z]), local])

    def _split(self, Y: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
        g = self.grid
        y, q = Y[: g.n, :], Y[g.n :, :]
        y_m = apply(g.mid, y)
        return y, q, y_m, _unicycle_velocity(y), _unicycle_velocity(y_m)

    def positions(self, Y: ca.SX) -> ca.SX:
        """q at the samples, then at the midpoints (q_k + q_k+1)/2 + ΔT (f_k − f_k+1)/8."""
        g = self.grid
        _, q, _, f, _ = self._split(Y)
        return ca.vertcat(q, apply(g.mid, q) + g.dt / 8 * apply(g.dif, f))

    def constraints(self, Y: ca.SX) -> tuple[ca.SX, np.ndarray, np.ndarray]:
        """Simpson's step q_k+1 − q_k = ΔT (f_k + 4 f_k+½ + f_k+1)/6 (2N equalities);
        u1 = ū1 (1 + z²) in its bounds and 2ż − u2,min (1 + z²) ≥ 0 ≤ u2,max (1 + z²) − 2ż
        at both ends and the middle of every interval, ż being that interval's slope."""
        g, md = self.grid, self.model
        y, q, y_m, f, f_m = self._split(Y)
        step = apply(g.dif, q) - g.dt / 6 * (2 * apply(g.mid, f) + 4 * f_m)
        z, z_m = y[:, 1], y_m[:, 1]
        u1 = ca.vertcat(y[:, 0] * (1 + z * z), y_m[:, 0] * (1 + z_m * z_m))
        two_dz = 2 * apply(g.dif, z) / g.dt
        w = ca.vertcat(1 + z[:-1] ** 2, 1 + z_m**2, 1 + z[1:] ** 2)
        dz3 = ca.vertcat(two_dz, two_dz, two_dz)
        gs = ca.vertcat(ca.vec(step), u1, dz3 - md.u2_min * w, md.u2_max * w - dz3)
        n_eq, n_u1, n_u2 = 2 * (g.n - 1), u1.shape[0], w.shape[0]
        lb = np.concatenate([np.zeros(n_eq), np.full(n_u1, md.u1_min), np.zeros(2 * n_u2)])
        ub = np.concatenate([np.zeros(n_eq), np.full(n_u1, md.u1_max), np.full(2 * n_u2, np.inf)])
        return gs, lb, ub

    @cached_property
    def shift_y(self) -> sp.csr_matrix:
        """One sample on: y held at its last sample, q extrapolated linearly."""
        n = self.grid.n
        return sp.block_diag([_advance(n, False), _advance(n, True)]).tocsr()

    @cached_property
    def command_maps(self) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """A clamped degree-1 spline's coefficients are its values at the knots: the
        samples of y and of s, exactly."""
        n = self.grid.n
        return sp.eye(n, 2 * n, format="csr"), sp.eye(n, format="csr")


SampledModel = SampledMarine | SampledUnicycle
