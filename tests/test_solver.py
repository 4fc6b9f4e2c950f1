"""The Gauss–Newton SQP finds the same local optimum as IPOPT."""

import numpy as np
import pytest

from agents.core import AgentCore
from sim.runner import Fleet
from sim.scenario import load


@pytest.mark.parametrize("name", ["marine", "unicycle"])
def test_gauss_newton_matches_ipopt(name: str) -> None:
    plans = {}
    for plugin in ("gauss-newton", "ipopt"):
        scn = load(name, [f"solver.plugin={plugin}", "solver.max_iter=200", "solver.tol=1e-10"])
        fleet = Fleet(scn)
        core = AgentCore(scn.controller, 0, fleet.neighbours[0], fleet.offsets[0], fleet.path)
        from sim.plant import PlantCore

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
