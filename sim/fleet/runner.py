"""The reference run: the fleet's controller and the plant in one process, in lockstep,
one loop for the distributed cores and for the centralised reference (sim.fleet.controllers).

The distributed cores exchange exactly the packets the networked run exchanges, over the
same emulated links, so a lockstep run over Zenoh, or the same process shells on threads
over the in-memory bus (sim.fleet.inprocess), gives this run's numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agents.central import CentralCore
from agents.core import AgentCore, Plan
from agents.faults import liars
from agents.formation import edges, neighbours, offsets
from agents.mission import Schedule, schedule
from agents.paths import Path, make_path
from sim.fleet.controllers import Centralized, Distributed, FleetController, Links
from sim.fleet.initial import starting_plans
from sim.fleet.netcfg import link_emulation
from sim.plant.core import PlantCore, Samples
from sim.scenario import Scenario


@dataclass
class Fleet:
    """The scenario's fixed geometry, derived once."""

    scn: Scenario
    path: Path = field(init=False)
    offsets: np.ndarray = field(init=False)
    neighbours: list[list[int]] = field(init=False)
    schedule: Schedule | None = field(init=False)  # the `[[mission]]` formations

    def __post_init__(self) -> None:
        cfg = self.scn.controller
        self.path = make_path(cfg.path.kind, **cfg.path.params)
        self.offsets = offsets(cfg.formation, cfg.n_q)
        self.schedule = schedule(cfg, self.path) if cfg.mission else None
        self.neighbours = neighbours(len(self.offsets), edges(cfg.graph, self.offsets))


@dataclass
class StepRecord:
    """One agent's bookkeeping for one step."""

    solve_ms: float
    fallback: bool
    iterations: int
    holding: bool = False  # its agent is gone: the vehicle flies its last plan, then holds
    late: bool = False  # its command missed the step's deadline (counted in `fallback` too)
    truncated: int = 0  # solves that hit max_iter or ran out of line search (agents.sqp)


@dataclass
class RunLog:
    """Everything a run produced, in the order the plant executed it."""

    samples: list[Samples] = field(default_factory=list)
    steps: list[list[StepRecord]] = field(default_factory=list)
    plans: list[list[Plan]] = field(default_factory=list)

    def add(self, samples: Samples, records: list[StepRecord], plans: list[Plan]) -> None:
        self.samples.append(samples)
        self.steps.append(records)
        self.plans.append(plans)

    def arrays(self) -> dict[str, np.ndarray]:
        cat = {
            k: np.concatenate([getattr(s, k) for s in self.samples])
            for k in ("t", "q", "u", "s", "s_dot")
        }
        cat["solve_ms"] = np.array([[r.solve_ms for r in rs] for rs in self.steps])
        cat["fallback"] = np.array([[r.fallback for r in rs] for rs in self.steps])
        cat["iterations"] = np.array([[r.iterations for r in rs] for rs in self.steps])
        cat["holding"] = np.array([[r.holding for r in rs] for rs in self.steps])
        cat["late"] = np.array([[r.late for r in rs] for rs in self.steps])
        cat["truncated"] = np.array([[r.truncated for r in rs] for rs in self.steps], dtype=int)
        return cat


def init_rounds(scn: Scenario) -> int:
    """Rounds at t = 0 (Algorithm 1's initialisation); the last one's plan is cmd(0)."""
    return max(1, scn.admm.K_init)


def run(scn: Scenario, controller: FleetController, steps: int) -> RunLog:
    """`steps` MPC steps of `controller` in closed loop with the scenario's plant."""
    plant = PlantCore(scn)
    X = plant.initial_states()
    controller.start(X)
    log = RunLog()
    for k in range(steps):
        t = k * scn.horizon.dt
        cut = [0] * scn.vehicles  # truncated solves, over the step's rounds
        # What the vehicles report (measured once a step, and what their autopilots fly
        # on), or for a controller that plans from the truth, the truth.
        X_hat = plant.measure(X, t)
        X_in = X_hat if controller.navigated else X
        # At t = 0 the central reference solves as often as the agents initialise, so
        # both start from a converged plan.
        for r in range(init_rounds(scn) if k == 0 else 1):
            issued = controller.plan(X_in, t, k, advance=k > 0 and r == 0)
            cut = [c + o.truncated for c, o in zip(cut, issued, strict=True)]
            controller.absorb(k, r)
        plans = [o.plan for o in issued]
        X, samples = plant.advance(X, t, plans, X_hat)
        records = [
            StepRecord(o.solve_ms, o.fallback, o.iterations, truncated=c)
            for o, c in zip(issued, cut, strict=True)
        ]
        log.add(samples, records, plans)
    return log


def fleet_controller(
    scn: Scenario,
    centralized: bool = False,
    solve_hook: Callable[[int, int, AgentCore], None] | None = None,
) -> FleetController:
    """The scenario's distributed cores over its emulated links, or the central core."""
    fleet = Fleet(scn)
    if centralized:
        return Centralized(CentralCore(scn.controller, fleet.offsets, fleet.path), scn.run.s_init)
    # One problem per agent, as in the networked run: the QP solver keeps its working
    # set between calls, so a shared one would make the results depend on call order.
    cores = [
        AgentCore(scn.controller, i, fleet.neighbours[i], fleet.offsets[i], fleet.path)
        for i in range(scn.vehicles)
    ]
    links = Links(scn.vehicles, link_emulation(scn), scn.network.encoding)
    faulty = liars(scn.faults, scn.admm.rho)
    return Distributed(cores, links, scn.run.s_init, solve_hook, faulty, starting_plans(scn))


def simulate(
    scn: Scenario,
    duration: float | None = None,
    centralized: bool = False,
    solve_hook: Callable[[int, int, AgentCore], None] | None = None,
) -> RunLog:
    """The reference run for `duration` (the scenario's by default): one relaxed-ADMM
    round per MPC step, or with `centralized` the central problem solved every step.
    `solve_hook(k, i, core)` runs before agent i's solve at step k (tests use it to
    break a solver)."""
    steps = round((duration or scn.run.duration) / scn.horizon.dt)
    return run(scn, fleet_controller(scn, centralized, solve_hook), steps)
