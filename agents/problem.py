"""The spline MPC problems in CasADi: the local problem (24)-(26) of one agent and the
centralised problem over the whole fleet. Both are built once and re-solved every step
with new parameters and bounds.

Decision vector of one vehicle: vec(Y) (the n × n_q output coefficients, column by
column) followed by the n coefficients of σ_i = s_i − s_i(t). Working relative to
s_i(t) keeps every number the solver sees of the size of the window s_T, however far
along the path the fleet is: with absolute s the ADMM terms grow like ρ d s² and drown
the path error in round-off after a few hundred metres.
Parameter vector of the local problem, in order (see `LocalLayout`): the coefficients
of the local polynomial of q_d,i (21)-(22) combined with the offset (9), √Q_p in the
problem frame, Σ_j z_i[j] − ρ d_i s_i(t) (the linear term of (26) in σ) and d_i.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import casadi as ca
import numpy as np

from agents.config import ControllerConfig, SolverConfig
from agents.flat import FlatModel, MarineFlat, UnicycleFlat
from agents.splines import Basis, apply, gauss
from agents.sqp import GaussNewtonSQP, NlpSpec, Result
from agents.warmstart import checked


def quadrature(basis: Basis, per_interval: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on every knot interval of the basis."""
    return gauss(basis.breakpoints, per_interval)


def make_flat(cfg: ControllerConfig) -> FlatModel:
    h = cfg.horizon
    basis = Basis.clamped_uniform(h.T, h.breakpoints - 1, h.degree)
    if cfg.vehicle == "marine":
        return MarineFlat(basis, cfg.marine)
    if cfg.vehicle == "unicycle":
        return UnicycleFlat(basis, cfg.unicycle)
    raise ValueError(f"vehicle: unknown vehicle {cfg.vehicle!r} (marine, unicycle)")


@dataclass(frozen=True, eq=False)
class TrackingResidual:
    """J_i(y_i, s_i) of (24a), the integral (16a) by Gauss–Legendre quadrature, split
    as ‖r‖² + φ: the path error at each node is a weighted residual (Q_p through its
    square root), and the speed term, quadratic in the coefficients of s_i, is φ."""

    flat: FlatModel
    cfg: ControllerConfig

    @cached_property
    def _setup(self):
        basis = self.flat.basis
        nodes, weights = quadrature(basis, self.cfg.horizon.quadrature_nodes)
        return (
            np.sqrt(weights),
            weights,
            basis.matrix(nodes),
            basis.matrix(nodes, 1),
            self.flat.position_at(nodes),
        )

    def __call__(self, Y: ca.SX, S: ca.SX, C: ca.SX, Qh: ca.SX) -> tuple[ca.SX, ca.SX]:
        """S: coefficients of σ = s − s_i(t); C: (m+1) × 2 coefficients of q_d,i in σ/s_T;
        Qh = [a, b, c], the symmetric square root [[a, b], [b, c]] of Q_p. Returns (r, φ)."""
        sw, w, Es, Eds, q_at = self._setup
        sig = apply(Es, S) / self.cfg.horizon.s_T
        q = q_at(Y)
        e1, e2 = q[:, 0] - horner(C[:, 0], sig), q[:, 1] - horner(C[:, 1], sig)
        r = ca.vertcat(sw * (Qh[0] * e1 + Qh[1] * e2), sw * (Qh[1] * e1 + Qh[2] * e2))
        speed = apply(Eds, S) - self.cfg.cost.U_d
        return r, self.cfg.cost.Q_s * ca.dot(w, speed**2)


def horner(coef: ca.SX, x: ca.SX) -> ca.SX:
    acc = coef[coef.shape[0] - 1] * ca.DM.ones(x.shape[0])
    for k in range(coef.shape[0] - 2, -1, -1):
        acc = acc * x + coef[k]
    return acc


def sqrt_psd(Q: np.ndarray) -> np.ndarray:
    """Symmetric square root of a positive semidefinite 2 × 2 matrix."""
    w, V = np.linalg.eigh(Q)
    return V @ np.diag(np.sqrt(np.maximum(w, 0.0))) @ V.T


def packed(R: np.ndarray) -> np.ndarray:
    """A symmetric 2 × 2 matrix as the parameters [a, b, c] of `TrackingResidual`."""
    return np.array([R[0, 0], R[0, 1], R[1, 1]])


@dataclass(frozen=True)
class LocalLayout:
    n: int  # coefficients per spline
    n_q: int
    m: int

    @property
    def n_y(self) -> int:
        return self.n * self.n_q

    @property
    def n_x(self) -> int:
        return self.n_y + self.n

    @property
    def n_p(self) -> int:
        return 2 * (self.m + 1) + 3 + self.n + 1

    def pack(self, C: np.ndarray, Qh: np.ndarray, zsum: np.ndarray, d: int) -> np.ndarray:
        return np.concatenate([C.ravel(order="F"), Qh, zsum, [float(d)]])


