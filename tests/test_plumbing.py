"""Every scenario value that the controller or the plant reads changes the run, and the
way it should: a value that the loader accepts and nothing reads would otherwise pass
every other test. Short in-process runs (20 s of marine, the tables' other values as
shipped); `test_every_value_is_plumbed_or_exempt` keeps the list complete."""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from unittest import mock

import numpy as np
import pytest

from agents.config import ObstacleConfig
from agents.obstacles import Obstacle
from agents.vehicles import VEHICLES
from sim.fleet.runner import RunLog, simulate
from sim.plant.core import PlantCore
from sim.scenario import Scenario, load
from sim.vehicles import marine, plant_tables, unicycle
from tests.reference import TRIANGLE_20, SineByQuadrature

DURATION = 20.0


@dataclass(frozen=True)
class Run:
    scn: Scenario
    log: RunLog
    a: dict[str, np.ndarray]

    def late(self, lo: float = 15.0) -> np.ndarray:
        return self.a["t"] >= lo


# Tracing the plant's compiled step takes longer than a short run: runs whose plant has
# the same arguments share one (a pure function of them).
def _shared(build):
    """`build`, once per distinct arguments (by their repr: the field plant's configs hold
    lists, which do not hash)."""
    built: dict[str, object] = {}

    def shared(*args):
        key = repr(args)
        if key not in built:
            built[key] = build(*args)
        return built[key]

    return shared


_marine_stepper = _shared(marine.marine_stepper)
_unicycle_stepper = _shared(unicycle.unicycle_stepper)


@cache
def run(name: str = "marine", *overrides: str, duration: float = DURATION) -> Run:
    scn = load(name, [f"run.duration={duration}", *overrides])
    with (
        mock.patch.object(marine, "marine_stepper", _marine_stepper),
        mock.patch.object(unicycle, "unicycle_stepper", _unicycle_stepper),
    ):
        log = simulate(scn)
    return Run(scn, log, log.arrays())


def base() -> Run:
    return run()


def moved(a: Run, b: Run) -> float:
    """The largest difference between two runs' controlled points."""
    if a.a["q"].shape != b.a["q"].shape:
        return np.inf
    return float(np.abs(a.a["q"] - b.a["q"]).max())


def shape_in_path_frame(r: Run, path: SineByQuadrature | None = None) -> np.ndarray:
    """The formation around the barycenter in the path frame at the mean s, late in the run."""
    path = path or SineByQuadrature()
    q, s = r.a["q"][r.late()], r.a["s"][r.late()]
    R = path.rotation(s.mean(1))
    return np.einsum("kba,kib->kia", R, q - q.mean(1, keepdims=True))


def bary_off(r: Run, path: SineByQuadrature) -> float:
    """How far the barycenter is from `path` at the mean s, late in the run."""
    q, s = r.a["q"][r.late()], r.a["s"][r.late()]
    return float(np.linalg.norm(q.mean(1) - path.position(s.mean(1)), axis=-1).max())


def s_dot_late(r: Run) -> float:
    return float(r.a["s_dot"][r.late()].mean())


# Each case: the overrides, and what must hold of the run they give (base(): as shipped).
Check = Callable[[Run], None]


def _changes(min_diff: float = 1e-6, against: tuple[str, ...] = ()) -> Check:
    """The run moved by more than min_diff from the shipped one with `against` only."""

    def check(r: Run) -> None:
        assert moved(r, run("marine", *against)) > min_diff

    return check


def _duration(r: Run) -> None:
    assert r.a["t"][-1] < 12.0 <= base().a["t"][-1] and len(r.log.plans) == 12


def _s_init(r: Run) -> None:
    # s(0) = 30: every vehicle starts 30 m along the path, 15 m behind its slot, and
    # with s_init = 30 its s is 30 from the first sample on.
    assert np.allclose(r.a["s"][0], 30.0, atol=1e-9) and np.allclose(
        base().a["s"][0], 0.0, atol=1e-9
    )


