"""The NSB controller's shells on the bus: they move messages in and out of
`agents.nsb.NsbCore`, nothing else.

- `NsbNode`, the central NSB process (`flotilla nsb`): as in the authors' field tests,
  where one station gathered the vehicles' positions and sent each vehicle its
  reference, one process reads every vehicle's state off the plant's `state/<i>` and
  publishes every `cmd/<i>`, which the plant's autopilots fly.
- `NsbAgentNode`, vehicle i's agent in the distributed variant
  (`controller.estimate = "neighbours"`, `flotilla agent --id i`): it reads its own
  state only, tells each graph neighbour its point and its s (`estimate/<i>/<j>`),
  waits at the neighbour barrier for theirs, as the MPC agents wait for their ADMM
  packets, and publishes its own `cmd/<i>`.

Lockstep: step k is computed once every input of step k is in, so the run reproduces the
in-process reference (sim.fleet.nsb.simulate_nsb). Real time: on the newest state, and a
step the plant took without the process is not made up (the virtual target moves on
with the steps computed); a neighbour's estimate that misses the barrier leaves that
neighbour out of the step.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from functools import partial

import numpy as np

from agents.inbox import Inbox
from agents.node_options import ControllerNode, NodeOptions
from agents.nsb import NsbCore, NsbPeer
from agents.process import plan_to_msg
from agents.roster import Roster, release_the_dead
from net import keys
from net.barrier import NeighbourBarrier
from net.codec import Decoder, encode, receive
from net.drops import DropCounter
from net.health import Health
from net.hello import announce, check
from net.membership import Membership
from net.messages import EstimateMsg, MetricsMsg, StateMsg

log = logging.getLogger("flotilla.nsb")

ROLE = "nsb"


@dataclass(frozen=True)
class NsbPorts:
    """The NSB process's inputs and outputs; its health report goes out once a second on
    `health/nsb/0`."""

    state_in: str  # in: x_i(t_k) of every vehicle, from the plant
    plant_alive: str  # in: the plant's token; lockstep ends with it, real time waits
    cmd: dict[int, str]  # out: cmd_i(k) for the plant and the logger, step k − 1's metrics on it
    metrics: dict[int, str]  # out: the last step's metrics, which no command carries
    alive: str  # out: the token, declared once every input is in place

    @classmethod
    def of(cls, fleet: str, N: int) -> NsbPorts:
        return cls(
            state_in=f"{keys.prefix(fleet)}/{keys.Kind.STATE}/*",
            plant_alive=keys.alive(fleet, "plant", 0),
            cmd={i: keys.cmd(fleet, i) for i in range(N)},
            metrics={i: keys.metrics(fleet, i) for i in range(N)},
            alive=keys.alive(fleet, ROLE, 0),
        )


@dataclass(frozen=True)
class NsbAgentPorts:
    """Agent i's inputs and outputs in the distributed variant; its health report goes
    out on `health/agent/<i>`, as an MPC agent's does."""

    state_in: str  # in: x_i(t_k), from the plant
    estimate_in: str  # in: (q_j, s_j) from every neighbour j
    plant_alive: str  # in: the plant's token
    estimate_out: dict[int, str]  # out: (q_i, s_i) to each neighbour j
    cmd: dict[int, str]  # out: cmd_i(k), step k − 1's metrics on it
    metrics: dict[int, str]  # out: the last step's metrics
    alive: str  # out: the token, declared once every input is in place

    @classmethod
    def of(cls, fleet: str, agent: int, nbrs: list[int]) -> NsbAgentPorts:
        return cls(
            state_in=keys.state(fleet, agent),
            estimate_in=keys.estimate_inbox(fleet, agent),
            plant_alive=keys.alive(fleet, "plant", 0),
            estimate_out={j: keys.estimate(fleet, agent, j) for j in nbrs},
            cmd={agent: keys.cmd(fleet, agent)},
            metrics={agent: keys.metrics(fleet, agent)},
            alive=keys.alive(fleet, "agent", agent),
        )