class Solver:
    """One problem's solver: the Gauss–Newton SQP, or IPOPT as a reference."""

    def __init__(self, spec: NlpSpec, cfg: SolverConfig) -> None:
        self.plugin = cfg.plugin
        if cfg.plugin == "gauss-newton":
            self._sqp = GaussNewtonSQP(spec, cfg.max_iter, cfg.tol, cfg.compile)
        elif cfg.plugin == "ipopt":
            f = ca.dot(spec.r, spec.r) + spec.phi
            opts = {
                "print_time": False,
                "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "tol": cfg.tol, "max_iter": cfg.max_iter},
            }
            self._nlp = ca.nlpsol(
                "nlp", "ipopt", {"x": spec.x, "p": spec.p, "f": f, "g": spec.g}, opts
            )
            self._lbg, self._ubg = spec.lbg, spec.ubg
        else:
            raise ValueError(f"solver.plugin: unknown {cfg.plugin!r} (gauss-newton, ipopt)")
        self.n_g = spec.g.shape[0]

    def solve(
        self,
        x0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lam_g0: np.ndarray | None = None,
    ) -> Result:
        if self.plugin == "gauss-newton":
            return self._sqp.solve(x0, p, lbx, ubx, lam_g0)
        sol = self._nlp(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
        st = self._nlp.stats()
        return Result(
            np.asarray(sol["x"]).ravel(),
            np.asarray(sol["lam_g"]).ravel(),
            bool(st["success"]),
            int(st.get("iter_count", 0)),
            st["return_status"],
        )


@dataclass(eq=False)
class LocalProblem:
    """min J_i − (Σ_j z_i[j])ᵀ s_i + (ρ/2) d_i ‖s_i‖² over Y_i × S_i, eqs. (25)-(26)."""

    cfg: ControllerConfig
    flat: FlatModel = field(init=False)
    layout: LocalLayout = field(init=False)

    def __post_init__(self) -> None:
        self.flat = make_flat(self.cfg)
        n, m = self.flat.basis.n, self.cfg.horizon.m
        self.layout = L = LocalLayout(n, 2, m)
        x, p = ca.SX.sym("x", L.n_x), ca.SX.sym("p", L.n_p)
        Y, S = ca.reshape(x[: L.n_y], n, 2), x[L.n_y :]
        o = 2 * (m + 1)
        C = ca.reshape(p[:o], m + 1, 2)
        Qh, zsum, d = p[o : o + 3], p[o + 3 : o + 3 + n], p[o + 3 + n]
        r, phi_speed = TrackingResidual(self.flat, self.cfg)(Y, S, C, Qh)
        phi = phi_speed - ca.dot(zsum, S) + self.cfg.admm.rho / 2 * d * ca.dot(S, S)
        g, lbg, ubg = self.flat.constraints(Y)
        self.solver = Solver(NlpSpec(x, p, r, phi, ca.SX(g), lbg, ubg), self.cfg.solver)
        self.n_g = self.solver.n_g
        # What agents.core needs of a parametrisation (see agents.collocation): s_i's
        # coefficients sit at the Greville abscissae, one shift map serves y and s, and
        # another z − ρ s (Algorithm 1, agents.warmstart), and the command is the spline
        # itself.
        basis, h = self.flat.basis, self.cfg.horizon
        self.s_nodes = basis.greville
        ws = checked(h)
        self.shift = self.shift_y = ws.s.M
        self.shift_fit, self.shift_e = ws.fit, ws.e.M
        self.s_at_dt = basis.matrix(np.array([h.dt]))[0]
        self.command_degree = h.degree

    def command(self, Y: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return Y, S


@dataclass(eq=False)
class CentralProblem:
    """The centralised problem (15) over all vehicles with one shared s: the sum of the
    local costs (16a) of every vehicle, i.e. the problem relaxed ADMM converges to."""

    cfg: ControllerConfig
    vehicles: int
    flat: FlatModel = field(init=False)

    def __post_init__(self) -> None:
        self.flat = make_flat(self.cfg)
        n, m, N = self.flat.basis.n, self.cfg.horizon.m, self.vehicles
        self.n_y = 2 * n
        self.n_x = N * self.n_y + n
        x = ca.SX.sym("x", self.n_x)
        # Parameters: each vehicle's q_d polynomial, then each one's √Q_p (the problem
        # frames differ per vehicle).
        nc = 2 * (m + 1)
        p = ca.SX.sym("p", N * (nc + 3))
        S = x[N * self.n_y :]
        residual = TrackingResidual(self.flat, self.cfg)
        rs, phi, gs, lbg, ubg = [], 0, [], [], []
        for i in range(N):
            Y = ca.reshape(x[i * self.n_y : (i + 1) * self.n_y], n, 2)
            C = ca.reshape(p[i * nc : (i + 1) * nc], m + 1, 2)
            Qh = p[N * nc + 3 * i : N * nc + 3 * i + 3]
            r, phi_speed = residual(Y, S, C, Qh)
            rs.append(r)
            phi += phi_speed
            g, lb, ub = self.flat.constraints(Y)
            gs.append(ca.SX(g))
            lbg.append(lb)
            ubg.append(ub)
        spec = NlpSpec(
            x, p, ca.vertcat(*rs), phi, ca.vertcat(*gs), np.concatenate(lbg), np.concatenate(ubg)
        )
        # Never compiled: the reference is solved for one run, and its oracle for six
        # vehicles is 10 MB of C that gcc takes minutes over.
        self.solver = Solver(spec, replace(self.cfg.solver, compile=False))
