"""The quadrotor on the controller's side: a differentially flat vehicle whose flat
outputs are its position y ∈ R³ (and the yaw, held here), so q = y.

Its limits are convex sets of the acceleration ÿ and the velocity ẏ:
- thrust: ‖ÿ + g e3‖ ≤ T_max/m and ÿ_z + g ≥ T_min/m (the thrust is m‖ÿ + g e3‖);
- tilt: ‖(ÿ_x, ÿ_y)‖ ≤ tan(θ_max)(ÿ_z + g) (the thrust axis is along ÿ + g e3);
- speed: ‖ẏ‖ ≤ v_max.
A spline's derivatives lie in the convex hull of their coefficients (19), so imposing
each set on every coefficient of ẏ and ÿ imposes it at every instant; polyhedra inside
the sets make the constraints linear (`QuadrotorFlat.constraints`). The sets are shrunk
by `margin` so that the autopilot's feedback, which adds to the planned acceleration,
stays within the true limits.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from agents.flat import Frame, PositionOutput
from agents.splines import Basis, apply
from agents.vehicles.base import ControllerVehicle, Problems, ramp, velocity_line

_OCTAGON = [(np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)) for k in range(8)]
# The cube's 6 face and 8 corner directions.
_DIRECTIONS = [
    np.array(d) / np.linalg.norm(d)
    for d in itertools.product((-1.0, 0.0, 1.0), repeat=3)
    if sum(map(abs, d)) in (1, 3)
]
# min over unit u of max_k d_k · u for these directions, from below (0.80690).
_SPEED_COVER = 0.8068


@dataclass(frozen=True)
class QuadrotorModel:
    """A small quadrotor; `source` says where the numbers come from. The plant reads the
    same table (sim.vehicles.quadrotor)."""

    mass: float = 0.027  # kg
    inertia: list[float] = field(default_factory=lambda: [1.395e-5, 1.436e-5, 2.173e-5])
    g: float = 9.81
    T_min: float = 0.0  # collective thrust (N)
    T_max: float = 0.593
    theta_max: float = 0.3490658503988659  # tilt (rad), 20°
    v_max: float = 1.0  # speed (m/s)
    margin: float = 0.1  # fraction of each limit the plan leaves to the feedback
    yaw: float = 0.0  # held yaw (rad)
    source: str = ""


@dataclass(frozen=True, eq=False)
class QuadrotorFlat(PositionOutput):
    """y = position (n_q = 3) in the inertial frame; no frame rotation."""

    basis: Basis
    model: QuadrotorModel

    def frame(self, x: np.ndarray) -> Frame:
        return Frame(np.zeros(3), 0.0)

    def fixed(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """C2 (16c): y(0) and ẏ(0), the measured position and velocity, fix the first two
        coefficients of each output."""
        _, D = self.basis.derivative_map
        n = self.basis.n
        c1 = x[:3] + x[3:6] / D[0, 1]
        idx = np.array([[a * n, a * n + 1] for a in range(3)]).ravel()
        return idx, np.column_stack([x[:3], c1]).ravel()

    def constraints(self, Y: ca.SX) -> tuple[ca.SX, np.ndarray, np.ndarray]:
        """Thrust, tilt and speed on every coefficient of ÿ and ẏ, each through a
        polyhedron inside its cone, so that the constraints are linear in Y: the SQP's
        QP is then the problem's own constraint set, where the linearisation of a
        quadratic form at the centre of a ball (a vehicle at rest) would constrain
        nothing. With θ' the tilt left to the plan and a = ÿ + g e3:
        - tilt: the regular octagon inscribed in the disc ‖(a_x, a_y)‖ ≤ tan θ' a_z;
        - thrust: a_min ≤ a_z ≤ a_max cos θ', which with the tilt bound gives
          ‖a‖ = a_z / cos(tilt) ≤ a_max;
        - speed: d·ẏ ≤ v cos α for the 14 directions d of the cube's faces and corners,
          a polyhedron inside the ball ‖ẏ‖ ≤ v (α, the largest angle from any direction
          to the nearest d, is 0.6318 rad, cos α = 0.8069)."""
        md = self.model
        keep = 1.0 - md.margin
        D1, D2 = self.derivative_maps
        V, A = apply(D1, Y), apply(D2, Y)
        lift = A[:, 2] + md.g
        a_max, a_min = keep * md.T_max / md.mass, md.T_min / md.mass / keep
        tilt = keep * md.theta_max
        rows = [lift - a_min, a_max * np.cos(tilt) - lift]
        disc = np.tan(tilt) * np.cos(np.pi / len(_OCTAGON))
        for c, s_ in _OCTAGON:
            rows.append(disc * lift - (c * A[:, 0] + s_ * A[:, 1]))
        # The first coefficient of ẏ is the measured velocity (C2), which no plan changes:
        # a vehicle that the feedback has pushed past the polyhedron must still have a
        # feasible plan back into it.
        cap = keep * md.v_max * _SPEED_COVER
        V = V[1:, :]
        for d in _DIRECTIONS:
            rows.append(cap - (d[0] * V[:, 0] + d[1] * V[:, 1] + d[2] * V[:, 2]))
        g = ca.vertcat(*rows)
        lb = np.zeros(g.shape[0])
        return g, lb, np.full(lb.shape, np.inf)

    def initial_guess(self, x: np.ndarray) -> np.ndarray:
        """Straight on at the measured velocity, clipped to the speed limit: no
        acceleration, so hovering thrust, feasible for every limit."""
        v = x[3:6]
        speed = np.linalg.norm(v)
        cap = 0.5 * self.model.v_max
        if speed > cap:
            v = v * cap / speed
        return x[:3][None, :] + self.basis.greville[:, None] * v[None, :]

    def reframe(self, Y: np.ndarray, old: Frame, new: Frame) -> np.ndarray:
        return Y

    def inputs(self, Y: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """[thrust/m, tilt, speed] the plan asks for at tau."""
        a = self.basis.matrix(tau, 2) @ Y + np.array([0.0, 0.0, self.model.g])
        v = self.basis.matrix(tau, 1) @ Y
        na = np.linalg.norm(a, axis=-1)
        tilt = np.arccos(np.clip(a[:, 2] / na, -1.0, 1.0))
        return np.column_stack([na, tilt, np.linalg.norm(v, axis=-1)])

    def input_violation(self, u: np.ndarray) -> np.ndarray:
        md = self.model
        lo = np.array([md.T_min / md.mass, -np.inf, -np.inf])
        hi = np.array([md.T_max / md.mass, md.theta_max, md.v_max])
        return np.maximum(np.maximum(lo - u, u - hi), 0.0).max(axis=-1)


def still(basis: Basis, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, Frame]:
    """Hover where it is."""
    return np.tile(q, (basis.n, 1)), Frame(np.zeros(3), 0.0)


def safe(
    basis: Basis, x: np.ndarray, q: np.ndarray, previous: np.ndarray | None, speed: float
) -> tuple[np.ndarray, Frame]:
    """A quadrotor can hover: it stops where it is (the autopilot brakes it)."""
    return np.tile(q, (basis.n, 1)), Frame(np.zeros(3), 0.0)


def acceleration_cap(model: QuadrotorModel) -> float:
    """The largest acceleration ‖ÿ‖ that keeps a plan within the tilt and thrust left to
    it (`margin`) in every direction: with θ' the tilt and a = ÿ + g e3, ‖ÿ‖ ≤ c keeps
    ‖(a_x, a_y)‖ ≤ tan θ' a_z where c ≤ tan θ' g/(1 + tan θ'), a_z ≤ a_max cos θ' where
    c ≤ a_max cos θ' − g, and a_z ≥ a_min where c ≤ g − a_min."""
    keep = 1.0 - model.margin
    tilt = keep * model.theta_max
    a_max, a_min = keep * model.T_max / model.mass, model.T_min / model.mass / keep
    t = np.tan(tilt)
    return min(t * model.g / (1 + t), a_max * np.cos(tilt) - model.g, model.g - a_min)


def follow(
    basis: Basis, model: QuadrotorModel, x: np.ndarray, q: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, Frame]:
    """A velocity reference as a command: the point on the line q + v′ τ from the
    measured velocity (`velocity_line`), which the geometric controller flies with the
    line's acceleration, jerk and snap as feed-forward. v′ is v no faster than the speed
    left to the plan, (1 − margin) v_max, and where the change from the measured
    velocity would ask more than `acceleration_cap` (the ramp's ÿ is largest at τ = 0;
    its coefficients bound it), only as much of the change as that allows: the rest
    comes in the next steps."""
    speed, cap = float(np.linalg.norm(v)), (1.0 - model.margin) * model.v_max
    if speed > cap:
        v = v * (cap / speed)
    vel = x[3:6]
    db, D1 = basis.derivative_map
    _, D2 = db.derivative_map
    peak = float(np.abs(D2 @ D1 @ ramp(basis)).max()) * float(np.linalg.norm(v - vel))
    a = acceleration_cap(model)
    if peak > a:
        v = vel + (v - vel) * (a / peak)
    return velocity_line(basis, q, vel, v), Frame(np.zeros(3), 0.0)


def position(model: QuadrotorModel, X: np.ndarray) -> np.ndarray:
    """The positions, the first three entries of the states."""
    return X[:, :3].copy()


def check(tables: dict[str, Any]) -> Problems:
    md: QuadrotorModel = tables["quadrotor"]
    if not md.mass > 0:
        yield "quadrotor.mass", "must be positive"
    if len(md.inertia) != 3 or min(md.inertia) <= 0:
        yield "quadrotor.inertia", "must be three positive moments [Jxx, Jyy, Jzz]"
    if not 0 <= md.T_min < md.mass * md.g < md.T_max:
        yield "quadrotor.T_min", "need 0 <= T_min < mass·g < T_max (it must be able to hover)"
    if not 0 < md.theta_max < np.pi / 2:
        yield "quadrotor.theta_max", "must be in (0, π/2)"
    if not md.v_max > 0:
        yield "quadrotor.v_max", "must be positive"
    if not 0 <= md.margin < 1:
        yield "quadrotor.margin", "must be in [0, 1)"


VEHICLE = ControllerVehicle(
    name="quadrotor",
    n_q=3,
    tables={"quadrotor": QuadrotorModel},
    flat=QuadrotorFlat,
    sampled=None,
    sampled_command_degree=0,
    still=still,
    safe=safe,
    check=check,
    follow=follow,
    position=position,
)
