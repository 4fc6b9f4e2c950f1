"""The spline MPC problems in CasADi: the local problem (24)-(26) of one agent and the
centralised problem over the whole fleet. Both are built once and re-solved every step
with new parameters and bounds.

Decision vector of one vehicle: vec(Y) (the n × n_q output coefficients, column by
column) followed by the n coefficients of σ_i = s_i − s_i(t). Working relative to
s_i(t) keeps every number the solver sees of the size of the window s_T, however far
along the path the fleet is: with absolute s the ADMM terms grow like ρ d s² and drown
the path error in round-off after a few hundred metres.
Parameter vector of the local problem, in order (see `LocalLayout`): the blocks of the
local model of q_d,i with the offset (9) (agents.pathmodel), √Q_p in the problem frame,
Σ_j z_i[j] − ρ d_i s_i(t) (the linear term of (26) in σ) and d_i.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import casadi as ca
import numpy as np

from agents.config import ControllerConfig, SolverConfig
from agents.flat import FlatModel
from agents.layout import Layout
from agents.mission import changes_speed
from agents.pathmodel import PathModel
from agents.separation import Separation, slots
from agents.splines import Basis, apply, gauss
from agents.sqp import GaussNewtonSQP, NlpSpec, Result, trailing_inequalities
from agents.warmstart import checked


def quadrature(basis: Basis, per_interval: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on every knot interval of the basis."""
    return gauss(basis.breakpoints, per_interval)


def make_flat(cfg: ControllerConfig) -> FlatModel:
    """The vehicle's flat model (agents.vehicles) on the horizon's spline basis."""
    h = cfg.horizon
    basis = Basis.clamped_uniform(h.T, h.breakpoints - 1, h.degree)
    return cfg.kind.flat(basis, cfg.model)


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

    @cached_property
    def model(self) -> PathModel:
        """q_d,i at the quadrature nodes (agents.pathmodel)."""
        return PathModel(self.cfg.horizon, self.cfg.n_q, self._setup[2])

    def __call__(
        self,
        Y: ca.SX,
        S: ca.SX,
        ps: dict[str, ca.SX],
        Qh: ca.SX,
        tag: str = "",
        U_d: ca.SX | float | None = None,
    ) -> tuple[ca.SX, ca.SX]:
        """S: coefficients of σ = s − s_i(t); ps: the parameter blocks of the path model
        (named with the suffix `tag`); Qh: the symmetric square root of Q_p, packed (see
        `packed`); U_d: the desired speed, a parameter where a mission changes it.
        Returns (r, φ)."""
        sw, w, Es, Eds, q_at = self._setup
        sig = apply(Es, S)
        q = q_at(Y)
        qd = self.model.desired(ps, sig, tag)
        e = [q[:, a] - qd[a] for a in range(len(qd))]
        r = weighted(sw, Qh, e)
        speed = apply(Eds, S) - self.cfg.cost.U_d
        if U_d is not None:  # a mission's speed, a parameter (agents.mission)
            speed = apply(Eds, S) - U_d
        return r, self.cfg.cost.Q_s * ca.dot(w, speed**2)


def weighted(sw: np.ndarray, Qh: ca.SX, e: list[ca.SX]) -> ca.SX:
    """The residual √w · √Q_p e, component by component, from the packed √Q_p."""
    n_q = len(e)
    rows = []
    for a in range(n_q):
        acc = Qh[_packed_index(a, 0, n_q)] * e[0]
        for b in range(1, n_q):
            acc = acc + Qh[_packed_index(a, b, n_q)] * e[b]
        rows.append(sw * acc)
    return ca.vertcat(*rows)


def _packed_index(a: int, b: int, n_q: int) -> int:
    """Position of entry (a, b) of a symmetric n_q × n_q matrix in `packed`."""
    a, b = min(a, b), max(a, b)
    return a * n_q - a * (a - 1) // 2 + b - a


def packed_size(n_q: int) -> int:
    return n_q * (n_q + 1) // 2


def sqrt_psd(Q: np.ndarray) -> np.ndarray:
    """Symmetric square root of a positive semidefinite matrix."""
    w, V = np.linalg.eigh(Q)
    return V @ np.diag(np.sqrt(np.maximum(w, 0.0))) @ V.T


def packed(R: np.ndarray) -> np.ndarray:
    """A symmetric matrix as the parameters of `TrackingResidual`: its upper triangle
    row by row ([a, b, c] for [[a, b], [b, c]])."""
    return R[np.triu_indices(len(R))]


