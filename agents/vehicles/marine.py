"""The marine vehicle on the controller's side (§4.1): its hand position (32)-(33) is the
output the MPC plans, ÿ = u through the autopilot (34)-(36), with no input bounds.

The hand position is the point at distance L ahead of the body origin on the vehicle's
x-axis, and the point whose acceleration the onboard autopilot controls (sim.vehicles.marine).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from agents.flat import Frame, PositionOutput
from agents.sampled import Grid, advance_samples
from agents.splines import Basis, Coeffs, apply
from agents.vehicles.base import ControllerVehicle, Problems, velocity_line

_OCTAGON = [(np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)) for k in range(8)]


@dataclass(frozen=True)
class MarineModel:
    """Hand-position model of §4.1: only what the controller needs."""

    L: float = 1.0  # hand length (32)
    current: list[float] = field(default_factory=lambda: [0.15, 0.15])  # V, A3
    # Bounds on the plan, 0 for none (the paper's case): the hand's speed through the
    # water ‖ẏ − V‖ and its acceleration ‖ÿ‖, each through the regular octagon inside
    # its disc, on every spline coefficient (the convex hull (19)). Set them from the
    # actuators (sim.vehicles.marine checks them against the plant's limits).
    v_max: float = 0.0  # m/s
    a_max: float = 0.0  # m/s²


def hand_state(x: np.ndarray, L: float, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hand position and hand velocity of a fleet, eqs. (32)-(33).

    Args:
        x: (N, 6) marine states ``[x, y, psi, u_r, v_r, r]``: position and heading in
            the inertial (NED) frame, relative surge/sway velocity and yaw rate in the
            body frame (eq. (31)).
        L: hand length (m).
        current: (2,) constant current ``V = [V_x, V_y]`` in the inertial frame (m/s).

    Returns:
        ``(xi_12, xi_34)``: the (N, 2) hand position ``y = [x + L cos psi, y + L sin psi]``
        (eqs. (32), (33a,b)) and the (N, 2) hand velocity in the inertial frame,
        ``ẏ = R(psi) [u_r, v_r + L r]ᵀ + V``.

    The paper's (33c,d) read ``- L r cos psi`` and ``+ L r sin psi``; differentiating (32)
    along (31a-c) gives ``L r [-sin psi, cos psi]``, so the trigonometric functions in the
    L r terms are swapped there. The expression here is the derivative of (32).
    """
    c = np.cos(x[:, 2])
    s = np.sin(x[:, 2])
    u_r = x[:, 3]
    # The hand moves sideways with the yaw rate: its body-frame sway is v_r + L r.
    v_hand = x[:, 4] + L * x[:, 5]
    V = np.asarray(current)
    position = np.stack([x[:, 0] + L * c, x[:, 1] + L * s], axis=-1)
    velocity = np.stack([c * u_r - s * v_hand + V[0], s * u_r + c * v_hand + V[1]], axis=-1)
    return position, velocity


