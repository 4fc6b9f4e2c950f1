"""The quadrotor plant: the 6-DOF rigid body with the geometric tracking controller on
SE(3) (sim.vehicles.quadrotor_body) flying the command spline's position and its first
four derivatives, with the yaw held.

The attitude loop is fast (eigenvalues near −18 ± 9i rad/s for a Crazyflie), so the RK4
substeps are short (`plant.max_substep`, 5 ms in the shipped scenario): a hundred or more
per MPC step. Unrolled for a fleet, as sim.plant.stepper traces the other vehicles, that graph
would take long to build; one substep is traced instead and repeated by CasADi's
mapaccum, which evaluates the same arithmetic in a loop.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from agents.vehicles.quadrotor import QuadrotorModel
from sim.plant.integrator import rk4_step
from sim.plant.stepper import symbols
from sim.vehicles.quadrotor_body import (
    QuadrotorParams,
    geometric_controller,
    hover_state,
    quadrotor_rhs,
    thrust_and_tilt,
)

if TYPE_CHECKING:
    from sim.scenario import Scenario


@dataclass(frozen=True)
class AutopilotConfig:
    """The [quadrotor_autopilot] table: gains of the tracking controller, Lee et al. (2010)
    eqs. (15)-(16). The defaults place the position loop's double pole at −1.5 rad/s for
    the shipped vehicle's mass and a well-damped attitude loop for its inertia."""

    k_x: float = 0.027 * 1.5**2  # N/m
    k_v: float = 0.027 * 2.0 * 1.5  # N s/m
    k_R: float = 5.6e-3  # N m/rad
    k_Omega: float = 5.0e-4  # N m s/rad
    source: str = ""


def params(model: QuadrotorModel, gains: AutopilotConfig) -> QuadrotorParams:
    return QuadrotorParams(
        m=model.mass,
        J=tuple(model.inertia),
        T_min=model.T_min,
        T_max=model.T_max,
        theta_max=model.theta_max,
        v_max=model.v_max,
        k_x=gains.k_x,
        k_v=gains.k_v,
        k_R=gains.k_R,
        k_Omega=gains.k_Omega,
        g=model.g,
    )


def _yaw_ref(yaw: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.full(n, yaw), np.zeros(n), np.zeros(n)


class QuadrotorStepper:
    """n_sub RK4 substeps of the fleet; the reference is the command spline's position
    and four derivatives at the stage times, (5, 2 n_sub + 1, N, 3)."""

    def __init__(self, p: QuadrotorParams, yaw: float, vehicles: int, n_sub: int, h: float):
        N, self.n_sub, self.N = vehicles, n_sub, vehicles
        x_sym, x0 = symbols("x", (N, 18))
        r_sym, ref = symbols("ref", (5, 3, N, 3))  # one substep's three stage times
        yaw_ref = _yaw_ref(yaw, N)

        def f(x: np.ndarray, tau: float) -> np.ndarray:
            j = round(tau / (h / 2))
            u = geometric_controller(x, tuple(ref[:, j]), yaw_ref, p)
            return quadrotor_rhs(x, u, p)

        x1 = rk4_step(f, x0, 0.0, h)
        one = ca.Function("quad_substep", [x_sym, r_sym], [ca.vertcat(*x1.ravel())], {"cse": True})
        self._steps = one.mapaccum("quad_step", n_sub)
        # Stage indices of each substep: 2k, 2k + 1, 2k + 2.
        self._stages = 2 * np.arange(n_sub)[:, None] + np.arange(3)[None, :]

    def __call__(self, X: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        N, n = self.N, self.n_sub
        if X.shape != (N, 18) or ref.shape != (5, 2 * n + 1, N, 3):
            raise ValueError(f"expected X ({N}, 18) and ref (5, {2 * n + 1}, {N}, 3)")
        # (n, 5, 3, N, 3): each substep's block, flattened in C order as a column.
        blocks = ref[:, self._stages].transpose(1, 0, 2, 3, 4).reshape(n, -1)
        out = np.asarray(self._steps(X.reshape(-1), blocks.T))  # (N·18, n)
        states = out.T.reshape(n, N, 18)
        X_sub = np.concatenate([X[None], states[:-1]])
        return states[-1].copy(), X_sub


class QuadrotorPlant:
    """The quadrotor fleet: states [p, v, R (row-major), Ω] (18), its position as the
    controlled point."""

    n_x, n_q, derivatives = 18, 3, 5
    marked = False
    navigated = False  # exact state feedback

    def __init__(self, scn: Scenario) -> None:
        model: QuadrotorModel = scn.tables["quadrotor"]
        self.model = model
        self.params = params(model, scn.tables["quadrotor_autopilot"])
        self.initial = scn.initial

    @staticmethod
    def check(tables: dict) -> Iterator[tuple[str, str]]:
        g = tables["quadrotor_autopilot"]
        if min(g.k_x, g.k_v, g.k_R, g.k_Omega) <= 0:
            yield "quadrotor_autopilot", "k_x, k_v, k_R and k_Omega must be positive"

    def initial_states(self) -> np.ndarray:
        pos = np.asarray(self.initial.positions, float)
        yaw = np.full(len(pos), self.model.yaw)
        return hover_state(pos, yaw)

    def controlled_point(self, X: np.ndarray) -> np.ndarray:
        return X[:, :3].copy()

    def stepper(self, vehicles: int, n_sub: int, h: float) -> QuadrotorStepper:
        return QuadrotorStepper(self.params, self.model.yaw, vehicles, n_sub, h)

    def reference(self, ref: np.ndarray) -> np.ndarray:
        return ref

    def executed(self, X_sub: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The position, and [thrust (N), tilt (rad), speed (m/s)] that the controller
        used at the start of every substep."""
        n, N = X_sub.shape[:2]
        x = X_sub.reshape(n * N, 18)
        r = tuple(ref[d, ::2][:n].reshape(n * N, 3) for d in range(5))
        u = geometric_controller(x, r, _yaw_ref(self.model.yaw, n * N), self.params)
        thrust, tilt = thrust_and_tilt(x, u)
        speed = np.linalg.norm(x[:, 3:6], axis=-1)
        return X_sub[:, :, :3].copy(), np.stack([thrust, tilt, speed], -1).reshape(n, N, 3)

    def measure(self, X: np.ndarray, t: float) -> np.ndarray:
        """Exact state feedback."""
        return X

    def saturated(self, u: np.ndarray) -> np.ndarray:
        return np.zeros(u.shape[:-1], bool)

    def limit_attempts(self, u: np.ndarray) -> np.ndarray:
        return np.zeros(u.shape[:-1], bool)

    def input_bounds(self) -> list[tuple[str, float | None, float | None]]:
        """Each executed input's name and limits (None: none), as `executed` gives them."""
        p = self.params
        return [
            ("thrust (N)", p.T_min, p.T_max),
            ("tilt (rad)", None, p.theta_max),
            ("speed (m/s)", None, p.v_max),
        ]

    def input_violation(self, u: np.ndarray) -> np.ndarray:
        bounds = self.input_bounds()
        lo = np.array([-np.inf if b is None else b for _, b, _ in bounds])
        hi = np.array([np.inf if b is None else b for _, _, b in bounds])
        return np.maximum(np.maximum(lo - u, u - hi), 0.0).max(axis=-1)

    def pose(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The body and its x axis, R's first column."""
        return X[:, :3], X[:, [6, 9, 12]]
