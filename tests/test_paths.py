"""Arc-length paths, eq. (8), and their local polynomial fits, eqs. (21)-(22)."""

import math

import numpy as np
import pytest

from agents.paths import (
    CirclePath,
    LinePath,
    LocalFit,
    Path,
    SinePath,
    WaypointPath,
    make_path,
)

# Fourth-order central differences: truncation ~ h⁴|p⁽⁵⁾|/30 and rounding ~ eps|p|/h
# both stay well below 1e-8 for |p| up to a few thousand metres, even at the crests
# of the steep sine, where the second-order quotient's h²|p⁽³⁾|/6 reaches 3e-8.
H = 1e-3

WAYPOINTS = ((0.0, 0.0), (50.0, 0.0), (50.0, 40.0), (0.0, 80.0), (10.0, 120.0), (60.0, 120.0))

PATHS = {
    "sine": SinePath(),
    "sine-steep": SinePath(amplitude=40.0, wavelength=60.0),
    "line": LinePath(start=(3.0, -2.0), heading=0.7),
    "circle": CirclePath(center=(5.0, 5.0), radius=20.0),
    "circle-cw": CirclePath(center=(0.0, 0.0), radius=7.5, start_angle=1.0, ccw=False),
    "waypoints": WaypointPath(points=WAYPOINTS, radius=8.0),
}


def s_grid(path: Path) -> np.ndarray:
    """Negative s, several periods or turns, and both ends of a finite path."""
    if math.isfinite(path.length):
        return np.linspace(-60.0, path.length + 60.0, 20_001)
    return np.linspace(-900.0, 2500.0, 20_001)


def central_difference(path: Path, s: np.ndarray) -> np.ndarray:
    p = path.position
    return (8 * (p(s + H) - p(s - H)) - (p(s + 2 * H) - p(s - 2 * H))) / (12 * H)


def smooth_points(path: Path, s: np.ndarray) -> np.ndarray:
    """s away from a waypoint path's line-arc joints, where the curvature jumps.

    Across a joint the difference quotient mixes the two pieces and is off the
    tangent by order H/radius; only the norm is checked there.
    """
    if isinstance(path, WaypointPath):
        joints = path._pieces.s0
        return s[np.min(np.abs(s[:, None] - joints[None, :]), axis=1) > 3 * H]
    return s


@pytest.mark.parametrize("name", PATHS)
def test_unit_speed_by_finite_differences(name: str) -> None:
    path = PATHS[name]
    s = s_grid(path)
    speed = np.linalg.norm(central_difference(path, s), axis=-1)
    assert np.max(np.abs(speed - 1.0)) < 1e-8


@pytest.mark.parametrize("name", PATHS)
def test_tangent_matches_finite_difference(name: str) -> None:
    path = PATHS[name]
    s = smooth_points(path, s_grid(path))
    assert np.max(np.abs(central_difference(path, s) - path.tangent(s))) < 1e-8


@pytest.mark.parametrize("name", PATHS)
def test_rotation_is_proper(name: str) -> None:
    path = PATHS[name]
    s = s_grid(path)
    R = path.rotation(s)
    assert R.shape == (*s.shape, 2, 2)
    eye = np.einsum("...ji,...jk->...ik", R, R)
    assert np.max(np.abs(eye - np.eye(2))) < 1e-12
    assert np.max(np.abs(np.linalg.det(R) - 1.0)) < 1e-12
    assert np.array_equal(R[..., 0], path.tangent(s))


@pytest.mark.parametrize("name", PATHS)
def test_shapes_follow_s(name: str) -> None:
    path = PATHS[name]
    assert path.position(1.5).shape == (2,)
    assert path.tangent(np.zeros((3, 4))).shape == (3, 4, 2)
    assert path.rotation(np.zeros((3, 4))).shape == (3, 4, 2, 2)
    assert isinstance(path, Path)


def test_sine_starts_at_origin_and_lies_on_the_curve() -> None:
    """Eq. (30) with σ(0) = 0."""
    path = SinePath(amplitude=15.0, wavelength=200.0)
    assert np.array_equal(path.position(0.0), [0.0, 0.0])
    xy = path.position(np.linspace(-900.0, 2500.0, 5001))
    on_curve = 15.0 * np.sin(2 * np.pi * xy[:, 0] / 200.0)
    assert np.max(np.abs(xy[:, 1] - on_curve)) < 1e-11