def _horizon_T(r: Run) -> None:
    # s moves at about U_d = 1 m/s over the whole horizon: its last coefficient is T on.
    last = r.log.plans[0][0].S[-1] - r.log.plans[0][0].S[0]
    # Measured 39.995 and 49.997.
    assert abs(last - 40.0) < 0.5 and abs(base().log.plans[0][0].S[-1] - 50.0) < 0.5


def _dt(r: Run) -> None:
    assert len(r.log.plans) == 40 and np.allclose(np.diff(r.a["t"]), 0.5 / 20)


def _coefficients(n: int) -> Check:
    def check(r: Run) -> None:
        assert r.log.plans[-1][0].S.shape == (n,) and r.log.plans[-1][0].Y.shape == (n, 2)

    return check


def _collocation(r: Run) -> None:
    # Marine: the quadratic spline with a knot at every sample, N + 2 = 52 coefficients.
    assert r.log.plans[-1][0].S.shape == (52,)


def _q_s(r: Run) -> None:
    # A heavier speed term holds s closer to U_d during the transient: measured a mean
    # |ṡ − U_d| of 0.042 against 0.188 m/s in the first 10 s.
    first = r.a["t"] < 10.0
    gap = lambda x: np.abs(x.a["s_dot"][first] - 1.0).mean()  # noqa: E731
    assert gap(r) < 0.5 * gap(base())


def _u_d(r: Run) -> None:
    # Measured after 15 s: 0.517 and 1.026 m/s, still closing up on the slots.
    assert abs(s_dot_late(r) - 0.5) < 0.05 and abs(s_dot_late(base()) - 1.0) < 0.05


def _q_p(r: Run) -> None:
    # Ten times the weight on the path error closes the initial 15 m faster: a mean
    # error of 0.34 against 0.49 m from 5 s to 10 s, measured.
    early = (r.a["t"] >= 5.0) & (r.a["t"] < 10.0)
    err = lambda x: np.linalg.norm(shape_err(x, early), axis=-1).mean()  # noqa: E731
    assert err(r) < 0.9 * err(base())


def shape_err(r: Run, window: np.ndarray) -> np.ndarray:
    path = SineByQuadrature()
    s = r.a["s"][window]
    q_d = path.position(s) + np.einsum("kiab,ib->kia", path.rotation(s), TRIANGLE_20)
    return r.a["q"][window] - q_d


def _spread(r: Run) -> float:
    s = r.a["s"]
    return float((s.max(1) - s.min(1))[r.late(5.0)].max())


def _rho(r: Run) -> None:
    # A tenth of the penalty agrees less: a spread of 0.81 against 0.15 after 5 s, measured.
    assert _spread(r) > 2.0 * _spread(base())


def _k_init(r: Run) -> None:
    # Fewer rounds at t = 0: the first plans agree less on s, measured 0.87 against
    # 1.4e-3 with the scenario's 20 rounds.
    first = lambda x: np.ptp([p.S for p in x.log.plans[0]], axis=0).max()  # noqa: E731
    assert first(r) > 100 * first(base())


def _max_iter(r: Run) -> None:
    assert r.a["iterations"].max() == 1 < base().a["iterations"].max()


def _tol(r: Run) -> None:
    # Measured 234 SQP iterations in all against 240 (326 before the SQP stopped where
    # the next step it predicts is below the tolerance), and other plans.
    assert r.a["iterations"].sum() < base().a["iterations"].sum()
    assert moved(r, base()) > 0.0


def _ipopt(r: Run) -> None:
    # The reference solver finds the same plans (tests/test_solver.py), not bit for bit.
    assert 0.0 < moved(r, base()) < 1e-3


def _amplitude(r: Run) -> None:
    # Measured 2.9 cm from the sine of amplitude 5 m, 5.3 m from the scenario's.
    assert bary_off(r, SineByQuadrature(5.0)) < 0.09 < 1.0 < bary_off(r, SineByQuadrature(15.0))


def _side(r: Run) -> None:
    assert np.abs(shape_in_path_frame(r) - TRIANGLE_20 / 2).max() < 0.075  # measured 2.5 cm


def _line(r: Run) -> None:
    # Measured 0.15 m off after 15 s: a 100 m wide line is still closing up.
    line = np.column_stack([np.zeros(6), (np.arange(6) - 2.5) * 20.0])
    assert np.abs(shape_in_path_frame(r) - line).max() < 0.5


