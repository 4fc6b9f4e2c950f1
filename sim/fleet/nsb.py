"""The NSB/LOS baseline (agents.nsb) in closed loop with the plant, in process: the
reference run of its processes over the bus, the one central process that gathers every
vehicle's state (`flotilla nsb`) or, in the distributed variant, one agent per vehicle
(`flotilla agent`, agents.nsb_process)."""

from __future__ import annotations

from agents.command import command_basis
from agents.nsb import NsbCore
from sim.fleet.runner import Fleet, RunLog, StepRecord
from sim.plant.core import PlantCore
from sim.scenario import Scenario


def make_nsb(scn: Scenario, fleet: Fleet | None = None) -> NsbCore:
    """The scenario's NSB controller."""
    fleet = fleet or Fleet(scn)
    cfg = scn.controller
    return NsbCore(
        scn.control,
        scn.run.vehicle,
        cfg.tables[next(iter(cfg.tables))],
        command_basis(scn.horizon, scn.run.vehicle),
        fleet.path,
        fleet.offsets,
        fleet.neighbours,
        scn.cost.U_d,
        scn.horizon.dt,
    )


def simulate_nsb(scn: Scenario, duration: float | None = None) -> RunLog:
    """The NSB controller and the plant in one process, one control step per ΔT: the
    reference run of the NSB processes over the bus (agents.nsb_process), which read the
    same measured states off the plant's state messages."""
    core = make_nsb(scn)
    plant = PlantCore(scn)
    X = plant.initial_states()
    mem = core.start(scn.run.s_init)
    steps = round((duration or scn.run.duration) / scn.horizon.dt)
    log = RunLog()
    for k in range(steps):
        t = k * scn.horizon.dt
        out = core.step(mem, plant.measure(X, t), t, k)
        mem = out.memory
        X, samples = plant.advance(X, t, out.plans, plant.measure(X, t))
        log.add(samples, [StepRecord(float(ms), False, 0) for ms in out.vehicle_ms], out.plans)
    return log
