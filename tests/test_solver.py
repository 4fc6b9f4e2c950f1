"""The Gauss–Newton SQP finds the same local optimum as IPOPT."""

import re

import numpy as np
import pytest

from agents.core import AgentCore
from sim.fleet.runner import Fleet
from sim.scenario import load


@pytest.mark.parametrize("name", ["marine", "unicycle"])
def test_gauss_newton_matches_ipopt(name: str) -> None:
    plans = {}
    for plugin in ("gauss-newton", "ipopt"):
        scn = load(name, [f"solver.plugin={plugin}", "solver.max_iter=200", "solver.tol=1e-10"])
        fleet = Fleet(scn)
        core = AgentCore(scn.controller, 0, fleet.neighbours[0], fleet.offsets[0], fleet.path)
        from sim.plant.core import PlantCore

        x = PlantCore(scn).initial_states()[0]
        mem = core.start(x)
        for _ in range(3):
            out = core.plan(mem, x, 0.0, 0, advance=False)
            assert not out.fallback, out.status
            mem = out.memory
        plans[plugin] = out.plan
    a, b = plans["gauss-newton"], plans["ipopt"]
    assert np.abs(a.S - b.S).max() < 1e-4
    assert np.abs(a.Y - b.Y).max() < 1e-3


def _plans(scn, steps: int = 3) -> list:
    from sim.plant.core import PlantCore

    fleet = Fleet(scn)
    core = AgentCore(scn.controller, 0, fleet.neighbours[0], fleet.offsets[0], fleet.path)
    x = PlantCore(scn).initial_states()[0]
    mem, plans = core.start(x), []
    for _ in range(steps):
        out = core.plan(mem, x, 0.0, 0, advance=False)
        mem = out.memory
        plans.append(out.plan)
    return plans


# A small problem, so that compiling it takes a moment only.
SMALL = ["horizon.breakpoints=5", "horizon.quadrature_nodes=4", "horizon.fit_nodes=12"]


def test_compiled_functions_solve_as_the_virtual_machine_does(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("FLOTILLA_CACHE", str(tmp_path))
    vm = _plans(load("marine", [*SMALL, "solver.compile=false"]))
    native = _plans(load("marine", SMALL))  # compiled by default, with a compiler here
    libraries = sorted(tmp_path.glob("*.so"))
    assert [p.name.split("-")[0] for p in libraries] == ["merit", "oracle"]
    for a, b in zip(vm, native, strict=True):
        assert np.abs(a.S - b.S).max() < 1e-9
        assert np.abs(a.Y - b.Y).max() < 1e-9
    # A second process with the same problem loads the libraries instead of compiling.
    stamps = [p.stat().st_mtime_ns for p in libraries]
    _plans(load("marine", [*SMALL, "solver.compile=true"]), steps=1)
    assert [p.stat().st_mtime_ns for p in sorted(tmp_path.glob("*.so"))] == stamps


def test_the_solver_is_compiled_by_default_and_the_first_run_says_how_long_it_took(
    tmp_path, monkeypatch, caplog
) -> None:
    monkeypatch.setenv("FLOTILLA_CACHE", str(tmp_path))
    with caplog.at_level("INFO", logger="flotilla.compiled"):
        _plans(load("marine", SMALL), steps=1)
    assert "compiling oracle with" in caplog.text, caplog.text
    assert re.search(r"compiled oracle in \d+\.\d s", caplog.text), caplog.text
    caplog.clear()
    with caplog.at_level("INFO", logger="flotilla.compiled"):
        _plans(load("marine", SMALL), steps=1)
    assert "compiling" not in caplog.text  # once per machine


def test_without_a_compiler_the_functions_stay_on_the_virtual_machine(
    tmp_path, monkeypatch, caplog
) -> None:
    monkeypatch.setenv("FLOTILLA_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler")
    with caplog.at_level("WARNING", logger="flotilla.compiled"):
        plans = _plans(load("marine", SMALL), steps=1)  # the default: compile if one can
    assert "no C compiler: oracle stays on CasADi's virtual machine" in caplog.text
    assert not list(tmp_path.glob("*.so")) and np.isfinite(plans[0].S).all()


def _arctan_problem(max_iter: int = 20):
    """min atan(x − p)², with |x| ≤ 100 as the one constraint: Gauss–Newton's full step
    −atan(e)(1 + e²) overshoots the minimum x = p for |e| > 1.39, and further every time."""
    import casadi as ca

    from agents.sqp import GaussNewtonSQP, NlpSpec

    x, p = ca.SX.sym("x", 1), ca.SX.sym("p", 1)
    spec = NlpSpec(x, p, ca.atan(x - p), 1e-6 * x**2, x, np.array([-100.0]), np.array([100.0]))
    return GaussNewtonSQP(spec, max_iter=max_iter, tol=1e-10)


def test_the_line_search_keeps_gauss_newton_from_overshooting() -> None:
    solver = _arctan_problem()
    inf = np.array([np.inf])
    for start in (3.0, -6.0, 40.0):
        res = solver.solve(np.array([start]), np.array([1.0]), -inf, inf)
        assert res.success and res.status == "converged", res.status
        # φ = 1e-6 x² moves the minimum to 1 − 1e-6.
        assert abs(res.x[0] - (1.0 - 1e-6)) < 1e-8, (start, res.x)


def test_solves_cut_short_are_told_apart_from_converged_ones() -> None:
    from agents.sqp import truncated

    for status in ("max_iter", "max_iter, restored", "converged, line search exhausted"):
        assert truncated(status), status
    assert truncated("Maximum_Iterations_Exceeded")  # IPOPT's
    for status in ("converged", "converged, restored", "Solve_Succeeded", "qp failed: x"):
        assert not truncated(status), status


def _screened_pair():
    """min ‖x − a‖² s.t. x0 + x1 ≤ 1, as an inequality a QP may go without, and as a kept
    row; `a` is the last parameter."""
    import casadi as ca

    from agents.sqp import GaussNewtonSQP, NlpSpec

    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 2)
    spec = NlpSpec(x, p, x - p, ca.SX(0), x[0] + x[1], np.array([-np.inf]), np.array([1.0]), 1)
    kept = NlpSpec(x, p, x - p, ca.SX(0), x[0] + x[1], np.array([-np.inf]), np.array([1.0]), 0)
    return GaussNewtonSQP(spec), GaussNewtonSQP(kept)