class _Shell(ControllerNode):
    """What both NSB shells do alike: the handshake, the health reporter, the plant's
    token, the inbox of states, the commands with the previous step's metrics."""

    def __init__(
        self,
        core: NsbCore,
        options: NodeOptions,
        ports: NsbPorts | NsbAgentPorts,
        who: tuple[str, int],
        drops: DropCounter,
    ) -> None:
        super().__init__(options)
        self.core, self.ports, self.drops = core, ports, drops
        self.role, self.id = who
        self.name = "nsb" if self.role == ROLE else f"agent {self.id}"  # in the logs
        self.decoder = Decoder(core.offsets.shape[1], core.basis.n, options.n_x)
        self.inboxes = {i: Inbox() for i in ports.cmd}
        self.step = 0  # the step under way, against which packets are stale
        self.status = 0  # the run's exit status, once it is over
        self._metrics: dict[int, MetricsMsg | None] = dict.fromkeys(ports.cmd)
        self._cpu = 0.0  # the process's CPU time at the last step's end (s)

    def _open_shell(self, stack: ExitStack, neighbours: list[int]) -> None:
        """Everything but the node's own inputs and its token, which go last."""
        bus = self.bus
        if self.hello is not None:
            stack.callback(announce(bus, self.hello).undeclare)
            check(bus, self.hello)  # a duplicate of a running fleet's process stops here
        self.health = Health(bus, self.fleet, self.role, self.id, neighbours, self.drops)
        stack.callback(self.health.close)
        stack.callback(self._log_drops)
        stack.callback(bus.subscribe(self.ports.state_in, self._on_state).undeclare)
        self.members = Membership(bus, keys.prefix(self.fleet), self.drops)
        stack.callback(self.members.close)
        stack.callback(bus.watch_alive(self.ports.plant_alive, self._on_plant).undeclare)

    def _on_state(self, key: str, payload: bytes) -> None:
        # The decoder checks the vehicle against the key; not that this node has it.
        if msg := receive(self.decoder, self.drops, key, payload, self.step):
            if isinstance(msg, StateMsg) and msg.vehicle in self.inboxes:
                self.inboxes[msg.vehicle].put(msg)
            else:
                self.drops.count("stranger", f"{key}: not a vehicle of {self.name}")

    def _on_plant(self, key: str, alive: bool) -> None:
        if key != self.ports.plant_alive:
            return
        for box in self.inboxes.values():
            if alive:
                box.plant_back()
            else:
                box.plant_gone(self.timing.plant_timeout if self.timing.realtime else 0.0)
        if not alive and self.timing.realtime:
            log.warning("%s: the plant has gone; waiting for it", self.name)

    def _log_drops(self) -> None:
        if self.drops.total():
            log.info("%s: dropped %s", self.name, self.drops.snapshot())

    def _wait_for(self, expected: set[str]) -> bool:
        """The plant and the node's peers up (and the fleet checked, with a hello)."""
        met = partial(check, self.bus, self.hello) if self.hello is not None else None
        say = partial(log.info, "%s: %s", self.name)
        if not self.members.wait_for(expected, self.timing.startup_timeout, say, met=met):
            missing = ", ".join(sorted(expected - self.members.alive()))
            log.error("%s: gave up waiting for %s", self.name, missing)
            return False
        if self.hello is not None:
            check(self.bus, self.hello)
        return True

    def _states(self) -> Iterator[tuple[StateMsg, list[StateMsg]]]:
        """Each step to compute, by its newest state, and its vehicles' states: those of
        the step after the last (lockstep) or each one's newest (real time), until the
        plant's last step; `status` is 4 if the plant went away before it."""
        last = -1
        self._cpu = time.process_time()
        while True:
            took = [
                box.take(last, self.timing.realtime or last < 0) for box in self.inboxes.values()
            ]
            states = [m for m in took if m is not None]
            if len(states) < len(took):
                if last < self.steps - 1:
                    at = f"step {last + 1} of {self.steps}"
                    log.error("%s: the plant went away at %s", self.name, at)
                    self.status = 4
                return
            # In real time a vehicle's newest state may be a step older than another's.
            newest = max(states, key=lambda m: m.step)
            if newest.step >= self.steps:
                return
            self.step = newest.step
            yield newest, states
            last = newest.step

    def _account(self, k: int, ms: float, barrier_ms: float = 0.0, sent: int = 0) -> None:
        """Step k's metrics, for each vehicle's next command, and its health record: `ms`
        the CPU time of the law's step (the whole fleet's, where one law computes every
        vehicle), `barrier_ms` the wait for the neighbours, `sent` the bytes sent them."""
        cpu, since = time.process_time(), self._cpu
        self._cpu, cpu_ms, dropped = cpu, (cpu - since) * 1e3, self.drops.total()
        for i in self._metrics:
            self._metrics[i] = MetricsMsg(k, i, ms, ms, barrier_ms, sent, 0, dropped, cpu_ms, ms, 0)
        self.health.step(k, ms, barrier_ms, cpu_ms)

    def _command(self, i: int, plan) -> None:
        degree, horizon = self.core.basis.degree, float(self.core.basis.knots[-1])
        msg = plan_to_msg(plan, i, degree, horizon, self._metrics[i])
        self.bus.publish(self.ports.cmd[i], encode(msg))
        self._metrics[i] = None

    def _last_metrics(self) -> None:
        for i, m in self._metrics.items():  # no command follows the last step's
            if m is not None:
                self.bus.publish(self.ports.metrics[i], encode(m))