@dataclass(frozen=True, eq=False)
class MarineFlat(PositionOutput):
    """Hand position as output, ÿ = u (32)-(36); q = y, no input bounds."""

    basis: Basis
    model: MarineModel

    def frame(self, x: np.ndarray) -> Frame:
        return Frame(np.zeros(2), 0.0)

    def fixed(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """C2 (16c): y(0) and ẏ(0) from (33) fix the first two coefficients of each output.
        Returns (flat indices into vec(Y) column-major, values)."""
        pos, vel = hand_state(x[None, :], self.model.L, np.asarray(self.model.current))
        _, D = self.basis.derivative_map
        c1 = pos[0] + vel[0] / D[0, 1]
        n = self.basis.n
        return np.array([0, 1, n, n + 1]), np.array([pos[0, 0], c1[0], pos[0, 1], c1[1]])

    def constraints(self, Y: ca.SX) -> tuple[ca.SX, np.ndarray, np.ndarray]:
        """None in the paper's case; with `v_max` or `a_max`, linear bounds on every
        coefficient of ẏ − V and of ÿ: d_k · c ≤ bound cos(π/8) for the octagon's eight
        directions d_k, a polygon inside the disc. ẏ's first coefficient is the measured
        velocity (C2) and is left out, so that a vehicle that the feedback or the
        current pushed past the polygon still has a feasible plan."""
        md = self.model
        if not (md.v_max or md.a_max):
            return ca.DM(0, 1), np.zeros(0), np.zeros(0)
        D1, D2 = self.derivative_maps
        rows = []
        inner = np.cos(np.pi / len(_OCTAGON))
        if md.v_max:
            V = apply(D1, Y)[1:, :]
            V0 = np.asarray(md.current, float)
            for c, s_ in _OCTAGON:
                rows.append(md.v_max * inner - (c * (V[:, 0] - V0[0]) + s_ * (V[:, 1] - V0[1])))
        if md.a_max:
            A = apply(D2, Y)
            for c, s_ in _OCTAGON:
                rows.append(md.a_max * inner - (c * A[:, 0] + s_ * A[:, 1]))
        g = ca.vertcat(*rows)
        lb = np.zeros(g.shape[0])
        return g, lb, np.full(lb.shape, np.inf)

    def initial_guess(self, x: np.ndarray) -> np.ndarray:
        pos, vel = hand_state(x[None, :], self.model.L, np.asarray(self.model.current))
        return pos[0][None, :] + self.basis.greville[:, None] * vel[0][None, :]

    def reframe(self, Y: np.ndarray, old: Frame, new: Frame) -> np.ndarray:
        return Y

    def inputs(self, Y: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """u = ÿ (36) at tau."""
        return self.basis.matrix(tau, 2) @ Y

    def input_violation(self, u: np.ndarray) -> np.ndarray:
        return np.zeros(u.shape[:-1])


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
        M = sp.block_diag([advance_samples(n, False), advance_samples(n, False)]).tolil()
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


def still(basis: Basis, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, Frame]:
    """The hand held where it is: a constant spline."""
    return np.tile(q, (basis.n, 1)), Frame(np.zeros(2), 0.0)


def safe(
    basis: Basis, x: np.ndarray, q: np.ndarray, previous: np.ndarray | None, speed: float
) -> tuple[np.ndarray, Frame]:
    """A marine vehicle cannot hover (it steers only while it moves): straight on at a low
    surge speed. Against a current the hull crabs: a safe plan issued again (`previous`)
    keeps the line of the one before, not the hull's heading, or the track would turn
    each time."""
    along = previous[-1] - previous[0] if previous is not None else np.zeros(2)
    if np.linalg.norm(along) > 1e-9:
        heading = along / np.linalg.norm(along)
    else:
        heading = np.array([np.cos(x[2]), np.sin(x[2])])
    # A straight line: clamped splines reproduce it exactly with the Greville abscissae
    # as coefficients.
    return q + speed * basis.greville[:, None] * heading, Frame(np.zeros(2), 0.0)


def follow(
    basis: Basis, model: MarineModel, x: np.ndarray, q: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, Frame]:
    """The hand on the straight line q + v τ from the measured hand velocity (33)
    (`velocity_line`)."""
    _, vel = hand_state(x[None, :], model.L, np.asarray(model.current))
    return velocity_line(basis, q, vel[0], v), Frame(np.zeros(2), 0.0)


def position(model: MarineModel, X: np.ndarray) -> np.ndarray:
    """The hands (32) of measured states X (N, 6)."""
    return hand_state(X, model.L, np.asarray(model.current))[0]


def check(tables: dict[str, Any]) -> Problems:
    m: MarineModel = tables["marine"]
    if not m.L > 0:
        yield "marine.L", "must be positive"
    if len(m.current) != 2:
        yield "marine.current", "must be [V_x, V_y]"
    if m.v_max < 0 or m.a_max < 0:
        yield "marine", "v_max and a_max must not be negative (0: no bound)"
    if m.v_max and len(m.current) == 2 and np.hypot(*m.current) >= m.v_max:
        yield "marine.v_max", "must exceed the current's speed"


VEHICLE = ControllerVehicle(
    name="marine",
    n_q=2,
    tables={"marine": MarineModel},
    flat=MarineFlat,
    sampled=SampledMarine,
    sampled_command_degree=2,
    still=still,
    safe=safe,
    check=check,
    follow=follow,
    position=position,
)