@dataclass(frozen=True)
class LocalLayout:
    """The decision vector x = [vec(Y), σ] and the parameter vector p of a local problem
    whose Y has `rows` × n_q entries and whose s has n values."""

    n: int  # coefficients (or samples) of s
    n_q: int
    model: tuple[tuple[str, tuple[int, ...]], ...]  # the path model's blocks (agents.pathmodel)
    rows: int  # rows of Y: n for the splines, 2n for the sampled models
    separation: int = 0  # parameters of the separation's half-planes (agents.separation)
    slacks: int = 0  # the separation's slack: 1 with [safety], else 0
    speed: bool = False  # U_d a parameter: a mission changes it (agents.mission)

    @cached_property
    def x(self) -> Layout:
        return Layout.of(
            ("Y", (self.rows, self.n_q)),
            ("S", (self.n,)),
            *((("E", (self.slacks,)),) if self.slacks else ()),
        )

    @cached_property
    def p(self) -> Layout:
        return Layout.of(
            *self.model,
            ("Qh", (packed_size(self.n_q),)),
            ("zsum", (self.n,)),
            ("d", ()),
            *((("sep", (self.separation,)),) if self.separation else ()),
            *((("U_d", ()),) if self.speed else ()),
        )

    @property
    def n_y(self) -> int:
        return self.rows * self.n_q

    @property
    def n_x(self) -> int:
        return self.x.size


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
        n = self.flat.basis.n
        residual = TrackingResidual(self.flat, self.cfg)
        self.path_model = residual.model
        rows = slots(self.cfg)
        self.separation = Separation(self.flat, self.cfg, rows) if rows else None
        sep, slacks = (self.separation.size, 1) if self.separation else (0, 0)
        self.layout = L = LocalLayout(
            n, self.cfg.n_q, self.path_model.blocks(), n, sep, slacks, changes_speed(self.cfg)
        )
        x, p = ca.SX.sym("x", L.n_x), ca.SX.sym("p", L.p.size)
        xs = L.x.symbols(x)
        Y, S = xs["Y"], xs["S"]
        ps = L.p.symbols(p)
        Qh, zsum, d = ps["Qh"], ps["zsum"], ps["d"]
        r, phi_speed = residual(Y, S, ps, Qh, U_d=ps.get("U_d"))
        phi = phi_speed - ca.dot(zsum, S) + self.cfg.admm.rho / 2 * d * ca.dot(S, S)
        g, lbg, ubg = self.flat.constraints(Y)
        if self.separation:
            E = xs["E"]
            w = self.cfg.safety.penalty
            # An exact penalty: zero slack whenever the half-planes leave a plan, so
            # the constraint holds as stated; past that, the least violation, instead of
            # a fallback onto a plan that the others' have moved against.
            phi = phi + w * ca.sum1(E) + w * ca.dot(E, E)
            gs = self.separation.g(Y, ps["sep"], E)
            g = ca.vertcat(ca.SX(g), gs)
            lbg = np.concatenate([lbg, np.full(gs.shape[0], -np.inf)])
            ubg = np.concatenate([ubg, np.zeros(gs.shape[0])])
        # The input bounds and the separation, slack once the vehicle follows its slot:
        # each QP goes without them while its step keeps them (agents.sqp).
        screened = trailing_inequalities(lbg, ubg)
        spec = NlpSpec(x, p, r, phi, ca.SX(g), lbg, ubg, screened)
        self.solver = Solver(spec, self.cfg.solver)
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
        n, N, n_q = self.flat.basis.n, self.vehicles, self.cfg.n_q
        residual = TrackingResidual(self.flat, self.cfg)
        self.path_model = model = residual.model
        # Every vehicle's Y, then the one s; each vehicle's path model blocks (suffix i),
        # then each one's √Q_p (the problem frames differ per vehicle).
        self.x_layout = Layout.of(*((f"Y{i}", (n, n_q)) for i in range(N)), ("S", (n,)))
        self.p_layout = Layout.of(
            *(b for i in range(N) for b in model.blocks(str(i))),
            *((f"Qh{i}", (packed_size(n_q),)) for i in range(N)),
        )
        self.n_x = self.x_layout.size
        x, p = ca.SX.sym("x", self.n_x), ca.SX.sym("p", self.p_layout.size)
        xs, ps = self.x_layout.symbols(x), self.p_layout.symbols(p)
        S = xs["S"]
        rs, phi, gs, lbg, ubg = [], 0, [], [], []
        for i in range(N):
            Y, Qh = xs[f"Y{i}"], ps[f"Qh{i}"]
            r, phi_speed = residual(Y, S, ps, Qh, str(i))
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