def test_sine_arc_length_matches_quadrature() -> None:
    """σ inverts the arc length, including past θ = π/2 and for negative s."""
    path = SinePath(amplitude=15.0, wavelength=200.0)
    k, A = 2 * np.pi / 200.0, 15.0
    x = np.linspace(-350.0, 450.0, 200_001)
    speed = np.sqrt(1.0 + (A * k * np.cos(k * x)) ** 2)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(x))])
    arc -= np.interp(0.0, x, arc)
    picks = np.arange(0, len(x), 10_000)
    assert np.max(np.abs(path.position(arc[picks])[:, 0] - x[picks])) < 1e-6
    assert path.position(path.period_length)[0] == pytest.approx(200.0, abs=1e-11)
    assert path.position(-3 * path.period_length)[0] == pytest.approx(-600.0, abs=1e-11)


def test_zero_amplitude_sine_is_a_line() -> None:
    s = np.linspace(-10.0, 10.0, 11)
    assert np.allclose(SinePath(amplitude=0.0).position(s), np.stack([s, 0 * s], axis=-1))


def test_circle_closes_after_one_turn() -> None:
    for path in (PATHS["circle"], PATHS["circle-cw"]):
        turn = 2 * np.pi * path.radius
        start = path.position(0.0)
        assert np.allclose(path.position(turn), start, atol=1e-12)
        assert np.allclose(path.position(-3 * turn), start, atol=1e-11)
        assert np.linalg.norm(start - np.asarray(path.center)) == pytest.approx(path.radius)


def test_circle_default_start_heads_along_x() -> None:
    path = CirclePath(center=(0.0, 10.0), radius=10.0)
    assert np.allclose(path.position(0.0), [0.0, 0.0], atol=1e-12)
    assert np.allclose(path.tangent(0.0), [1.0, 0.0], atol=1e-12)
    assert np.allclose(CirclePath((0.0, 10.0), 10.0, ccw=False).tangent(0.0), [-1.0, 0.0])


def test_line_closed_form() -> None:
    path = LinePath(start=(1.0, 2.0), heading=np.pi / 2)
    assert np.allclose(path.position(np.array([-3.0, 5.0])), [[1.0, -1.0], [1.0, 7.0]])


def test_waypoints_hit_straight_segments_away_from_corners() -> None:
    path = PATHS["waypoints"]
    pts = np.array(WAYPOINTS)
    assert np.array_equal(path.position(0.0), pts[0])
    assert np.allclose(path.position(path.length), pts[-1], atol=1e-12)

    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    u = seg / seg_len[:, None]
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", u[:-1], u[1:]), -1.0, 1.0))
    # An arc meets its segments r·tan(Δ/2) from the corner and stays that close to it.
    reach = path.radius * np.tan(turn / 2)

    xy = path.position(np.linspace(0.0, path.length, 4001))
    rel = xy[:, None, :] - pts[None, :-1, :]
    along = np.einsum("ijk,jk->ij", rel, u)
    across = np.abs(rel[..., 0] * u[None, :, 1] - rel[..., 1] * u[None, :, 0])
    on_segment = (along >= -1e-9) & (along <= seg_len + 1e-9)
    to_polyline = np.where(on_segment, across, np.inf).min(axis=1)
    to_corner = np.linalg.norm(xy[:, None, :] - pts[None, 1:-1, :], axis=2)
    straight = np.all(to_corner > reach[None, :] + 1e-9, axis=1)
    assert np.count_nonzero(straight) > 0.5 * len(xy)
    assert np.max(to_polyline[straight]) < 1e-12
    assert np.all(np.any(to_corner <= reach[None, :] + 1e-9, axis=1) | straight)


