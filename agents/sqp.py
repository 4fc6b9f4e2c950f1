"""A Gauss–Newton SQP for the spline MPC problems.

The problems are nonlinear least squares plus a convex quadratic (the s-speed term of
(16a) and the ADMM terms of (26)):

    min ‖r(x, p)‖² + φ(x, p)   s.t.  lbx ≤ x ≤ ubx,  lbg ≤ g(x, p) ≤ ubg.

Each iteration solves one dense QP (DAQP) with the Gauss–Newton Hessian 2 JᵀJ + ∇²φ,
positive semidefinite by construction, so no convexification is ever needed: the
exact Hessian of (16a) is indefinite away from the solution, which made CasADi's
sqpmethod fail. Steps are accepted by backtracking on an ℓ1 merit function.

Every CasADi function is built once and evaluated through its zero-copy buffer on
numpy arrays allocated once: at this problem size a plain call costs more in argument
conversion than in arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from agents.compiled import compiled

FEAS_TOL = 1e-8


@dataclass(frozen=True)
class NlpSpec:
    """Symbols and expressions of one problem; φ must be quadratic in x."""

    x: ca.SX
    p: ca.SX
    r: ca.SX
    phi: ca.SX
    g: ca.SX
    lbg: np.ndarray
    ubg: np.ndarray
    # The last `screened` rows of g, inequalities all, are left out of a QP while its step
    # keeps them without them (`trailing_inequalities`).
    screened: int = 0


def trailing_inequalities(lbg: np.ndarray, ubg: np.ndarray) -> int:
    """How many of the last rows of g are inequalities: the rows a QP can go without."""
    narrow = np.flatnonzero(ubg - lbg <= 4 * FEAS_TOL)
    return int(len(lbg) - (narrow[-1] + 1 if narrow.size else 0))


# Halvings of the step before the line search gives up and takes the last one.
LINE_SEARCH_HALVINGS = 12
LINE_SEARCH_EXHAUSTED = "line search exhausted"


def truncated(status: str) -> bool:
    """Whether a solve stopped short of converging: it hit max_iter (this SQP's status,
    or IPOPT's), or a line search ran out of halvings and took a step that did not lower
    the merit function enough. Such a solve may still succeed (its plan is used)."""
    return (
        status.startswith("max_iter")
        or LINE_SEARCH_EXHAUSTED in status
        or status == "Maximum_Iterations_Exceeded"
    )


@dataclass(frozen=True)
class Result:
    x: np.ndarray
    lam_g: np.ndarray
    success: bool
    iterations: int
    status: str


class Buffered:
    """A CasADi function bound to numpy arrays, by the names of its inputs and outputs:
    write `arg[name][:]`, call, read `out[name]` (nonzeros, column-major)."""

    def __init__(self, f: ca.Function, bind: dict[str, np.ndarray] | None = None) -> None:
        self._buf, self._eval = f.buffer()
        bind = bind or {}
        self.arg = {
            f.name_in(i): bind.get(f.name_in(i), np.zeros(f.nnz_in(i))) for i in range(f.n_in())
        }
        self.out = {f.name_out(i): np.zeros(f.nnz_out(i)) for i in range(f.n_out())}
        for i, a in enumerate(self.arg.values()):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self.out.values()):
            self._buf.set_res(i, memoryview(a))

    def __call__(self) -> None:
        self._eval()

    def stats(self) -> dict:
        return self._buf.stats()


def _qp(n: int, a: ca.Sparsity) -> ca.Function:
    """DAQP for n variables, with constraint rows of sparsity `a` and a dense Hessian."""
    return ca.conic(
        "qp",
        "daqp",
        {"h": ca.Sparsity.dense(n, n), "a": a},
        # DAQP's default primal tolerance (1e-6) would leave steps that violate the
        # linearised input constraints by more than the margin FEAS_TOL.
        {"error_on_fail": False, "daqp": {"primal_tol": 1e-11}},
    )


class GaussNewtonSQP:
    """Solve an `NlpSpec` from a warm start; built once, called every MPC step."""

    def __init__(
        self, spec: NlpSpec, max_iter: int = 20, tol: float = 1e-8, compile: bool = False
    ) -> None:
        x, p = spec.x, spec.p
        native = compiled if compile else lambda f: f
        self.n_x, self.n_g, self.n_r = x.shape[0], spec.g.shape[0], spec.r.shape[0]
        # Inequalities are solved to a margin inside their bounds, so that an iterate
        # accepted within the tolerance still satisfies the true bounds.
        wide = spec.ubg - spec.lbg > 4 * FEAS_TOL
        self.lbg = np.where(wide, spec.lbg + FEAS_TOL, spec.lbg)
        self.ubg = np.where(wide, spec.ubg - FEAS_TOL, spec.ubg)
        Jg = ca.jacobian(spec.g, x)
        # Screened rows (NlpSpec.screened): DAQP's time grows with its rows, about 0.8 µs
        # each at this size: the separation's 84 rows of a marine agent made its QP four
        # times as slow while none of them was active, and a unicycle's 177 input rows,
        # slack once it follows its slot, cost 150 µs of a 170 µs QP. An iteration
        # first solves the QP without them, which is the full QP's solution whenever its
        # step keeps them (a convex QP's optimum that satisfies the rows left out is
        # optimal with them, their multipliers 0), and the full QP only when it does not;
        # it goes to the full QP at once while the last multipliers hold one of them
        # active. The oracle gives the kept rows' Jacobian for that QP and the screened
        # rows' for the check.
        self.n_kept = k = self.n_g - spec.screened
        extra, names = [], []
        if spec.screened:
            extra = [Jg[:k, :], ca.densify(Jg[k:, :])]
            names = ["Jg0", "Js"]
        oracle = ca.Function(
            "oracle",
            [x, p],
            [
                spec.r,
                ca.densify(ca.jacobian(spec.r, x)),
                spec.g,
                Jg,
                ca.gradient(spec.phi, x),
                ca.densify(ca.hessian(spec.phi, x)[0]),
                *extra,
            ],
            ["x", "p"],
            ["r", "Jr", "g", "Jg", "grad_phi", "hess_phi", *names],
        )
        merit = ca.Function(
            "merit", [x, p], [ca.dot(spec.r, spec.r), spec.g], ["x", "p"], ["rr", "g"]
        )
        o = self._oracle = Buffered(native(oracle))
        self._merit = Buffered(native(merit))
        # The constraint Jacobian goes from the oracle's output straight into the QP.
        self._qp = q = Buffered(_qp(self.n_x, Jg.sparsity()), {"a": o.out["Jg"]})
        self._reduced = None
        if spec.screened:
            # The QP without the screened rows reads the full one's arguments in place.
            shared = {n: q.arg[n] for n in ("h", "g", "lbx", "ubx")}
            shared |= {n: q.arg[n][:k] for n in ("lba", "uba", "lam_a0")}
            self._reduced = Buffered(
                _qp(self.n_x, Jg[:k, :].sparsity()), shared | {"a": o.out["Jg0"]}
            )
            self._Js = o.out["Js"].reshape((spec.screened, self.n_x), order="F")
            self._screened_uba, self._screened_lba = q.arg["uba"][k:], q.arg["lba"][k:]
            self._screened_lower = bool(np.isfinite(spec.lbg[k:]).any())
        self.max_iter, self.tol = max_iter, tol

    def _violation_sum(self, g: np.ndarray) -> float:
        if not self.n_g:
            return 0.0
        return float(np.maximum(np.maximum(self.lbg - g, g - self.ubg), 0.0).sum())

    def _merit_at(self, x: np.ndarray, p: np.ndarray) -> tuple[float, float, float]:
        """(‖r‖², ℓ1 violation, worst violation) at x."""
        self._merit.arg["x"][:] = x
        self._merit.arg["p"][:] = p
        self._merit()
        g = self._merit.out["g"]
        if not self.n_g:
            return float(self._merit.out["rr"][0]), 0.0, 0.0
        v = np.maximum(np.maximum(self.lbg - g, g - self.ubg), 0.0)
        return float(self._merit.out["rr"][0]), float(v.sum()), float(v.max())

    def solve(
        self,
        x0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lam_g0: np.ndarray | None = None,
    ) -> Result:
        n = self.n_x
        x = np.clip(x0, lbx, ubx)
        lam_g = np.zeros(self.n_g) if lam_g0 is None else lam_g0.copy()
        o, q = self._oracle, self._qp
        o.arg["p"][:] = p
        converged = exhausted = False
        last = None  # the size of the last step, where it was taken whole
        for it in range(1, self.max_iter + 1):
            o.arg["x"][:] = x
            o()
            r, g, gphi = o.out["r"], o.out["g"], o.out["grad_phi"]
            Jr = o.out["Jr"].reshape((self.n_r, n), order="F")
            H = 2.0 * (Jr.T @ Jr) + o.out["hess_phi"].reshape((n, n), order="F")
            H.flat[:: n + 1] += 1e-9
            grad = 2.0 * (Jr.T @ r) + gphi
            q.arg["h"][:] = H.ravel(order="F")
            q.arg["g"][:] = grad
            q.arg["lba"][:] = self.lbg - g
            q.arg["uba"][:] = self.ubg - g
            q.arg["lbx"][:] = lbx - x
            q.arg["ubx"][:] = ubx - x
            q.arg["lam_a0"][:] = lam_g
            step = None if lam_g[self.n_kept :].any() else self._reduced_step()
            if step is not None:
                d, lam_g = step
            else:
                try:
                    q()
                except RuntimeError as e:  # an ill-posed QP is reported by raising
                    return Result(x, lam_g, False, it, f"qp rejected: {e}")
                stats = q.stats()
                if not stats["success"]:
                    return Result(x, lam_g, False, it, f"qp failed: {stats['return_status']}")
                d, lam_g = q.out["x"].copy(), q.out["lam_a"].copy()
            if not np.all(np.isfinite(d)):
                return Result(x, lam_g, False, it, "non-finite step")
            size, bound = float(np.max(np.abs(d))), self.tol * (1.0 + np.max(np.abs(x)))
            if size <= bound or (last is not None and size * size <= bound * last):
                # Converged: a step this small is below the merit function's round-off,
                # or the next one would be: Gauss–Newton contracts the steps at a rate,
                # size / last, that after two whole steps predicts the next one, size²
                # / last. That saves the iteration that only confirms it (the third of
                # a separated marine fleet's solves, whose second step is 1e-5 of its
                # first and the third 1e-9 of the second).
                x = np.clip(x + d, lbx, ubx)
                converged = True
                break
            # Merit differences: φ is quadratic, so its change along d is exact from its
            # gradient and Hessian, free of the cancellation of two large values.
            mu = 1.0 + (float(np.abs(lam_g).max()) if self.n_g else 0.0)
            Hphi = o.out["hess_phi"].reshape((n, n), order="F")
            dphi1, dphi2 = float(gphi @ d), float(d @ Hphi @ d) / 2
            rr0 = float(r @ r)
            viol0 = self._violation_sum(g)
            slope = min(float(grad @ d) - mu * viol0, 0.0)
            t = 1.0
            for _ in range(LINE_SEARCH_HALVINGS):
                rr1, viol1, _ = self._merit_at(x + t * d, p)
                change = rr1 - rr0 + t * dphi1 + t * t * dphi2 + mu * (viol1 - viol0)
                if change <= 1e-4 * t * slope:
                    break
                t *= 0.5
            else:
                exhausted = True
            x = np.clip(x + t * d, lbx, ubx)
            last = size if t == 1.0 else None
        status = "converged" if converged else "max_iter"
        if exhausted:
            status += ", line search exhausted"
        if self._merit_at(x, p)[2] > FEAS_TOL:
            x = self._restore(x, p, lbx, ubx)
            status += ", restored"
        if self._merit_at(x, p)[2] > FEAS_TOL:
            return Result(x, lam_g, False, it, status.replace("restored", "infeasible"))
        return Result(x, lam_g, True, it, status)

    def _reduced_step(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The QP's step and multipliers from the QP without the screened rows, whose
        arguments are the full one's; None where that QP fails or its step leaves a
        screened row."""
        r = self._reduced
        if r is None:
            return None
        try:
            r()
        except RuntimeError:
            return None
        if not r.stats()["success"]:
            return None
        d = r.out["x"]
        Jd = self._Js @ d
        if np.any(Jd > self._screened_uba) or (
            self._screened_lower and np.any(Jd < self._screened_lba)
        ):
            return None
        lam = np.zeros(self.n_g)
        lam[: self.n_kept] = r.out["lam_a"]
        return d.copy(), lam

    def _restore(
        self, x: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, rounds: int = 4
    ) -> np.ndarray:
        """Feasibility restoration: the smallest steps onto the linearised constraints
        (Gauss–Newton projection), for the small violations a truncated SQP leaves."""
        o, q = self._oracle, self._qp
        n = self.n_x
        for _ in range(rounds):
            o.arg["x"][:] = x
            o()
            g = o.out["g"]
            q.arg["h"][:] = np.eye(n).ravel()
            q.arg["g"][:] = 0.0
            q.arg["lba"][:] = self.lbg - g
            q.arg["uba"][:] = self.ubg - g
            q.arg["lbx"][:] = lbx - x
            q.arg["ubx"][:] = ubx - x
            try:
                q()
            except RuntimeError:
                return x
            if not q.stats()["success"]:
                return x
            x = np.clip(x + q.out["x"], lbx, ubx)
            if self._merit_at(x, p)[2] <= FEAS_TOL:
                break
        return x
