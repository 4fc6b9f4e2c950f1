"""The vehicles' flat models, from the controller's side: how the output spline y_i
gives the position q_i, which coefficients the measured state fixes (C2), and which
polynomial constraints (C1) go on coefficients (19)-(20).

Each model works in a *problem frame*: an origin and a rotation chosen from the
measured state at every step. For the marine vehicle it is the inertial frame; for
the unicycle it is rotated to the vehicle's heading, so that z = tan(x3/2) starts at
0 and paths that turn around never reach z = ±∞ (the failure of (38) at x3 = ±π).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from agents.config import MarineModel, UnicycleModel
from agents.hand import hand_state
from agents.splines import Basis, Product, apply, common_basis


def rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class Frame:
    """Problem frame: world = origin + R(theta) @ local."""

    origin: np.ndarray
    theta: float

    def to_world(self, q_local: np.ndarray) -> np.ndarray:
        return self.origin + q_local @ rotation(self.theta).T


@dataclass(frozen=True, eq=False)
class MarineFlat:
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

    def position_at(self, tau: np.ndarray) -> Callable[[ca.SX], ca.SX]:
        """Y ↦ q(tau) in the problem frame: q = y."""
        E = self.basis.matrix(tau)
        return lambda Y: apply(E, Y)

    def constraints(self, Y: ca.SX) -> tuple[ca.SX, np.ndarray, np.ndarray]:
        return ca.DM(0, 1), np.zeros(0), np.zeros(0)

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
class UnicycleFlat:
    """y = [ū1, z] (38)-(42), in the frame rotated to the heading at the step's start."""

    basis: Basis
    model: UnicycleModel

    def frame(self, x: np.ndarray) -> Frame:
        return Frame(np.asarray(x[:2], float).copy(), float(x[2]))

    def fixed(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """C2 (16c): x1(0), x2(0) are the frame origin, and z(0) = tan(0/2) = 0."""
        return np.array([self.basis.n]), np.array([0.0])

    @cached_property
    def _products(self) -> tuple[Product, Product]:
        sq = Product(self.basis, self.basis)
        return sq, Product(self.basis, sq.basis)

    @cached_property
    def _maps(self) -> dict[str, np.ndarray]:
        sq, cube = self._products
        b6, b9 = sq.basis, cube.basis
        db, D = self.basis.derivative_map
        bc = common_basis(db, b6, b6.degree)
        A9 = b9.antiderivative_map[1]
        A6 = b6.antiderivative_map[1]
        return {
            "to9": b9.conversion_from(self.basis),
            "A9": A9,
            "A6": A6,
            "dc": bc.conversion_from(db) @ D,
            "sqc": bc.conversion_from(b6),
            "nc": np.array([bc.n]),
        }

    def _parts(self, Y: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        sq, cube = self._products
        y1, y2 = Y[:, 0], Y[:, 1]
        y2sq = sq(y2, y2)
        return y1, y2, y2sq, cube(y1, y2sq)

    def position_at(self, tau: np.ndarray) -> Callable[[ca.SX], ca.SX]:
        """Y ↦ q(tau) − q(0) = ∫ [y1(1 − y2²), 2 y1 y2] dτ (40a,b) in the problem frame,
        through exact spline products and antiderivatives."""
        sq, cube = self._products
        mp = self._maps
        E1 = cube.basis.antiderivative_map[0].matrix(tau) @ mp["A9"]
        E2 = sq.basis.antiderivative_map[0].matrix(tau) @ mp["A6"]

        def q(Y: ca.SX) -> ca.SX:
            y1, y2, _, y1y2sq = self._parts(Y)
            f1 = apply(mp["to9"], y1) - y1y2sq
            return ca.horzcat(apply(E1, f1), apply(E2, 2 * sq(y1, y2)))

        return q

    def constraints(self, Y: ca.SX) -> tuple[ca.SX, np.ndarray, np.ndarray]:
        """(42a) on the coefficients of y1(1 + y2²) and (42b) on those of
        2ẏ2 − u2,min(1 + y2²) and u2,max(1 + y2²) − 2ẏ2: by the convex hull
        property (19) the inputs then satisfy (41) at every instant."""
        mp, md = self._maps, self.model
        y1, y2, y2sq, y1y2sq = self._parts(Y)
        u1 = apply(mp["to9"], y1) + y1y2sq
        one_plus = 1 + apply(mp["sqc"], y2sq)
        two_dz = 2 * apply(mp["dc"], y2)
        g = ca.vertcat(u1, two_dz - md.u2_min * one_plus, md.u2_max * one_plus - two_dz)
        nc = int(mp["nc"][0])
        n1 = u1.shape[0]
        lb = np.concatenate([np.full(n1, md.u1_min), np.zeros(2 * nc)])
        ub = np.concatenate([np.full(n1, md.u1_max), np.full(2 * nc, np.inf)])
        return g, lb, ub

    def initial_guess(self, x: np.ndarray) -> np.ndarray:
        """Driving straight ahead at half the top speed: feasible for (42)."""
        return np.column_stack(
            [np.full(self.basis.n, 0.5 * self.model.u1_max), np.zeros(self.basis.n)]
        )

    def reframe(self, Y: np.ndarray, old: Frame, new: Frame) -> np.ndarray:
        """Express flat outputs planned in `old` in the frame `new`: the heading and the
        speed u1 are frame-independent facts, z and ū1 are recomputed and refitted."""

        def values(tau: np.ndarray) -> np.ndarray:
            v = self.basis.matrix(tau) @ Y
            u1 = v[:, 0] * (1 + v[:, 1] ** 2)
            z = np.tan(np.arctan(v[:, 1]) - (new.theta - old.theta) / 2)
            return np.column_stack([u1 / (1 + z**2), z])

        pts = self.basis._fit_points
        return self.basis._fit_pinv @ values(pts)

    def inputs(self, Y: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """u = [y1(1 + y2²), 2ẏ2/(1 + y2²)] (40d,e) at tau."""
        v = self.basis.matrix(tau) @ Y
        dv = self.basis.matrix(tau, 1) @ Y
        w = 1 + v[:, 1] ** 2
        return np.column_stack([v[:, 0] * w, 2 * dv[:, 1] / w])

    def input_violation(self, u: np.ndarray) -> np.ndarray:
        md = self.model
        lo = np.array([md.u1_min, md.u2_min])
        hi = np.array([md.u1_max, md.u2_max])
        return np.maximum(np.maximum(lo - u, u - hi), 0.0).max(axis=-1)


FlatModel = MarineFlat | UnicycleFlat