def test_waypoint_fillet_geometry() -> None:
    """A right-angle corner: the arc meets both segments r from the corner."""
    r = 5.0
    path = WaypointPath(points=((0.0, 0.0), (20.0, 0.0), (20.0, 20.0)), radius=r)
    assert path.length == pytest.approx(15.0 + np.pi * r / 2 + 15.0)
    assert np.allclose(path.position(15.0), [15.0, 0.0])
    assert np.allclose(path.position(15.0 + np.pi * r / 2), [20.0, 5.0])
    mid = path.position(15.0 + np.pi * r / 4)
    assert np.linalg.norm(mid - [15.0, 5.0]) == pytest.approx(r)
    # Beyond the ends the path goes straight on.
    assert np.allclose(path.position(-4.0), [-4.0, 0.0])
    assert np.allclose(path.position(path.length + 4.0), [20.0, 24.0])


def test_waypoint_path_is_c1() -> None:
    path = PATHS["waypoints"]
    joints = path._pieces.s0
    eps = 1e-9
    assert np.max(np.abs(path.position(joints - eps) - path.position(joints + eps))) < 1e-8
    assert np.max(np.abs(path.tangent(joints - eps) - path.tangent(joints + eps))) < 1e-8


def test_collinear_and_exactly_fitting_waypoints() -> None:
    straight = WaypointPath(points=((0.0, 0.0), (5.0, 0.0), (10.0, 0.0)), radius=3.0)
    assert straight.length == pytest.approx(10.0)
    assert np.allclose(straight.tangent(np.linspace(-1.0, 11.0, 7)), [1.0, 0.0])
    # Two right-angle fillets of radius 5 use up the whole 10 m middle segment.
    tight = WaypointPath(points=((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), radius=5.0)
    assert tight.length == pytest.approx(5.0 + np.pi * 5.0 + 5.0)


@pytest.mark.parametrize(
    ("kind", "params", "match"),
    [
        ("spiral", {}, "spiral"),
        ("sine", {"amp": 3.0}, "amp"),
        ("sine", {"wavelength": 0.0}, "wavelength"),
        ("circle", {"radius": 3.0}, "center"),
        ("circle", {"center": (0.0, 0.0), "radius": -1.0}, "radius"),
        ("circle", {"center": (0.0, 0.0, 1.0), "radius": 1.0}, "center"),
        ("line", {"heading": math.nan}, "heading"),
        ("waypoints", {"points": [(0.0, 0.0)], "radius": 1.0}, "at least 2"),
        ("waypoints", {"points": [(0.0, 0.0), (1.0, 0.0)], "radius": 0.0}, "radius"),
        ("waypoints", {"points": [(0, 0), (5, 0), (5, 5)], "radius": 10.0}, "does not fit"),
        ("waypoints", {"points": [(0, 0), (5, 0), (5, 0)], "radius": 1.0}, "coincide"),
        ("waypoints", {"points": [(0, 0), (5, 0), (1, 0)], "radius": 1.0}, "reverses"),
    ],
)
def test_make_path_errors_name_the_problem(kind: str, params: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_path(kind, **params)


def test_make_path_builds_each_kind() -> None:
    assert make_path("sine") == SinePath()
    assert make_path("line", start=[1, 2], heading=0.5) == LinePath((1.0, 2.0), 0.5)
    assert make_path("circle", center=[0, 0], radius=3) == CirclePath((0.0, 0.0), 3.0)
    wp = make_path("waypoints", points=[[0, 0], [10, 0], [10, 10]], radius=2)
    assert wp == WaypointPath(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0)), 2.0)
    assert math.isfinite(wp.length)


def evaluate_fit(fit: LocalFit, P: np.ndarray, R: np.ndarray, sigma: np.ndarray):
    V = np.vander(sigma / fit.s_T, fit.m + 1, increasing=True)
    return V @ P, np.einsum("jk,kab->jab", V, R)


# Measured maxima over σ ∈ [0, 75] of ‖p - Σ P_k (σ/s_T)^k‖ for the paper's sine:
# 8.1e-3 (s0 = 0), 1.20e-2 (s0 = 20), 6.2e-3 (s0 = 50), 1.28e-2 worst over a period;
# for the entries of R_p the worst over a period is 1.16e-3.
SINE_FIT_BOUND = 1.5e-2
SINE_ROTATION_FIT_BOUND = 2e-3