# Centred, so that the barycenter is on the path.
EXPLICIT = [[4.0, 0.0], [1.0, 3.0], [1.0, -3.0], [-2.0, 0.0], [-2.0, 4.0], [-2.0, -4.0]]


def _explicit(r: Run) -> None:
    assert np.abs(shape_in_path_frame(r) - np.array(EXPLICIT)).max() < 0.15  # measured 4.6 cm


def _vehicles(r: Run) -> None:
    assert r.a["q"].shape[1] == 3 and r.a["s"].shape[1] == 3


def _same_as_ring(r: Run) -> None:
    assert moved(r, base()) == 0.0


def _hand_length(r: Run) -> None:
    # At t = 0 every hull heads along x at rest: the hand is L ahead of the body origin.
    assert np.allclose(r.a["q"][0, :, 0] - base().a["q"][0, :, 0], -0.5, atol=1e-9)


def _positions(r: Run) -> None:
    d = r.a["q"][0] - base().a["q"][0]
    assert np.allclose(d[0], [1.0, 2.0], atol=1e-9) and np.allclose(d[1:], 0.0, atol=1e-9)


def _headings(r: Run) -> None:
    # Vehicle 0 turned by 0.5 rad: its hand L = 1 m ahead along the new heading.
    q0 = r.a["q"][0, 0]
    assert np.allclose(q0, [-5.0 + np.cos(0.5), np.sin(0.5)], atol=1e-9)


def _speeds(r: Run) -> None:
    # A surge speed of 1 m/s at t = 0 shows as the hand's velocity from the first step.
    v = np.gradient(r.a["q"][:20, 0, 0], r.a["t"][:20])
    assert np.allclose(r.a["q"][0], base().a["q"][0]) and v[:3].mean() > 0.5


def _behind(r: Run) -> None:
    # Poses by rule for 3 vehicles: 5 m instead of 15 m behind the slots at s(0) = 0,
    # back along the path's tangent there, (1, A k) normalised (30).
    apex = r.a["q"][0, 0] - run("marine", "formation.vehicles=3").a["q"][0, 0]
    tangent = np.array([1.0, 15.0 * 2 * np.pi / 200.0])
    assert np.allclose(apex, 10.0 * tangent / np.linalg.norm(tangent), atol=1e-6)


def _substeps(n: int) -> Check:
    def check(r: Run) -> None:
        assert np.allclose(np.diff(r.a["t"]), 1.0 / n)

    return check


def _unicycle(key: str, bound: float) -> Check:
    column, side = (0 if key.startswith("u1") else 1), key.split("_")[1]

    def check(r: Run) -> None:
        u = r.a["u"][..., column]
        if side == "max":
            assert u.max() <= bound + 1e-6 and base_unicycle().a["u"][..., column].max() > bound
        else:
            assert u.min() >= bound - 1e-6 and base_unicycle().a["u"][..., column].min() < bound

    return check


UNICYCLE = ("horizon.dt=0.5", "run.duration=20")


def base_unicycle() -> Run:
    return run("unicycle", *UNICYCLE)


# Vehicle 0 moved by (1, 2) m.
MOVED_0 = [[-4.0, 2.0], [-10.0, 8.0], [-15.0, 14.0], [-20.0, 0.0], [-15.0, -14.0], [-10.0, -8.0]]
SPEED_0 = "initial.speeds=[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]"
POLYNOMIAL = "horizon.path_model=polynomial"


def _feedback(r: Run) -> None:
    """The autopilot's gains act on how far the vehicle is from its plan. Vehicle 0
    starts at 0.5 m/s, its first plan from that state too, so the gains change the
    track only through the plant's own integration of the plan: a small but real change
    (measured 0.97 µm for kp = 3, 0.63 µm for kd = 3)."""
    assert moved(r, run("marine", SPEED_0)) > 2e-7


# A separation the shipped triangle (neighbours 10 m apart) cannot keep without giving.
SAFE = "safety.separation=12.0"


