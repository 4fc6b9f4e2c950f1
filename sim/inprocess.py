"""The process shells of a whole fleet in one process, over the in-memory bus.

Same shells, same messages, same codec as the networked run, on threads instead of
processes: the agent and plant shells cannot tell the difference.
"""

from __future__ import annotations

import threading
from pathlib import Path

from agents.process import AgentTiming, make_core, run_agent
from net.bus import MemoryBus, MemoryHub
from sim.plant_process import PlantReport, PlantTiming, run_plant
from sim.scenario import Scenario


def run_shells(scn: Scenario, steps: int, out: Path | None = None) -> PlantReport:
    """A lockstep run of every shell on its own thread; returns the plant's report."""
    hub = MemoryHub()
    net = scn.network
    n_x = 6 if scn.run.vehicle == "marine" else 3
    timing = AgentTiming(False, net.lockstep_timeout, net.startup_timeout)
    status: dict[str, int] = {}
    cores = [make_core(scn.controller, i) for i in range(scn.vehicles)]
    gate = threading.Lock()

    def agent(i: int) -> None:
        bus = MemoryBus(hub)
        try:
            status[f"agent {i}"] = run_agent(
                cores[i], bus, scn.run.fleet, steps, scn.run.s_init, n_x, timing, gate
            )
        finally:
            bus.close()

    threads = [threading.Thread(target=agent, args=(i,), daemon=True) for i in range(scn.vehicles)]
    for t in threads:
        t.start()
    bus = MemoryBus(hub)
    try:
        code, report = run_plant(
            scn,
            bus,
            steps,
            PlantTiming(False, 1.0, net.lockstep_timeout, net.startup_timeout),
            out,
            gate,
        )
    finally:
        bus.close()
    for t in threads:
        t.join(timeout=30)
    failed = {k: v for k, v in status.items() if v} | ({"plant": code} if code else {})
    if failed:
        raise RuntimeError(f"in-process run failed: {failed}")
    return report
