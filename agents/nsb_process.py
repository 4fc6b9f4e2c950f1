"""The central NSB process's shell (`flotilla nsb`): moves messages in and out of
`agents.nsb.NsbCore`, nothing else.

As in the authors' field tests, where one station gathered the vehicles' positions and
sent each vehicle its reference, one process reads every vehicle's state off the
plant's `state/<i>` and publishes every `cmd/<i>`, which the plant's autopilots fly.
Lockstep: step k is computed once every state of step k is in, so the run reproduces
the in-process reference (sim.fleet.nsb.simulate_nsb). Real time: on each vehicle's
newest state, and a step the plant took without this process is not made up (the
virtual target moves on with the steps computed).
"""

from __future__ import annotations

import logging
import time
from contextlib import ExitStack
from dataclasses import dataclass
from functools import partial

import numpy as np

from agents.inbox import Inbox
from agents.node_options import ControllerNode, NodeOptions
from agents.nsb import NsbCore, NsbStep
from agents.process import plan_to_msg
from net import keys
from net.codec import Decoder, encode, receive
from net.drops import DropCounter
from net.health import Health
from net.hello import announce, check
from net.membership import Membership
from net.messages import MetricsMsg

log = logging.getLogger("flotilla.nsb")

ROLE = "nsb"


@dataclass(frozen=True)
class NsbPorts:
    """The NSB process's inputs and outputs; its health report goes out once a second on
    `health/nsb/0`."""

    state_in: str  # in: x_i(t_k) of every vehicle, from the plant
    plant_alive: str  # in: the plant's token; lockstep ends with it, real time waits
    cmd: list[str]  # out: cmd_i(k) for the plant and the logger, step k − 1's metrics on it
    metrics: list[str]  # out: the last step's metrics, which no command carries
    alive: str  # out: the token, declared once every input is in place

    @classmethod
    def of(cls, fleet: str, N: int) -> NsbPorts:
        return cls(
            state_in=f"{keys.prefix(fleet)}/{keys.Kind.STATE}/*",
            plant_alive=keys.alive(fleet, "plant", 0),
            cmd=[keys.cmd(fleet, i) for i in range(N)],
            metrics=[keys.metrics(fleet, i) for i in range(N)],
            alive=keys.alive(fleet, ROLE, 0),
        )


class NsbNode(ControllerNode):
    """The NSB controller on the bus. Entering opens its `NsbPorts` (and its reporter's
    thread), leaving closes them, however the run ended; `run` goes from the first
    states to the plant's last step."""

    def __init__(self, core: NsbCore, options: NodeOptions) -> None:
        super().__init__(options)
        self.core = core
        self.N = len(core.offsets)
        self.ports = NsbPorts.of(self.fleet, self.N)
        self.decoder = Decoder(core.offsets.shape[1], core.basis.n, options.n_x)
        self.drops = DropCounter(log)
        self.inboxes = [Inbox() for _ in range(self.N)]
        self.step = 0  # the step under way, against which states are stale
        self._metrics: list[MetricsMsg | None] = [None] * self.N

    def _open(self, stack: ExitStack) -> None:
        bus, p = self.bus, self.ports
        if self.hello is not None:
            stack.callback(announce(bus, self.hello).undeclare)
            check(bus, self.hello)  # a second NSB process of a running fleet stops here
        self.health = Health(bus, self.fleet, ROLE, 0, drops=self.drops)
        stack.callback(self.health.close)
        stack.callback(self._log_drops)
        stack.callback(bus.subscribe(p.state_in, self._on_state).undeclare)
        self.members = Membership(bus, keys.prefix(self.fleet), self.drops)
        stack.callback(self.members.close)
        stack.callback(bus.watch_alive(p.plant_alive, self._on_plant).undeclare)
        stack.callback(bus.declare_alive(p.alive).undeclare)

    def _on_state(self, key: str, payload: bytes) -> None:
        # The decoder checks the vehicle against the key; not that the fleet has it.
        if msg := receive(self.decoder, self.drops, key, payload, self.step):
            if msg.vehicle < self.N:
                self.inboxes[msg.vehicle].put(msg)
            else:
                self.drops.count("stranger", f"{key}: vehicle {msg.vehicle} of {self.N}")

    def _on_plant(self, key: str, alive: bool) -> None:
        if key != self.ports.plant_alive:
            return
        for box in self.inboxes:
            if alive:
                box.plant_back()
            else:
                box.plant_gone(self.timing.plant_timeout if self.timing.realtime else 0.0)
        if not alive and self.timing.realtime:
            log.warning("nsb: the plant has gone; waiting for it")

    def _log_drops(self) -> None:
        if self.drops.total():
            log.info("nsb: dropped %s", self.drops.snapshot())

    def run(self) -> int:
        """The exit status: 0, 3 when the plant never came, 4 when it went away before
        its last step."""
        timing = self.timing
        met = partial(check, self.bus, self.hello) if self.hello is not None else None
        plant = {keys.member("plant", 0)}
        say = partial(log.info, "nsb: %s")
        if not self.members.wait_for(plant, timing.startup_timeout, say, met=met):
            log.error("nsb: gave up waiting for plant/0")
            return 3
        if self.hello is not None:
            check(self.bus, self.hello)
        log.info("nsb: ready, %d vehicles", self.N)
        mem = self.core.start(self.s_init)
        last, status = -1, 0
        cpu = time.process_time()
        while True:
            took = [box.take(last, timing.realtime or last < 0) for box in self.inboxes]
            states = [m for m in took if m is not None]
            if len(states) < self.N:
                if last < self.steps - 1:
                    log.error("nsb: the plant went away at step %d of %d", last + 1, self.steps)
                    status = 4
                break
            # In real time a vehicle's newest state may be a step older than another's.
            newest = max(states, key=lambda m: m.step)
            k = newest.step
            if k >= self.steps:
                break
            self.step = k
            X = np.stack([m.x for m in states])
            with self.gate:
                out = self.core.step(mem, X, newest.t, k)
            self._command(out)
            cpu, since = time.process_time(), cpu
            self._metrics = [self._metric(k, i, out, (cpu - since) * 1e3) for i in range(self.N)]
            self.health.step(k, out.compute_ms, 0.0, (cpu - since) * 1e3)
            mem, last = out.memory, k
        for i, m in enumerate(self._metrics):  # no command follows the last step's
            if m is not None:
                self.bus.publish(self.ports.metrics[i], encode(m))
        return status

    def _metric(self, k: int, i: int, out: NsbStep, cpu_ms: float) -> MetricsMsg:
        """Vehicle i's metrics of step k: the whole step's compute, which is every
        vehicle's (one law computes them all)."""
        return MetricsMsg(
            # The step's CPU time, the central one's for every vehicle (agents.nsb).
            k,
            i,
            out.compute_ms,
            out.compute_ms,
            0.0,
            0,
            0,
            self.drops.total(),
            cpu_ms,
            out.compute_ms,
            0,
        )

    def _command(self, out: NsbStep) -> None:
        degree, horizon = self.core.basis.degree, float(self.core.basis.knots[-1])
        for i, plan in enumerate(out.plans):
            msg = plan_to_msg(plan, i, degree, horizon, self._metrics[i])
            self.bus.publish(self.ports.cmd[i], encode(msg))
        self._metrics = [None] * self.N


def run_nsb(core: NsbCore, options: NodeOptions) -> int:
    """Run `NsbNode` until the plant's last step; returns the exit status."""
    with NsbNode(core, options) as node:
        return node.run()