def _closest_after(r: Run, lo: float = 10.0) -> float:
    """The smallest distance between two controlled points from `lo` on."""
    q = r.a["q"][r.late(lo)]
    n = q.shape[1]
    return min(
        float(np.linalg.norm(q[:, i] - q[:, j], axis=-1).min())
        for i in range(n)
        for j in range(i + 1, n)
    )


def _separation(r: Run) -> None:
    # Measured: 12.26 m with it, 9.91 m without.
    assert _closest_after(base()) < 12.0 - 0.01 <= _closest_after(r)


def _with_separation(min_diff: float) -> Check:
    """Another [safety] value moves the run with separation 12 m."""

    def check(r: Run) -> None:
        assert moved(r, run("marine", SAFE)) > min_diff

    return check


def _penalty(r: Run) -> None:
    # A cheap slack gives the separation away sooner.
    assert _closest_after(r) < _closest_after(run("marine", SAFE)) - 0.01


# A circle and a square that the shipped fleet drives through in its first 20 s
# (measured: 0.90 m and 0.80 m inside them).
CIRCLE = Obstacle.of(ObstacleConfig(center=[8.0, 2.0], radius=2.5))
SQUARE_POINTS = [[6.0, 0.0], [10.0, 0.0], [10.0, 4.0], [6.0, 4.0]]
SQUARE = Obstacle.of(ObstacleConfig(points=SQUARE_POINTS))
OBSTACLE = "obstacles=[{center=[8.0, 2.0], radius=2.5}]"


def _outside(obstacle: Obstacle, clearance: float) -> Check:
    """The controlled points keep `clearance` off an obstacle they cross without it."""

    def check(r: Run) -> None:
        assert obstacle.distance(base().a["q"]).min() < 0
        assert obstacle.distance(r.a["q"]).min() >= clearance - 0.01

    return check


def _center(r: Run) -> None:
    # The same circle 2 m to the side moves the detour: measured 5.1 m.
    assert moved(r, run("marine", OBSTACLE)) > 1.0


def _radius(r: Run) -> None:
    # Kept off the 4 m circle, which the fleet avoiding the 2.5 m one enters.
    bigger = Obstacle.of(ObstacleConfig(center=[8.0, 2.0], radius=4.0))
    smaller = run("marine", OBSTACLE).a["q"]
    assert bigger.distance(smaller).min() < -0.01 <= bigger.distance(r.a["q"]).min()


LINE_AT_10 = 'mission=[{at=10.0, formation={shape="line"}}]'


def _mission_at(r: Run) -> None:
    """The run is the shipped one to the bit until the change, and not after it."""
    before = r.a["t"] < 10.0
    assert np.array_equal(r.a["q"][before], base().a["q"][before])
    assert np.abs(r.a["q"][~before] - base().a["q"][~before]).max() > 0.1


def _mission_formation(r: Run) -> None:
    # A triangle of side 10 instead of a line 20 m apart from 10 s on: measured 49 m.
    line = run("marine", LINE_AT_10)
    before = r.a["t"] < 10.0
    assert np.array_equal(r.a["q"][before], line.a["q"][before])
    assert np.abs(r.a["q"][~before] - line.a["q"][~before]).max() > 0.1


def _mission_speed(r: Run) -> None:
    """The same run until the change; from then on the path parameter slows down."""
    before, late = r.a["t"] < 10.0, r.late()
    assert np.array_equal(r.a["q"][before], base().a["q"][before])
    assert r.a["s_dot"][late].mean() < base().a["s_dot"][late].mean() - 0.05


def _mission_path(r: Run) -> None:
    """The same run until the change; from then on s restarts on the new path."""
    before = r.a["t"] < 10.0
    assert np.array_equal(r.a["q"][before], base().a["q"][before])
    assert np.abs(r.a["s"][~before]).min() < 0.1 < base().a["s"][~before].min()


