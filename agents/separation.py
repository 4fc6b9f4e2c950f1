"""Separation between vehicles on spline coefficients: buffered half-planes per knot
interval (docs/design.md, "Separation").

On knot interval I of the horizon, at its midpoint time t_I, c_i and c_j are where the
last plans agents i and j published put their controlled points: the same numbers on
both sides, since each agent evaluates its own published plan and the other's as
received. With n = (c_j − c_i)/‖c_j − c_i‖ and m = (c_i + c_j)/2, agent i keeps every
coefficient of its position spline alive on I in {q : n·(q − m) ≤ −d/2} and agent j,
with −n, in {q : n·(q − m) ≥ d/2}. The spline on I lies in the convex hull of those
coefficients (19), so the two controlled points are at least d apart on the whole of I,
not only at the sample instants. The constraint is linear in the coefficients; its
normals and bounds are the problem's parameters, so the CasADi functions are built once.
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from agents.config import ControllerConfig
from agents.flat import FlatModel, Frame, rotation
from agents.obstacles import Obstacle
from agents.splines import Basis, apply

if TYPE_CHECKING:
    from agents.core import Plan


def slots(cfg: ControllerConfig) -> int:
    """Half-plane slots of the local problem: one per other vehicle with a separation,
    one per obstacle; 0: no rows, and nothing to read of the other vehicles' plans."""
    others = cfg.formation.vehicles - 1 if cfg.safety.separation > 0 else 0
    return others + len(cfg.obstacles)


