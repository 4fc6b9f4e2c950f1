"""B-spline toolkit against scipy.interpolate.BSpline, and exactness of the algebra."""

import casadi as ca
import numpy as np
import pytest
from scipy.interpolate import BSpline

from agents.splines import Basis, Product, common_basis

rng = np.random.default_rng(7)
TAU = np.linspace(0.0, 50.0, 1001)


@pytest.fixture(params=[(50.0, 10, 3), (20.0, 4, 2), (7.0, 6, 5)])
def basis(request) -> Basis:
    return Basis.clamped_uniform(*request.param)


def test_clamped_uniform_sizes() -> None:
    b = Basis.clamped_uniform(50.0, 10, 3)
    assert b.n == 13 and b.domain == (0.0, 50.0)
    assert np.allclose(b.breakpoints, np.linspace(0, 50, 11))


def test_values_and_derivatives_match_scipy(basis: Basis) -> None:
    c = rng.normal(size=basis.n)
    ref = BSpline(basis.knots, c, basis.degree)
    tau = np.linspace(*basis.domain, 777)
    assert np.abs(basis.matrix(tau) @ c - ref(tau)).max() < 1e-10
    for r in range(1, basis.degree + 1):
        assert np.abs(basis.matrix(tau, r) @ c - ref.derivative(r)(tau)).max() < 1e-10 * 10**r


def test_antiderivative_matches_scipy(basis: Basis) -> None:
    c = rng.normal(size=basis.n)
    ab, A = basis.antiderivative_map
    tau = np.linspace(*basis.domain, 555)
    ref = BSpline(basis.knots, c, basis.degree).antiderivative()
    assert np.abs(ab.matrix(tau) @ (A @ c) - ref(tau)).max() < 1e-10


def test_products_are_exact() -> None:
    b = Basis.clamped_uniform(50.0, 10, 3)
    x, y = rng.normal(size=b.n), rng.normal(size=b.n)
    sq = Product(b, b)
    vx, vy = BSpline(b.knots, x, 3)(TAU), BSpline(b.knots, y, 3)(TAU)
    assert sq.basis.degree == 6
    assert np.abs(sq.basis.matrix(TAU) @ sq(x, y) - vx * vy).max() < 1e-9
    cube = Product(b, sq.basis)
    assert np.abs(cube.basis.matrix(TAU) @ cube(x, sq(y, y)) - vx * vy**2).max() < 1e-9


def test_product_on_casadi_symbols_equals_numpy() -> None:
    b = Basis.clamped_uniform(50.0, 10, 3)
    P = Product(b, b)
    x, y = ca.SX.sym("x", b.n), ca.SX.sym("y", b.n)
    f = ca.Function("f", [x, y], [P(x, y)])
    cx, cy = rng.normal(size=b.n), rng.normal(size=b.n)
    assert np.abs(np.asarray(f(cx, cy)).ravel() - P(cx, cy)).max() < 1e-12


def test_conversion_into_a_larger_space_is_exact() -> None:
    b = Basis.clamped_uniform(50.0, 10, 3)
    db, D = b.derivative_map
    big = common_basis(db, Product(b, b).basis, 6)
    c = rng.normal(size=b.n)
    M = big.conversion_from(db)
    assert np.abs(big.matrix(TAU) @ (M @ (D @ c)) - b.matrix(TAU, 1) @ c).max() < 1e-9


def test_shift_map_is_exact_on_quadratics_and_follows_the_old_spline() -> None:
    b = Basis.clamped_uniform(50.0, 10, 3)
    S, V = b.shift_map(1.5)
    assert V.shape == (b.n, 3)
    for f in (lambda t: 3.0 - 2.0 * t, lambda t: 1.0 + 0.5 * t - 0.01 * t**2):
        c = b.fit_map(lambda t, f=f: f(t)[:, None]).ravel()
        assert np.abs(b.matrix(TAU) @ (S @ c) - f(TAU + 1.5)).max() < 1e-10
    # Away from the end, the shift follows a smooth spline closely: sin(τ/10) to 1.2e-3
    # on [0, 30] at ΔT = 1.5 (measured); the rest of its error is the cut past T.
    c = b.fit_map(lambda t: np.sin(0.1 * t)[:, None]).ravel()
    near = TAU <= 30.0
    err = np.abs((b.matrix(TAU) @ (S @ c) - b.matrix(TAU + 1.5) @ c)[near]).max()
    assert err < 3e-3


def test_greville_coefficients_represent_identity() -> None:
    b = Basis.clamped_uniform(50.0, 10, 3)
    assert np.abs(b.matrix(TAU) @ b.greville - TAU).max() < 1e-12