CASES: dict[str, tuple[tuple[str, ...], Check]] = {
    "run.duration": (("run.duration=12",), _duration),
    "run.s_init": (("run.s_init=30.0", "initial.positions=[]"), _s_init),
    "horizon.T": (("horizon.T=40.0",), _horizon_T),
    "horizon.dt": (("horizon.dt=0.5",), _dt),
    "horizon.degree": (("horizon.degree=2",), _coefficients(12)),
    "horizon.breakpoints": (("horizon.breakpoints=9",), _coefficients(11)),
    # The polynomial fit's settings, with the fit (path_model = "polynomial"), against
    # the run with the fit alone: against the shipped run the fit itself moves it.
    "horizon.m": (("horizon.m=3", POLYNOMIAL), _changes(0.02, (POLYNOMIAL,))),  # 6.8 cm
    "horizon.s_T": (("horizon.s_T=50.0",), _changes(0.01)),  # measured 2.8 cm
    "horizon.quadrature_nodes": (("horizon.quadrature_nodes=4",), _changes(4e-7)),  # 1.25 µm
    "horizon.fit_nodes": (("horizon.fit_nodes=12", POLYNOMIAL), _changes(2e-5, (POLYNOMIAL,))),
    "horizon.fit_weight_length": (
        ("horizon.fit_weight_length=30.0", POLYNOMIAL),
        _changes(2e-3, (POLYNOMIAL,)),
    ),  # measured 5.8 mm; horizon.fit_nodes 60 µm
    "horizon.parametrisation": (("horizon.parametrisation=collocation",), _collocation),
    # z moved whole by the old map instead of ρ s and the rest apart: measured 2.2 mm.
    "horizon.warm_start": (("horizon.warm_start=extrapolated",), _changes(7e-4)),
    # The paper's polynomial fit instead of the path at the nodes: measured 4.4 mm.
    "horizon.path_model": (("horizon.path_model=polynomial",), _changes(1.5e-3)),
    # z − ρ s shifted with the horizon instead of held: measured 0.12 m in the first 20 s.
    "horizon.consensus_memory": (("horizon.consensus_memory=shifted",), _changes(0.04)),
    "cost.Q_p": (("cost.Q_p=[[10.0, 0.0], [0.0, 10.0]]",), _q_p),
    "cost.Q_s": (("cost.Q_s=100.0",), _q_s),
    "cost.U_d": (("cost.U_d=0.5",), _u_d),
    "admm.rho": (("admm.rho=1.0",), _rho),
    "admm.alpha": (("admm.alpha=0.3",), _changes(0.07)),  # measured 0.21 m
    "admm.K_init": (("admm.K_init=2",), _k_init),
    "solver.plugin": (("solver.plugin=ipopt",), _ipopt),
    "solver.max_iter": (("solver.max_iter=1",), _max_iter),
    "solver.tol": (("solver.tol=1e-3",), _tol),
    "path.kind": (("path.kind=line", "path.params={}"), _changes(4.0)),  # measured 12 m
    "path.params": (("path.params={amplitude=5.0, wavelength=200.0}",), _amplitude),
    "formation.shape": (("formation.shape=line",), _line),
    "formation.side": (("formation.side=10.0",), _side),
    "formation.vehicles": (("formation.vehicles=3",), _vehicles),
    "formation.offsets": (
        ("formation.shape=explicit", f"formation.offsets={EXPLICIT}"),
        _explicit,
    ),
    "graph.kind": (("graph.kind=complete",), _changes(0.1)),  # measured 0.30 m
    "graph.edges": (
        ("graph.kind=explicit", "graph.edges=[[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [0, 5]]"),
        _same_as_ring,
    ),
    "graph.k": (("graph.kind=knn", "graph.k=3"), _changes(0.08)),  # measured 0.24 m
    "marine.L": (("marine.L=0.5",), _hand_length),
    "marine.current": (("marine.current=[0.0, 0.0]",), _changes(0.04)),  # measured 0.13 m
    "plant.min_substeps": (("plant.min_substeps=40",), _substeps(40)),
    "plant.max_substep": (("plant.max_substep=0.01",), _substeps(100)),
    "plant.kp": (("plant.kp=3.0", SPEED_0), _feedback),
    "plant.kd": (("plant.kd=3.0", SPEED_0), _feedback),
    "initial.positions": ((f"initial.positions={MOVED_0}",), _positions),
    "initial.headings": (("initial.headings=[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]",), _headings),
    "initial.speeds": (("initial.speeds=[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]",), _speeds),
    "initial.behind": (("formation.vehicles=3", "initial.behind=5.0"), _behind),
    "safety.separation": ((SAFE,), _separation),
    # Pairs whose plans stay 13 m apart are left out: measured 16.5 m.
    "safety.radius": ((SAFE, "safety.radius=13.0"), _with_separation(1.0)),
    "safety.penalty": ((SAFE, "safety.penalty=1.0"), _penalty),
    # The B-spline's own hull instead of two pieces per interval: measured 17.3 m.
    "safety.subdivisions": ((SAFE, "safety.subdivisions=1"), _with_separation(1.0)),
    # 5 s constrained instead of 10: measured 9.8 m.
    "safety.lookahead": ((SAFE, "safety.lookahead=5.0"), _with_separation(1.0)),
    "safety.clearance": ((OBSTACLE, "safety.clearance=2.0"), _outside(CIRCLE, 2.0)),
    "obstacles.center": (("obstacles=[{center=[8.0, 4.0], radius=2.5}]",), _center),
    "obstacles.radius": (("obstacles=[{center=[8.0, 2.0], radius=4.0}]",), _radius),
    "obstacles.points": (
        (f"obstacles=[{{points={SQUARE_POINTS}}}]", "safety.clearance=1.0"),
        _outside(SQUARE, 1.0),
    ),
    "mission.at": ((LINE_AT_10,), _mission_at),
    "mission.formation": (("mission=[{at=10.0, formation={side=10.0}}]",), _mission_formation),
    "mission.speed": (("mission=[{at=10.0, speed=0.5}]",), _mission_speed),
    "mission.path": (
        ('mission=[{at=10.0, path={kind="line", params={start=[5.0, 4.0], heading=0.4}}}]',),
        _mission_path,
    ),
}
for _key, _bound in {"u1_min": 0.5, "u1_max": 1.2, "u2_min": -0.2, "u2_max": 0.2}.items():
    CASES[f"unicycle.{_key}"] = ((f"unicycle.{_key}={_bound}",), _unicycle(_key, _bound))


