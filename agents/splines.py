"""B-spline algebra on fixed knot vectors, eqs. (17)-(19).

Every operation on a spline with fixed knots is a numeric matrix applied to its
coefficients (evaluation, derivative, antiderivative, shift, basis change), or, for
the product, an elementwise product of two such maps followed by one more. So the
same code serves numpy coefficient arrays and CasADi symbols: `apply` dispatches the
matrix product, and nothing else needs to know which kind it holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

Coeffs = np.ndarray | ca.SX | ca.MX | ca.DM


def apply(M: np.ndarray, c: Coeffs) -> Coeffs:
    """M @ c for numpy arrays and CasADi matrices alike; structural zeros of M stay out
    of CasADi's expression graph."""
    if isinstance(c, ca.SX | ca.MX | ca.DM):
        return ca.mtimes(ca.sparsify(ca.DM(M)), c)
    return M @ c


@dataclass(frozen=True, eq=False)
class Basis:
    """A B-spline basis of the given degree on a nondecreasing knot vector."""

    knots: np.ndarray
    degree: int

    @classmethod
    def clamped_uniform(cls, T: float, n_intervals: int, degree: int) -> Basis:
        """Clamped uniform knots on [0, T]: degree + n_intervals coefficients."""
        inner = np.linspace(0.0, T, n_intervals + 1)
        knots = np.concatenate([np.zeros(degree), inner, np.full(degree, T)])
        return cls(knots, degree)

    @classmethod
    def from_breakpoints(cls, breaks: np.ndarray, degree: int, continuity: np.ndarray) -> Basis:
        """Clamped basis with interior breakpoint b_i of smoothness C^continuity[i]."""
        mult = degree - np.asarray(continuity, dtype=int)
        if np.any(mult < 1) or np.any(mult > degree):
            raise ValueError("continuity must lie in [-1, degree - 1] at interior breakpoints")
        interior = np.repeat(breaks[1:-1], mult)
        knots = np.concatenate(
            [np.full(degree + 1, breaks[0]), interior, np.full(degree + 1, breaks[-1])]
        )
        return cls(knots, degree)

    @property
    def n(self) -> int:
        return len(self.knots) - self.degree - 1

    @property
    def domain(self) -> tuple[float, float]:
        return float(self.knots[self.degree]), float(self.knots[self.n])

    @cached_property
    def breakpoints(self) -> np.ndarray:
        lo, hi = self.domain
        b = np.unique(self.knots)
        return b[(b >= lo) & (b <= hi)]

    @cached_property
    def continuity(self) -> np.ndarray:
        """Smoothness order at each interior breakpoint."""
        mult = np.array([np.sum(self.knots == b) for b in self.breakpoints[1:-1]], dtype=int)
        return self.degree - mult

    def matrix(self, tau: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Rows: basis functions (or their derivative) at tau; beyond the domain the end
        polynomial pieces are extended."""
        if derivative == 0:
            return _basis_values(self.knots, self.degree, np.atleast_1d(np.asarray(tau, float)))
        if derivative > self.degree:
            return np.zeros((np.size(tau), self.n))
        db, D = self.derivative_map
        return db.matrix(tau, derivative - 1) @ D

    @cached_property
    def derivative_map(self) -> tuple[Basis, np.ndarray]:
        """(basis of degree p-1, D) with d/dτ Σ c_j b_j = Σ (D c)_j b'_j."""
        p, t, n = self.degree, self.knots, self.n
        D = np.zeros((n - 1, n))
        for j in range(n - 1):
            h = t[j + p + 1] - t[j + 1]
            if h > 0:
                D[j, j + 1] = p / h
                D[j, j] = -p / h
        return Basis(t[1:-1], p - 1), D

    @cached_property
    def antiderivative_map(self) -> tuple[Basis, np.ndarray]:
        """(basis of degree p+1, A) with ∫_{t0}^{τ} Σ c_j b_j = Σ (A c)_j b̃_j."""
        p, t, n = self.degree, self.knots, self.n
        w = (t[p + 1 : p + 1 + n] - t[:n]) / (p + 1)
        A = np.zeros((n + 1, n))
        for k in range(1, n + 1):
            A[k, :k] = w[:k]
        knots = np.concatenate([[t[0]], t, [t[-1]]])
        return Basis(knots, p + 1), A

    @cached_property
    def _fit_points(self) -> np.ndarray:
        """Enough points per interval to determine any piecewise polynomial of this degree."""
        return gauss(self.breakpoints, self.degree + 2)[0]

    @cached_property
    def _fit_pinv(self) -> np.ndarray:
        return sparsified(np.linalg.pinv(self.matrix(self._fit_points)))

    def fit_map(self, values_matrix_fn) -> np.ndarray:
        """Least-squares map to this basis from anything evaluated at its fit points."""
        return sparsified(self._fit_pinv @ values_matrix_fn(self._fit_points))

    @cached_property
    def local_dual(self) -> tuple[np.ndarray, np.ndarray]:
        """(points, F): a local left inverse of evaluation at `points`. Coefficient j is
        read off p + 1 values in one knot interval of its support, where the p + 1
        B-splines alive there are independent; so F has p + 1 entries per row and
        recovers any spline of this basis exactly from its values."""
        p, t = self.degree, self.knots
        spans = [k for k in range(p, self.n) if t[k + 1] > t[k]]
        cheb = np.cos(np.pi * (np.arange(p + 1) + 0.5) / (p + 1))
        pts = np.concatenate([(t[k] + t[k + 1]) / 2 + (t[k + 1] - t[k]) / 2 * cheb for k in spans])
        F = np.zeros((self.n, len(pts)))
        for j in range(self.n):
            inside = [i for i, k in enumerate(spans) if j <= k <= j + p]
            i = inside[len(inside) // 2]
            k = spans[i]
            cols = slice(i * (p + 1), (i + 1) * (p + 1))
            local = _basis_values(t, p, pts[cols])[:, k - p : k + 1]
            F[j, cols] = np.linalg.inv(local)[j - (k - p)]
        return pts, F

    def conversion_from(self, other: Basis) -> np.ndarray:
        """Matrix taking coefficients in `other` to this basis; exact when `other`'s
        space lies inside this one (degree elevation, knot insertion)."""
        pts, F = self.local_dual
        return sparsified(F @ other.matrix(pts))

    @cached_property
    def greville(self) -> np.ndarray:
        """Greville abscissae: the coefficients of the spline τ ↦ τ."""
        p, t = self.degree, self.knots
        return np.array([t[j + 1 : j + p + 1].mean() for j in range(self.n)])

    def polynomials(self, degree: int) -> np.ndarray:
        """Coefficients (n, degree + 1) of 1, τ, …, τ^degree, exact for degree ≤ p."""
        return self.fit_map(lambda tau: np.vander(tau, degree + 1, increasing=True))

    @cached_property
    def gram(self) -> np.ndarray:
        """G with ∫_0^T c(τ)² dτ = cᵀ G c: the L2 norm of a spline by its coefficients."""
        x, w = gauss(self.breakpoints, self.degree + 1)
        E = self.matrix(x)
        return E.T @ (w[:, None] * E)

    def shift_map(self, dt: float, exact_degree: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """Warm start (Algorithm 1, Fig. 2): the coefficients of τ ↦ c(τ + dt) on [0, T].

        c = a + r, with a the L2-orthogonal projection of c on the polynomials of degree
        ≤ min(exact_degree, p) and r the rest. a is shifted exactly (a polynomial is its
        own continuation past T); r is shifted with nothing past T; the sum is projected
        back onto the basis orthogonally in L2[0, T] (G). Returns (M, V): the map, and the
        polynomials it shifts exactly, an invariant subspace of M.

        Why iterating M cannot blow up (docs/design.md, "Warm start"): in the basis of
        V and its G-orthogonal complement M is block triangular. On V it is the exact
        shift, eigenvalues 1. On the complement it is P_r Π Z: Z (shift, zero past T)
        takes r to a function of L2 norm ‖r‖ over [dt, T] ≤ ‖r‖, and the orthogonal
        projections Π and P_r never lengthen, so ‖P_r M P_r‖_G ≤ 1 for every dt: its
        powers stay bounded and its eigenvalues inside the unit disc."""
        T, p = self.domain[1], self.degree
        b = self.breakpoints
        cuts = np.unique(np.concatenate([b, b - dt, [T - dt]]))
        # Gauss points on every piece where both c(τ) and c(τ + dt) are polynomials of
        # degree p: the integrals below are exact.
        x, w = gauss(cuts[(cuts >= 0) & (cuts <= T)], p + 1)
        E, Es = self.matrix(x), self.matrix(x + dt)
        inside = (x + dt <= T).astype(float)
        shifted = E.T @ (w[:, None] * Es)  # past T the end pieces, exact for polynomials
        cut = E.T @ ((w * inside)[:, None] * Es)
        G = self.gram
        V = self.polynomials(min(exact_degree, p))
        Pa = V @ np.linalg.solve(V.T @ G @ V, V.T @ G)
        M = np.linalg.solve(G, shifted @ Pa + cut @ (np.eye(self.n) - Pa))
        return sparsified(M), V

    def extrapolated_shift_map(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares coefficients of c(τ + dt), the affine part of c continued past T
        and the rest held at its final value: the most accurate one-step guess, exact on
        affine functions (returned as V). Its spectral radius exceeds 1 for ΔT below
        about 0.9 (1.038 at 0.5): iterated on z for a whole run, as the first warm start
        did (still `horizon.warm_start = "extrapolated"`), it blew the fleet apart after
        some hundred seconds; agents.warmstart applies it only to a re-solved s."""
        T = self.domain[1]
        cubic = self.fit_map(lambda tau: self.matrix(tau + dt))
        held = self.fit_map(lambda tau: self.matrix(np.minimum(tau + dt, T)))
        V = self.polynomials(1)
        affine = V @ np.linalg.pinv(V)
        return sparsified(cubic @ affine + held @ (np.eye(self.n) - affine)), V


def common_basis(a: Basis, b: Basis, degree: int) -> Basis:
    """Basis of the given degree on the shared breakpoints, smooth enough for both."""
    if not np.allclose(a.breakpoints, b.breakpoints):
        raise ValueError("bases must share their breakpoints")
    cont = np.minimum(a.continuity, b.continuity)
    return Basis.from_breakpoints(a.breakpoints, degree, np.minimum(cont, degree - 1))


@dataclass(frozen=True, eq=False)
class Product:
    """The exact product of two splines as a spline of degree p + q.

    coefficients = F ((A_a x) ⊙ (A_b y)): both factors evaluated at the fit points of the
    product basis, multiplied there, and fitted back; exact because the product lies in
    the product basis' space.
    """

    a: Basis
    b: Basis

    @cached_property
    def basis(self) -> Basis:
        return common_basis(self.a, self.b, self.a.degree + self.b.degree)

    @cached_property
    def _maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pts, F = self.basis.local_dual
        return F, self.a.matrix(pts), self.b.matrix(pts)

    def __call__(self, x: Coeffs, y: Coeffs) -> Coeffs:
        F, Ea, Eb = self._maps
        return apply(F, apply(Ea, x) * apply(Eb, y))


def gauss(breaks: np.ndarray, per_interval: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on every interval between `breaks`."""
    g, w = np.polynomial.legendre.leggauss(per_interval)
    lo, hi = breaks[:-1, None], breaks[1:, None]
    nodes = (lo + hi) / 2 + (hi - lo) / 2 * g[None, :]
    return nodes.ravel(), ((hi - lo) / 2 * w[None, :]).ravel()


def sparsified(M: np.ndarray, rel: float = 1e-13) -> np.ndarray:
    """Round-off entries set to exact zeros: B-spline maps are local, and a dense matrix
    of 1e-17s would couple every coefficient to every other in the solver's sparsity."""
    out = M.copy()
    out[np.abs(out) < rel * np.abs(M).max()] = 0.0
    return out


def _basis_values(t: np.ndarray, p: int, x: np.ndarray) -> np.ndarray:
    """Cox–de Boor recursion, vectorised over the points (The NURBS Book, A2.2)."""
    n = len(t) - p - 1
    span = np.searchsorted(t, x, side="right") - 1
    span = np.clip(span, p, n - 1)
    N = np.zeros((len(x), p + 1))
    N[:, 0] = 1.0
    left = np.zeros((len(x), p + 1))
    right = np.zeros((len(x), p + 1))
    for j in range(1, p + 1):
        left[:, j] = x - t[span + 1 - j]
        right[:, j] = t[span + j] - x
        saved = np.zeros(len(x))
        for r in range(j):
            denom = right[:, r + 1] + left[:, j - r]
            temp = np.divide(N[:, r], denom, out=np.zeros(len(x)), where=denom != 0)
            N[:, r] = saved + right[:, r + 1] * temp
            saved = left[:, j - r] * temp
        N[:, j] = saved
    out = np.zeros((len(x), n))
    rows = np.arange(len(x))[:, None]
    out[rows, span[:, None] - p + np.arange(p + 1)[None, :]] = N
    return out
