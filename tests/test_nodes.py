"""Leaving a node closes everything it opened, however its run ended: its bus stays open,
and nothing of the node is left on it or running."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from agents.node_options import AgentTiming, NodeOptions
from agents.process import AgentNode
from net import keys
from net.bus import AliveCallback, Callback, MemoryBus, MemoryHub, QueryHandler
from net.codec import encode
from net.messages import StateMsg
from sim.plant.process import PlantNode, PlantTiming
from sim.scenario import load
from sim.watch.record import RecordNode


class Counting:
    """A bus that counts what is declared on it and not yet undeclared."""

    def __init__(self, bus: MemoryBus) -> None:
        self.bus, self.open = bus, 0
        self.where = bus.where

    def _held(self, handle):
        self.open += 1
        undeclare = handle.undeclare

        def release() -> None:
            self.open -= 1
            undeclare()

        return SimpleNamespace(undeclare=release)

    def publish(self, key: str, payload: bytes) -> None:
        self.bus.publish(key, payload)

    def sent(self) -> dict[str, tuple[int, int]]:
        return self.bus.sent()

    def subscribe(self, key_expr: str, callback: Callback):
        return self._held(self.bus.subscribe(key_expr, callback))

    def declare_alive(self, key: str):
        return self._held(self.bus.declare_alive(key))

    def watch_alive(self, key_expr: str, on_change: AliveCallback):
        return self._held(self.bus.watch_alive(key_expr, on_change))

    def declare_queryable(self, key: str, handler: QueryHandler):
        return self._held(self.bus.declare_queryable(key, handler))

    def get(self, key_expr: str, timeout: float) -> list[tuple[str, bytes]]:
        return self.bus.get(key_expr, timeout)

    def close(self) -> None:
        self.bus.close()


def _reporters() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("health-")]


def _agent(bus: Counting) -> AgentNode:
    """Agent 0 of the marine fleet (neighbours 1 and 5) with a core that fails as soon
    as it is asked to start: no problem is built."""
    cfg = load("marine").controller

    def start(*args: object) -> None:
        raise RuntimeError("the core failed")

    core = SimpleNamespace(
        cfg=cfg,
        agent=0,
        neighbours=[1, 5],
        problem=SimpleNamespace(layout=SimpleNamespace(n=13)),
        start=start,
        with_neighbours=lambda mem, active: mem,
    )
    timing = AgentTiming(realtime=False, barrier_timeout=1.0, startup_timeout=0.2)
    return AgentNode(core, NodeOptions(bus, "marine", 10, 0.0, 6, timing))  # type: ignore[arg-type]


def test_an_agent_whose_peers_never_come_leaves_nothing_behind() -> None:
    bus = Counting(MemoryBus(MemoryHub()))
    with _agent(bus) as node:
        assert bus.open > 0 and _reporters() == ["health-agent-0"]
        assert node.run() == 3
    assert bus.open == 0 and _reporters() == []
    bus.close()


def test_an_agent_that_raises_leaves_nothing_behind() -> None:
    hub = MemoryHub()
    bus, peers = Counting(MemoryBus(hub)), MemoryBus(hub)
    gone = threading.Event()
    peers.watch_alive(keys.alive("marine", "agent", 0), lambda key, alive: alive or gone.set())
    with pytest.raises(RuntimeError, match="the core failed"), _agent(bus) as node:
        for role, i in (("plant", 0), ("agent", 1), ("agent", 5)):
            peers.declare_alive(keys.alive("marine", role, i))
        peers.publish(keys.state("marine", 0), encode(StateMsg(0, 0.0, 0, np.zeros(6))))
        node.run()
    assert gone.is_set()  # its token went with it: its neighbours stop waiting for it
    assert bus.open == 0 and _reporters() == []
    bus.close()
    peers.close()


def test_a_plant_whose_agents_never_come_leaves_nothing_behind() -> None:
    bus = Counting(MemoryBus(MemoryHub()))
    timing = PlantTiming(realtime=False, speed=1.0, cmd_timeout=1.0, startup_timeout=0.2)
    with PlantNode(load("marine"), bus, 10, timing, None) as node:  # type: ignore[arg-type]
        assert bus.open > 0 and _reporters() == ["health-plant-0"]
        code, _ = node.run()
        assert code == 3
    assert bus.open == 0 and _reporters() == []
    bus.close()


def test_an_observer_that_hears_no_vehicle_leaves_nothing_behind() -> None:
    bus = Counting(MemoryBus(MemoryHub()))
    with RecordNode(load("marine"), bus, 10) as node:  # type: ignore[arg-type]
        assert bus.open == 4 and _reporters() == ["health-observer-0"]
        assert node.run(threading.Event(), quiet_s=0.2) == "no trace for 0.2 s"
    assert bus.open == 0 and _reporters() == []
    bus.close()