@pytest.mark.parametrize("key", sorted(CASES))
def test_the_value_changes_the_run(key: str) -> None:
    overrides, check = CASES[key]
    name = "unicycle" if key.startswith("unicycle.") else "marine"
    extra = UNICYCLE if name == "unicycle" else ()
    r = run(name, *extra, *overrides)
    assert not r.a["fallback"].any()
    check(r)


# The hull's coefficients enter the plant only. The feedback linearisation (34)-(35) makes
# the hand fly ÿ = u whatever they are. Its inputs are accelerations (force / m11, moment
# / m33, sim.vehicles.marine), so the surge and yaw terms d11, m33 and d33 cancel exactly and the
# motion does not depend on them at all; m11, m22 and d22 shape the unactuated sway, so
# the hull moves otherwise while the hand stays on its plan to the integration error.
# Measured over one step from a turning state, doubling each: the hull's state moved by
# 0.05 to 2.2 for m11, m22, d22, by 4e-16 for the others; the hand by 3e-6 at most.
SWAY = ("m11", "m22", "d22")
LAUV = (*SWAY, "m33", "d11", "d33")


@pytest.mark.parametrize("name", LAUV)
def test_hull_coefficients_change_the_hull_not_the_hand(name: str) -> None:
    scn = load("marine")
    plans = base().log.plans[3]
    X = np.array([[-5.0, 0.0, 0.1, 0.8, 0.1, 0.05]] * 6)
    X_ref, s_ref = PlantCore(scn).advance(X, 3.0, plans)
    value = getattr(scn.tables["lauv"], name) * 2.0
    X_new, s_new = PlantCore(load("marine", [f"lauv.{name}={value}"])).advance(X, 3.0, plans)
    if name in SWAY:
        assert np.abs(X_new - X_ref).max() > 0.01
        assert np.abs(s_new.q - s_ref.q).max() < 1e-5
    else:
        assert np.abs(X_new - X_ref).max() < 1e-12