class NsbNode(_Shell):
    """The central NSB controller on the bus. Entering opens its `NsbPorts` (and its
    reporter's thread), leaving closes them, however the run ended; `run` goes from the
    first states to the plant's last step."""

    ports: NsbPorts

    def __init__(self, core: NsbCore, options: NodeOptions) -> None:
        self.N = len(core.offsets)
        ports = NsbPorts.of(options.fleet, self.N)
        super().__init__(core, options, ports, (ROLE, 0), DropCounter(log))

    def _open(self, stack: ExitStack) -> None:
        self._open_shell(stack, [])
        stack.callback(self.bus.declare_alive(self.ports.alive).undeclare)

    def run(self) -> int:
        """The exit status: 0, 3 when the plant never came, 4 when it went away before
        its last step."""
        if not self._wait_for({keys.member("plant", 0)}):
            return 3
        log.info("nsb: ready, %d vehicles", self.N)
        mem = self.core.start(self.s_init)
        for newest, states in self._states():
            k = newest.step
            X = np.stack([m.x for m in states])
            with self.gate:
                out = self.core.step(mem, X, newest.t, k)
            for i, plan in enumerate(out.plans):
                self._command(i, plan)
            self._account(k, out.compute_ms)
            mem = out.memory
        self._last_metrics()
        return self.status


class NsbAgentNode(_Shell):
    """Vehicle i's agent in the distributed variant. Entering opens its `NsbAgentPorts`
    (and its reporter's thread), leaving closes them; `run` goes from the first state to
    the plant's last step. A neighbour whose token goes, or that misses
    `timing.silent_rounds` steps in a row, is no longer waited for, from the next step
    on, and is taken back once it is heard again."""

    ports: NsbAgentPorts

    def __init__(self, core: NsbCore, agent: int, options: NodeOptions) -> None:
        self.nbrs = core.neighbours[agent]
        ports = NsbAgentPorts.of(options.fleet, agent, self.nbrs)
        drops = DropCounter(logging.getLogger(f"flotilla.agent.{agent}"))
        super().__init__(core, options, ports, ("agent", agent), drops)
        self.barrier: NeighbourBarrier[NsbPeer] = NeighbourBarrier(
            self.nbrs, self.timing.barrier_timeout, self.drops
        )

    def _open(self, stack: ExitStack) -> None:
        self._open_shell(stack, self.nbrs)
        stack.callback(self.bus.subscribe(self.ports.estimate_in, self._on_estimate).undeclare)
        stack.callback(release_the_dead(self.bus, self.fleet, self.barrier).undeclare)
        stack.callback(self.bus.declare_alive(self.ports.alive).undeclare)

    def _on_estimate(self, key: str, payload: bytes) -> None:
        if isinstance(
            msg := receive(self.decoder, self.drops, key, payload, self.step), EstimateMsg
        ):
            self.health.heard(msg.sender)
            self.barrier.offer(msg.sender, msg.step, 0, NsbPeer(msg.q, msg.s))

    def run(self) -> int:
        """The exit status: 0, 3 when the plant or a neighbour never came, 4 when the
        plant went away before its last step."""
        agent, core = self.id, self.core
        peers = {keys.member("agent", j) for j in self.nbrs}
        if not self._wait_for({keys.member("plant", 0), *peers}):
            return 3
        roster = Roster(self.members, "agent", self.nbrs, self.timing.silent_rounds)
        log.info("agent %d: ready (NSB), neighbours %s", agent, self.nbrs)
        s: float | None = None
        for msg, _ in self._states():
            k = msg.step
            self._boundary(roster, first=s is None)
            if s is None:
                # One that joins a running fleet starts where the virtual target would
                # be at U_d; its neighbours' s pull it in from there.
                s = self.s_init + core.U_d * msg.t
            own = NsbPeer(core.point(msg.x), s)
            sent = 0
            for j, key in self.ports.estimate_out.items():
                packet = encode(EstimateMsg(k, agent, j, own.q, own.s))
                self.bus.publish(key, packet)
                sent += len(packet)
            t0 = time.perf_counter()
            heard = self.barrier.wait(k, 0)
            barrier_ms = (time.perf_counter() - t0) * 1e3
            roster.record(heard)
            with self.gate:
                out = core.local_step(agent, own, msg.x, heard, msg.t, k)
            self._command(agent, out.plan)
            self._account(k, out.compute_ms, barrier_ms, sent)
            s = out.s
        self._last_metrics()
        return self.status

    def _boundary(self, roster: Roster, first: bool) -> None:
        """Who of the neighbours is waited for, decided at the step boundary only."""
        change = roster.update(self.barrier.heard() if roster.inactive else ())
        if change is not None:
            for j in sorted(change.gone):
                log.warning("agent %d: neighbour %d is gone; going on without it", self.id, j)
            for j in sorted(change.back):
                log.info("agent %d: neighbour %d is back", self.id, j)
        if change is not None or first:
            self.barrier.expect(roster.active)


def run_nsb(core: NsbCore, options: NodeOptions) -> int:
    """Run `NsbNode` until the plant's last step; returns the exit status."""
    with NsbNode(core, options) as node:
        return node.run()


def run_nsb_agent(core: NsbCore, agent: int, options: NodeOptions) -> int:
    """Run vehicle `agent`'s `NsbAgentNode` until the plant's last step."""
    with NsbAgentNode(core, agent, options) as node:
        return node.run()