def test_a_screened_row_is_left_out_while_slack_and_kept_while_its_multiplier_says_active(
    monkeypatch,
) -> None:
    from agents.sqp import GaussNewtonSQP, trailing_inequalities

    calls: list[bool] = []
    reduced = GaussNewtonSQP._reduced_step

    def spy(self):
        step = reduced(self)
        calls.append(step is not None)
        return step

    monkeypatch.setattr(GaussNewtonSQP, "_reduced_step", spy)
    screened, kept = _screened_pair()
    box = (np.full(2, -10.0), np.full(2, 10.0))
    # Slack at the optimum: every QP goes without the row.
    slack = screened.solve(np.zeros(2), np.array([0.2, 0.3]), *box)
    assert slack.success and np.allclose(slack.x, [0.2, 0.3]) and calls and all(calls)
    assert slack.lam_g[0] == 0.0
    # Active: the step without it leaves the row, so the full QP gives the step.
    calls.clear()
    active = screened.solve(np.zeros(2), np.array([1.0, 1.0]), *box)
    assert active.success and np.allclose(active.x, [0.5, 0.5], atol=1e-7)
    assert calls[0] is False and active.lam_g[0] > 0
    # From those multipliers the row is held active: no QP without it is tried.
    calls.clear()
    again = screened.solve(active.x, np.array([1.0, 1.0]), *box, active.lam_g)
    assert again.success and calls == []
    for a in ([0.2, 0.3], [1.0, 1.0], [3.0, -0.5]):
        same = kept.solve(np.zeros(2), np.array(a), *box)
        assert np.abs(same.x - screened.solve(np.zeros(2), np.array(a), *box).x).max() < 1e-9
    # Which rows are screened: the inequalities after the last equality.
    assert trailing_inequalities(np.array([0.0, -1, 0]), np.array([0.0, 1, np.inf])) == 2
    assert trailing_inequalities(np.array([-1.0, 0]), np.array([1.0, 0])) == 0
    assert trailing_inequalities(np.zeros(0), np.zeros(0)) == 0


def test_a_unicycle_qp_goes_without_its_input_rows() -> None:
    scn = load("unicycle", [])
    fleet = Fleet(scn)
    core = AgentCore(scn.controller, 0, fleet.neighbours[0], fleet.offsets[0], fleet.path)
    sqp = core.problem.solver._sqp
    assert sqp.n_g == 177 and sqp.n_kept == 0