def test_hold_speed_is_the_speed_of_a_safe_plan() -> None:
    from sim.plant.hold import safe_plan

    r = base()
    X = np.array([[0.0, 0.0, 0.0, 0.5, 0.0, 0.0]] * 6)
    for v in (0.2, 0.7):
        plant = PlantCore(load("marine", [f"plant.hold_speed={v}"]))
        plan = safe_plan(plant, X, 0, 3.0, r.log.plans[3][0])
        velocity = plant.basis.matrix(np.array([1.0]), 1)[0] @ plan.Y
        assert np.allclose(np.linalg.norm(velocity), v, atol=1e-9)


# What neither the controller nor the plant reads, and tables that the shipped marine run
# does not use, with where they are tested instead.
EXEMPT = {
    "run.name": "a label in summary.json",
    "run.vehicle": "each kind's own runs (tests/test_closed_loop.py, tests/test_quadrotor.py);"
    " a table of another kind refused: tests/test_scenario.py",
    "run.fleet": "the key prefix: tests/test_net_keys.py, tests/test_runtime.py",
    "solver.compile": "the same plans to 1e-9: tests/test_solver.py",
    "lauv.source": "a citation",
    "network.*": "the processes' meeting and waiting: tests/test_runtime.py, test_faults.py",
    "security.*": "tests/test_security.py",
    "links.*": "emulated links: tests/test_links.py, tests/test_long_runs.py",
    "horizon.check_warm_start": "a refusal when the scenario loads: tests/test_warmstart.py",
    "admm.check_packets": "honest packets pass, lies are refused: tests/test_plausibility.py",
    "faults.*": "agents that send wrong values: tests/test_plausibility.py",
    "verdict.*": "judges the run afterwards, changes none of it: tests/test_verdict.py",
    "quadrotor.*": "the quadrotor's limits and body: tests/test_quadrotor*.py",
    "quadrotor_autopilot.*": "its tracking controller: tests/test_quadrotor_body.py",
    "formation.plane": "3-D formations: tests/test_quadrotor.py, tests/test_formation.py",
    "control.*": "the NSB baseline: tests/test_compare.py",
    "actuators.*": "the field plant: tests/test_field.py",
    "sea.*": "the field plant: tests/test_field.py",
    "navigation.*": "the field plant: tests/test_field.py",
    "wheels.*": "wheel limits and slip: tests/test_wheels.py",
    "lauv.model": "the full LAUV model: tests/test_field.py",
    "lauv.du": "the full LAUV model: tests/test_field.py",
    "lauv.dv": "the full LAUV model: tests/test_field.py",
    "lauv.dr": "the full LAUV model: tests/test_field.py",
    "lauv.d23": "the full LAUV model: tests/test_field.py",
    "lauv.d32": "the full LAUV model: tests/test_field.py",
    "marine.v_max": "the controller's bounds: tests/test_field.py",
    "safety.reach_speed": "a plan past its horizon, which a short run has none of: "
    "tests/test_separation.py",
    "marine.a_max": "the controller's bounds: tests/test_field.py",
}
COVERED_ELSEWHERE_HERE = {f"lauv.{n}" for n in LAUV} | {"plant.hold_speed"}


def test_every_value_is_plumbed_or_exempt() -> None:
    hints = typing.get_type_hints(Scenario)

    def table(name: str) -> type:
        """A table's class; for a list of tables (`[[obstacles]]`), its entries'."""
        tp = hints[name]
        return typing.get_args(tp)[0] if typing.get_origin(tp) is list else tp

    keys = {
        f"{t.name}.{f.name}"
        for t in dataclasses.fields(Scenario)
        if t.name != "tables"
        for f in dataclasses.fields(table(t.name))
    }
    # Each vehicle kind's own tables, on both sides (agents.vehicles, sim.vehicles).
    keys |= {
        f"{table}.{f.name}"
        for name, kind in VEHICLES.items()
        for table, cls in {**kind.tables, **plant_tables(name)}.items()
        for f in dataclasses.fields(cls)
    }
    exempt = {k for k in keys if k in EXEMPT or f"{k.split('.')[0]}.*" in EXEMPT}
    missing = keys - set(CASES) - COVERED_ELSEWHERE_HERE - exempt
    assert not missing, f"scenario values without a plumbing test: {sorted(missing)}"