@pytest.mark.parametrize("s0", [-40.0, 0.0, 20.0, 50.0, 100.0, 137.3, 1000.0])
def test_local_fit_of_the_sine_path(s0: float) -> None:
    """The paper's setting: s_T = 75, m = 5."""
    path, fit = SinePath(), LocalFit(s_T=75.0, m=5)
    P, R = fit(path, s0)
    assert P.shape == (6, 2)
    assert R.shape == (6, 2, 2)
    sigma = np.linspace(0.0, 75.0, 1501)
    p_fit, R_fit = evaluate_fit(fit, P, R, sigma)
    err_p = np.max(np.linalg.norm(p_fit - path.position(s0 + sigma), axis=-1))
    err_R = np.max(np.abs(R_fit - path.rotation(s0 + sigma)))
    print(f"s0 = {s0}: position fit error {err_p:.3e} m, rotation fit error {err_R:.3e}")
    assert err_p < SINE_FIT_BOUND
    assert err_R < SINE_ROTATION_FIT_BOUND
    # The fitted R_p stays a near-rotation: orthonormal, det 1, with R[1,0] = -R[0,1].
    eye = np.einsum("...ji,...jk->...ik", R_fit, R_fit)
    assert np.max(np.abs(eye - np.eye(2))) < 2 * SINE_ROTATION_FIT_BOUND
    assert np.max(np.abs(np.linalg.det(R_fit) - 1.0)) < 2 * SINE_ROTATION_FIT_BOUND
    assert np.allclose(R[:, 0, 0], R[:, 1, 1], atol=1e-12)
    assert np.allclose(R[:, 1, 0], -R[:, 0, 1], atol=1e-12)


def test_sine_fit_error_over_a_period() -> None:
    path, fit = SinePath(), LocalFit(s_T=75.0, m=5)
    sigma = np.linspace(0.0, 75.0, 751)
    worst_p = worst_R = 0.0
    for s0 in np.linspace(0.0, path.period_length, 64):
        P, R = fit(path, s0)
        p_fit, R_fit = evaluate_fit(fit, P, R, sigma)
        err_p = np.max(np.linalg.norm(p_fit - path.position(s0 + sigma), axis=-1))
        worst_p = max(worst_p, err_p)
        worst_R = max(worst_R, np.max(np.abs(R_fit - path.rotation(s0 + sigma))))
    print(f"worst sine fit error over one period: {worst_p:.3e} m, rotation {worst_R:.3e}")
    assert worst_p < SINE_FIT_BOUND
    assert worst_R < SINE_ROTATION_FIT_BOUND


def test_local_fit_is_exact_for_a_line() -> None:
    path, fit = LinePath(start=(4.0, -1.0), heading=-2.3), LocalFit(s_T=75.0, m=5)
    sigma = np.linspace(0.0, 75.0, 301)
    for s0 in (-120.0, 0.0, 33.0):
        P, R = fit(path, s0)
        p_fit, R_fit = evaluate_fit(fit, P, R, sigma)
        assert np.max(np.abs(p_fit - path.position(s0 + sigma))) < 1e-10
        assert np.max(np.abs(R_fit - path.rotation(s0 + sigma))) < 1e-10
        # Constant frame, linear position: higher coefficients vanish.
        assert np.max(np.abs(P[2:])) < 1e-10
        assert np.max(np.abs(R[1:])) < 1e-10


def test_local_fit_scaled_variable_and_nodes() -> None:
    fit = LocalFit(s_T=75.0, m=5)
    assert len(fit.nodes) == 12
    assert np.all((fit.nodes > 0.0) & (fit.nodes < 75.0))
    assert np.all(np.diff(fit.nodes) > 0.0)
    # P[k] multiplies (σ/s_T)^k: a unit-speed line's P[1] is s_T times its direction.
    P, _ = fit(LinePath(), 0.0)
    assert np.allclose(P[1], [75.0, 0.0])
    assert len(LocalFit(s_T=10.0, m=3, n_nodes=20).nodes) == 20


def test_local_fit_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="s_T"):
        LocalFit(s_T=0.0, m=5)
    with pytest.raises(ValueError, match="n_nodes"):
        LocalFit(s_T=75.0, m=5, n_nodes=4)