class Separation:
    """The separation rows of agent i's local problem, for up to `slots` other vehicles.

    Parameters, per slot and knot interval: the half-plane's normal in the problem frame
    and its bound, a·q ≤ b. An unused slot is a = 0, b = 1: always satisfied."""

    def __init__(self, flat: FlatModel, cfg: ControllerConfig, slots: int) -> None:
        self.d, self.radius = cfg.safety.separation, cfg.safety.radius
        # The last slots hold the obstacles, kept `clearance` off (agents.obstacles).
        self.obstacles = [Obstacle.of(o) for o in cfg.obstacles]
        self.clearance = cfg.safety.clearance
        self.T, self.slots, self.n_q = cfg.horizon.T, slots, cfg.n_q
        spline = flat.position_spline()
        self.basis, self._coefficients = spline.basis, spline.coefficients
        # The hull of a smooth spline's coefficients on a knot interval of 5 s reaches
        # some 7 s of motion either way: two vehicles in line 10 m apart would already
        # overlap. Each knot interval is cut into `subdivisions` pieces, with the
        # coefficients of each piece's own polynomial (Bézier form, by knot insertion:
        # exact), whose hull hugs the curve.
        breaks = flat.basis.breakpoints
        k = cfg.safety.subdivisions
        fine = np.concatenate(
            [np.linspace(a, b, k + 1)[:-1] for a, b in itertools.pairwise(breaks)] + [breaks[-1:]]
        )
        p = self.basis.degree
        self.hull = Basis.from_breakpoints(fine, p, np.zeros(len(fine) - 2, int))
        self._refine = self.hull.conversion_from(self.basis)
        # The pieces that start within the lookahead: the plan flown next is in them,
        # and fewer rows keep the QP small.
        fine = fine[: int(np.searchsorted(fine, cfg.safety.lookahead, side="left")) + 1]
        self.times = (fine[:-1] + fine[1:]) / 2  # t_I − t_k: the pieces' midpoints
        self.ends = fine[1:]
        self.reach = cfg.safety.reach_speed
        self.first = breaks[1]
        self.intervals = len(self.times)
        # (piece, coefficient) of every coefficient alive on a piece; those that only
        # the measured state sets (C2) are left out: no plan can move them.
        fixed = ~np.any(self._refine[:, spline.fixed :] != 0, axis=1)
        alive = self.hull.matrix(self.times) != 0
        self.rows = [
            (i, c) for i in range(self.intervals) for c in np.flatnonzero(alive[i]) if not fixed[c]
        ]
        y = ca.SX.sym("Y", flat.basis.n, self.n_q)
        self._positions = ca.Function("q", [y], [self._coefficients(y)])
        self.size = slots * self.intervals * (self.n_q + 1)

    def g(self, Y: ca.SX, par: ca.SX, E: ca.SX) -> ca.SX:
        """a·P_c − b − E for every slot and row (≤ 0 keeps the separation when the
        slack E is 0; one slack for all: the least largest violation)."""
        P = apply(self._refine, self._coefficients(Y))
        k = self.n_q + 1
        out = []
        for s in range(self.slots):
            for i, c in self.rows:
                at = (s * self.intervals + i) * k
                a, b = par[at : at + self.n_q], par[at + self.n_q]
                out.append(ca.dot(a, P[c, :].T) - b - E[0])
        return ca.vertcat(*out)

    def positions(self, plan: Plan, t: float) -> np.ndarray:
        """Where `plan` puts the controlled point at t + t_I, world frame (intervals, n_q);
        a plan older than its horizon is held at its end."""
        tau = np.clip(t + self.times - plan.t0, 0.0, self.T)
        P = np.asarray(self._positions(plan.Y))
        return plan.frame.to_world(self.basis.matrix(tau) @ P)

    def parameters(self, agent: int, plans: dict[int, Plan], frame: Frame, t: float) -> np.ndarray:
        """The half-planes of agent `agent` for the horizon starting at t, in the problem
        frame `frame`, from the last plans every vehicle published (its own included)."""
        par = np.zeros((self.slots, self.intervals, self.n_q + 1))
        par[:, :, -1] = 1.0
        own = plans.get(agent)
        if own is None:
            return par.ravel()
        ci = self.positions(own, t)
        R = rotation(frame.theta, self.n_q)
        first = self.slots - len(self.obstacles)
        for k, ob in enumerate(self.obstacles):
            for i, c in enumerate(ci):
                p, n = ob.support(c)
                # n·(q − p) ≥ clearance, as a·q ≤ b
                par[first + k, i, : self.n_q] = -n @ R
                par[first + k, i, -1] = -n @ (p - frame.origin) - self.clearance
        s = 0
        for j in sorted(plans):
            if j == agent or self.d == 0:
                continue
            cj = self.positions(plans[j], t)
            gap = cj - ci
            dist = np.linalg.norm(gap, axis=1)
            # Both agents decide alike: the same plans give the same distances.
            if dist.min() >= self.radius or s >= first:
                continue
            n = np.where(
                dist[:, None] > 1e-9,
                gap / np.maximum(dist, 1e-9)[:, None],
                _tie(agent, j, self.n_q),
            )
            mid = (ci + cj) / 2
            par[s, :, : self.n_q] = n @ R  # Rᵀ n, row by row
            par[s, :, -1] = np.einsum("ia,ia->i", n, mid - frame.origin) - self.d / 2
            if min(own.step, plans[j].step) < 0:
                # A starting plan (held at the initial pose) says where a vehicle is, not
                # where it goes: it bounds the first knot interval, the one flown first.
                par[s, self.times > self.first, :] = [*np.zeros(self.n_q), 1.0]
            # Past the end of j's plan (lost for longer than its horizon, its agent gone)
            # its motion is unknown: i keeps the whole separation off the disc j can reach
            # from where that plan ends, at `reach_speed`, by the end of each piece.
            late = t + self.ends - plans[j].t0 - self.T
            if np.any(out := late > 0):
                away = ci[out] - cj[out]
                norm = np.linalg.norm(away, axis=1, keepdims=True)
                u = np.where(norm > 1e-9, away / np.maximum(norm, 1e-9), -n[out])
                p = cj[out] + self.reach * late[out, None] * u
                par[s, out, : self.n_q] = -u @ R
                par[s, out, -1] = -np.einsum("ia,ia->i", u, p - frame.origin) - self.d
            s += 1
        return par.ravel()

    def kept(
        self, agent: int, plans: dict[int, Plan], own: Plan, t: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The half-planes that agent `agent`'s plan `own`, issued at t, was drawn against
        (those of `parameters`, from the same `plans`), in the world frame: unit normals
        (slots, intervals, n_q) and bounds (slots, intervals), a·q ≤ b, and the margin of
        the plan's hull on each, max over the piece's coefficients of a·P − b (≤ 0: kept;
        near 0: active). Unused slots have a normal of 0. For the Rerun view."""
        par = self.parameters(agent, plans, own.frame, t).reshape(self.slots, self.intervals, -1)
        a, b = par[..., : self.n_q], par[..., -1]
        P = self._refine @ np.asarray(self._positions(own.Y))  # the hull, in own's frame
        margin = np.full(b.shape, -np.inf)
        for i, c in self.rows:
            margin[:, i] = np.maximum(margin[:, i], a[:, i] @ P[c] - b[:, i])
        R = rotation(own.frame.theta, self.n_q)
        world = a @ R.T  # a·R^T(q − o) ≤ b: (R a)·q ≤ b + (R a)·o
        return world, b + world @ own.frame.origin, margin


def _tie(agent: int, other: int, n_q: int) -> np.ndarray:
    """The normal for two plans at one point: along x, opposite for the two agents."""
    return np.eye(n_q)[0] * (1.0 if agent < other else -1.0)
