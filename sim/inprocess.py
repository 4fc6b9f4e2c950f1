"""The process shells of a whole fleet in one process, over the in-memory bus.

Same shells, same messages, same codec as the networked run, on threads instead of
processes: the agent and plant shells cannot tell the difference.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from agents.process import make_core
from net.bus import Bus, MemoryBus, MemoryHub
from sim.netcfg import agent_timing, run_scenario_agent
from sim.plant_process import PlantReport, PlantTiming, run_plant
from sim.scenario import Scenario


def run_shells(
    scn: Scenario,
    steps: int,
    out: Path | None = None,
    observers: Sequence[Callable[[Bus], Callable[[], None]]] = (),
) -> PlantReport:
    """A lockstep run of every shell on its own thread; returns the plant's report.

    Each observer (a logger) gets its own bus before any shell starts, so it sees step 0,
    and returns what to call once the run is over."""
    hub = MemoryHub()
    timing = agent_timing(scn, realtime=False)
    status: dict[str, int] = {}
    cores = [make_core(scn.controller, i) for i in range(scn.vehicles)]
    gate = threading.Lock()

    def agent(i: int) -> None:
        bus = MemoryBus(hub)
        try:
            status[f"agent {i}"] = run_scenario_agent(scn, cores[i], bus, steps, timing, gate)
        finally:
            bus.close()

    observer_buses = [MemoryBus(hub) for _ in observers]
    finishers = [watch(b) for watch, b in zip(observers, observer_buses, strict=True)]
    threads = [threading.Thread(target=agent, args=(i,), daemon=True) for i in range(scn.vehicles)]
    for t in threads:
        t.start()
    bus = MemoryBus(hub)
    try:
        code, report = run_plant(
            scn,
            bus,
            steps,
            PlantTiming(False, 1.0, scn.network.lockstep_timeout, scn.network.startup_timeout),
            out,
            gate,
        )
    finally:
        bus.close()
    for t in threads:
        t.join(timeout=30)
    for finish, b in zip(finishers, observer_buses, strict=True):
        finish()
        b.close()
    failed = {k: v for k, v in status.items() if v} | ({"plant": code} if code else {})
    if failed:
        raise RuntimeError(f"in-process run failed: {failed}")
    return report
