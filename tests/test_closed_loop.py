"""The paper's two case studies, and the cases where its formulation breaks, in closed loop."""

import numpy as np
import pytest

from agents.sqp import Result
from sim.output import write_run
from sim.runner import Fleet, simulate, simulate_centralized
from sim.scenario import load
from sim.summary import summarize, timeseries

CIRCLE = ["path.kind=circle", "path.params={center=[0.0, 60.0], radius=60.0}"]


def _run(name: str, duration: float, overrides=(), centralized: bool = False):
    scn = load(name, list(overrides))
    log = simulate_centralized(scn, duration) if centralized else simulate(scn, duration)
    arrays = log.arrays()
    ts = timeseries(Fleet(scn), arrays)
    return scn, log, ts, summarize(scn, ts, arrays)


@pytest.fixture(scope="module")
def marine():
    return _run("marine", 200.0)


def test_marine_converges_to_the_formation(marine) -> None:
    scn, _, ts, summary = marine
    late = ts["t"] >= 60.0
    assert ts["path_error"][late].max() <= 0.01
    spread = ts["s"].max(1) - ts["s"].min(1)
    assert spread[late].max() <= 1e-3
    bary = ts["q"].mean(1)
    speed = np.linalg.norm(np.gradient(bary, ts["t"], axis=0), axis=1)
    assert np.abs(speed[late] - scn.cost.U_d).max() <= 0.05 * scn.cost.U_d
    assert summary["fleet"]["fallbacks"] == 0


def test_marine_distributed_cost_is_within_5_percent_of_centralized(marine) -> None:
    *_, summary = marine
    *_, central = _run("marine", 200.0, centralized=True)
    d, c = summary["fleet"]["closed_loop_cost"], central["fleet"]["closed_loop_cost"]
    assert c <= d * 1.001  # the reference is the better controller ...
    assert abs(d - c) <= 0.05 * c  # ... by less than 5 %


def test_unicycle_converges_within_its_input_bounds() -> None:
    _, _, ts, summary = _run("unicycle", 100.0)
    late = ts["t"] >= 60.0
    assert ts["path_error"][late].max() <= 0.05
    assert max(a["max_input_violation"] for a in summary["agents"]) <= 1e-6
    assert np.diff(ts["t"]).max() <= 0.01 + 1e-12  # inputs sampled every 10 ms or less


def test_unicycle_converges_with_half_second_steps() -> None:
    _, _, ts, summary = _run("unicycle", 100.0, ["horizon.dt=0.5"])
    assert ts["path_error"][ts["t"] >= 60.0].max() <= 0.05
    assert max(a["max_input_violation"] for a in summary["agents"]) <= 1e-6


@pytest.mark.parametrize(("name", "overrides"), [("marine", []), ("unicycle", ["horizon.dt=0.5"])])
def test_a_full_turn_on_a_circle(name: str, overrides: list[str]) -> None:
    """The unicycle's z = tan(x3/2) would pass ±π on a circle; the heading frame keeps
    the problem regular for the whole turn."""
    duration = 2 * np.pi * 60.0 + 40.0
    _, _, ts, summary = _run(name, duration, [*CIRCLE, *overrides])
    late = ts["t"] >= 60.0
    assert ts["path_error"][late].max() <= 0.05
    assert ts["s"][-1].min() > 2 * np.pi * 60.0  # more than one full turn
    assert max(a["max_input_violation"] for a in summary["agents"]) <= 1e-6


def test_solver_failure_falls_back_to_the_previous_plan(tmp_path) -> None:
    scn = load("marine")
    broken = {(5, 2), (6, 2), (7, 2), (30, 0)}
    saved = {}

    def hook(k: int, i: int, core) -> None:
        solver = core.problem.solver
        saved.setdefault("solve", solver.solve)
        if (k, i) in broken:
            solver.solve = lambda x0, *a, **kw: Result(
                np.full_like(x0, np.nan), np.zeros(0), False, 1, "forced failure"
            )
        else:
            solver.solve = saved["solve"]

    log = simulate(scn, 60.0, solve_hook=hook)
    arrays = log.arrays()
    for k, i in broken:
        assert arrays["fallback"][k, i]
        assert log.plans[k][i].fallback and log.plans[k][i].t0 < k * scn.horizon.dt
    assert arrays["fallback"].sum() == len(broken)
    assert all(
        np.all(np.isfinite(p.Y)) and np.all(np.isfinite(p.S)) for ps in log.plans for p in ps
    )
    assert np.all(np.isfinite(arrays["q"])) and np.all(np.isfinite(arrays["u"]))
    summary = write_run(scn, log, tmp_path)
    assert summary["agents"][2]["fallbacks"] == 3 and summary["fleet"]["fallbacks"] == 4
