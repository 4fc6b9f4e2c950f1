"""The agent process shell: moves messages in and out of `AgentCore`, nothing else.

Per step k (DESIGN §1): wait for x_i(t_k) from the plant, solve (25), publish cmd_i(k)
at once, send w_i→j to every neighbour, wait at the neighbour barrier, relax z (29).
The shell does not know whether its bus is in memory or Zenoh.

Faults (docs/design.md): a neighbour that dies or falls silent is dropped from the
barrier and from ADMM at the next step boundary, and taken back when it returns; an
agent that starts while the fleet runs catches up from a neighbour's last plan; in
real time a plant that goes away is waited for.
"""

from __future__ import annotations

import logging
import time
from contextlib import ExitStack
from dataclasses import dataclass
from functools import partial

import numpy as np

from agents.config import ControllerConfig
from agents.core import AgentCore, Memory, Plan, StepOut
from agents.emulation import LinkEmulation, behind, lockstep_arrivals
from agents.faults import Liar
from agents.flat import Frame
from agents.formation import edges, neighbours, offsets
from agents.inbox import Inbox
from agents.node_options import ControllerNode, NodeOptions
from agents.paths import make_path
from agents.plausibility import describe, isolation
from agents.published import PublishedPlans
from agents.roster import Change, Roster, release_the_dead, warn_if_split
from agents.separation import slots
from net import keys
from net.barrier import NeighbourBarrier
from net.bus import Callback
from net.clock import FleetEpoch
from net.codec import WIRE_DTYPES, Decoder, encode, receive
from net.drops import DropCounter
from net.health import Health
from net.hello import announce, check
from net.link import LinkEmulator
from net.membership import Membership
from net.messages import AdmmMsg, CmdMsg, MetricsMsg, StateMsg
from net.mission import MissionMsg, MissionQueue
from net.rejected import Rejected

log = logging.getLogger("flotilla.agent")

# What the barrier holds for a neighbour whose packet named another sender.
FORGED = np.empty(0)


def plan_to_msg(
    plan: Plan, sender: int, degree: int, horizon: float, metrics: MetricsMsg | None = None
) -> CmdMsg:
    return CmdMsg(
        step=plan.step,
        t0=plan.t0,
        sender=sender,
        degree=degree,
        horizon=horizon,
        y=plan.Y.T,
        s=plan.S,
        frame=plan.frame.wire,
        fallback=plan.fallback,
        metrics=metrics,
    )


def msg_to_plan(msg: CmdMsg) -> Plan:
    return Plan(msg.step, msg.t0, msg.y.T.copy(), msg.s, Frame.from_wire(msg.frame), msg.fallback)


def make_core(cfg: ControllerConfig, agent: int) -> AgentCore:
    """Agent `agent`'s core with its problem built. CasADi's expression graphs are not
    thread-safe: build cores one at a time, before any thread runs them."""
    offs = offsets(cfg.formation, cfg.n_q)
    nbrs = neighbours(len(offs), edges(cfg.graph, offs))[agent]
    return AgentCore(cfg, agent, nbrs, offs[agent], make_path(cfg.path.kind, **cfg.path.params))


@dataclass(frozen=True)
class AgentPorts:
    """Agent i's inputs and outputs on the bus. Besides these, the fleet's tokens
    (`alive/**`) feed its membership and release the barrier from a dead neighbour,
    and its health report goes out once a second on `health/agent/<i>` (net.health)."""

    state: str  # in: x_i(t_k), from the plant
    admm_in: str  # in: w_j→i, from every neighbour j
    # in: the token of what sends the state, the plant or (rounds on clocks) vehicle i's
    # process; lockstep ends with it, real time waits
    plant_alive: str
    admm_out: dict[int, str]  # out: w_i→j, to each neighbour j
    cmd: str  # out: cmd_i(k) for the plant and the logger, step k − 1's metrics on it
    cmds: str  # in, with [safety]: every vehicle's cmd_j, for the separation
    metrics: str  # out: the last step's metrics, which no command carries
    spline: str  # out, when asked: the last plan as sent, for a neighbour that rejoins
    alive: str  # out: the token, declared once every input is in place

    @classmethod
    def of(cls, fleet: str, agent: int, nbrs: list[int], vehicle: bool = False) -> AgentPorts:
        return cls(
            state=keys.state(fleet, agent),
            admm_in=keys.admm_inbox(fleet, agent),
            plant_alive=keys.alive(fleet, "vehicle", agent)
            if vehicle
            else keys.alive(fleet, "plant", 0),
            admm_out={j: keys.admm(fleet, agent, j) for j in nbrs},
            cmd=keys.cmd(fleet, agent),
            cmds=f"{keys.prefix(fleet)}/{keys.Kind.CMD}/*",
            metrics=keys.metrics(fleet, agent),
            spline=keys.spline(fleet, agent),
            alive=keys.alive(fleet, "agent", agent),
        )


class AgentNode(ControllerNode):
    """One agent on the bus. Entering opens its `AgentPorts` (and its reporter's
    thread, its emulated links' timer), leaving closes all of them, however the run
    ended; `run` goes from the first state to the plant's last step."""

    def __init__(
        self,
        core: AgentCore,
        options: NodeOptions,
        emulation: LinkEmulation | None = None,
        encoding: str = "f64",
        liar: Liar | None = None,
        starting: dict[int, Plan] | None = None,
    ) -> None:
        """`encoding` is how the ADMM packets' floats travel (network.encoding). A
        `liar` makes it send wrong values (agents.faults). With `[safety]` it plans
        against every vehicle's last command, from `starting` (every vehicle held at its
        initial pose) on (agents.published)."""
        super().__init__(options)
        self.core, self.liar, self.emulation = core, liar, emulation
        fleet, timing = options.fleet, options.timing
        self.wire = WIRE_DTYPES[encoding]
        self.agent, self.nbrs = core.agent, core.neighbours
        self.rounds, self.clock = timing.rounds, timing.clock
        self._name = f"agent {self.agent}"  # as the logs name it
        self._last_done = -1  # the last step done, when the missions heard are installed
        self._epoch: float | None = None  # with rounds on clocks, once agreed
        self._had_state = 0.0  # when the step's state was taken, on this clock
        self.ports = AgentPorts.of(fleet, self.agent, self.nbrs, self.rounds is not None)
        # n: entries of s_i, so of every ADMM packet
        self.decoder = Decoder(core.cfg.n_q, core.problem.layout.n, options.n_x)
        self.drops = DropCounter(logging.getLogger(f"flotilla.agent.{self.agent}"))
        self.barrier: NeighbourBarrier[np.ndarray] = NeighbourBarrier(
            self.nbrs, timing.barrier_timeout, self.drops
        )
        self.inbox = Inbox()
        self.step = 0  # the step under way, against which packets are stale
        self._arrives = (
            lockstep_arrivals(self.agent, emulation) if emulation and not timing.realtime else None
        )
        self._isolated: frozenset[int] = frozenset()  # neighbours isolated for lying
        self._latest: bytes | None = None  # the last command as sent
        self._metrics: MetricsMsg | None = None  # the last step's, until a command carries them
        self.published = PublishedPlans(starting or {}) if slots(core.cfg) else None
        # Live mission changes as they arrived, applied at the next step boundary only,
        # so that no step's rounds see two formations.
        self.missions = MissionQueue(self.drops)
        self._stack = ExitStack()

    # -- the ports ---------------------------------------------------------------------

    def _open(self, stack: ExitStack) -> None:
        bus, p, fleet = self.bus, self.ports, self.fleet
        if self.hello is not None:
            stack.callback(announce(bus, self.hello).undeclare)
            check(bus, self.hello)  # a duplicate of a running fleet's agent stops here
        self.health = Health(bus, fleet, "agent", self.agent, self.nbrs, self.drops)
        stack.callback(self.health.close)
        if self.rounds is not None:
            self.epoch = FleetEpoch(bus, fleet, "agent", self.agent, self.clock, self.drops)
            stack.callback(self.epoch.close)
        on_admm: Callback = self._on_admm
        if self.emulation is not None and self.timing.realtime:
            emulator = LinkEmulator(
                self.emulation.links,
                self.emulation.seed,
                self.timing.time_scale,
                self._on_admm,
                self.drops,
            )
            stack.callback(emulator.close)
            on_admm = behind(emulator, self.agent, self.drops, self._now)
        # Counted before the emulator drops what it still holds, due after the run.
        stack.callback(self._log_drops)
        stack.callback(bus.subscribe(p.state, self._on_state).undeclare)
        stack.callback(bus.subscribe(p.admm_in, on_admm).undeclare)
        if self.published is not None:
            stack.callback(bus.subscribe(p.cmds, self._on_cmd).undeclare)
        stack.callback(bus.subscribe(keys.mission(fleet), self.missions.offer).undeclare)
        self.members = Membership(bus, keys.prefix(fleet), self.drops)
        stack.callback(self.members.close)
        stack.callback(release_the_dead(bus, fleet, self.barrier).undeclare)
        stack.callback(bus.watch_alive(p.plant_alive, self._on_plant).undeclare)
        stack.callback(bus.declare_queryable(p.spline, lambda key: self._latest).undeclare)
        stack.callback(bus.declare_alive(p.alive).undeclare)

    def _now(self) -> float:
        return self.step * self.core.cfg.horizon.dt

    def _on_state(self, key: str, payload: bytes) -> None:
        if msg := receive(self.decoder, self.drops, key, payload, self.step):
            self.inbox.put(msg)

    def _on_admm(self, key: str, payload: bytes) -> None:
        try:
            msg = self.decoder.decode(key, payload, self.step)
        except Rejected as e:
            self.drops.count(e.reason, f"{key}: {e.detail}")
            if isinstance(e.message, AdmmMsg):
                # Whole but under another's name: the key's sender forged it. Its round
                # need not wait for it, and its core counts it against that sender.
                j = keys.parse(key).ids[0]
                self.barrier.offer(j, e.message.step, e.message.round, FORGED)
            return
        if msg:
            if self._arrives is not None and not self._arrives(msg.sender, msg.step, payload):
                # Lost on the emulated link: the round need not wait for it.
                self.drops.count("emulated-loss", f"{key}: lost or later than the round")
                self.barrier.offer(msg.sender, msg.step, msg.round, None)
                return
            lag = self.clock.lag(msg.sent)
            self.health.heard(msg.sender, lag)
            if self.rounds is not None and lag > self.rounds.bound():
                self.drops.count(
                    "clock",
                    f"{key}: step {msg.step} came {lag * 1e3:.1f} ms after it was sent, past "
                    f"the {self.rounds.bound() * 1e3:.1f} ms a step's exchange allows: its "
                    "clock or the link is off",
                )
            self.barrier.offer(msg.sender, msg.step, msg.round, msg.w)

    def _apply_missions(self, last: int) -> None:
        """Install the changes heard since the last boundary; `last`: the last step done."""
        self._last_done = last
        self.missions.apply(self._install, self._name, log)

    def _install(self, m: MissionMsg) -> None:
        self.core.with_mission(m, now=self._last_done)

    def _on_cmd(self, key: str, payload: bytes) -> None:
        # Any step: the plans of step k − 1 are still wanted at step k (agents.published).
        msg = receive(self.decoder, self.drops, key, payload, 0)
        if isinstance(msg, CmdMsg) and self.published is not None and msg.sender != self.agent:
            self.published.put(msg.sender, msg_to_plan(msg))

    def _others(self, k: int) -> dict[int, Plan] | None:
        """The plans step k's separation is drawn against: those of step k − 1, which
        in lockstep it waits for from every live agent (up to the barrier's timeout)."""
        if self.published is None:
            return None
        if k > 0 and not self.timing.realtime:
            alive = self.members.alive()
            live = {
                j
                for j in range(self.core.cfg.formation.vehicles)
                if j != self.agent and keys.member("agent", j) in alive
            }
            for j in sorted(self.published.wait(k - 1, live, self.timing.barrier_timeout)):
                self.drops.count("late-plan", f"agent {j}: no plan of step {k - 1}")
        return self.published.before(k)

    def _on_plant(self, key: str, alive: bool) -> None:
        if key != self.ports.plant_alive:
            return
        if alive:
            self.inbox.plant_back()
            return
        # Lockstep ends with the plant; real time keeps the plan and waits for a
        # restarted plant (sim.plant.process resumes from its journal).
        self.inbox.plant_gone(self.timing.plant_timeout if self.timing.realtime else 0.0)
        if self.timing.realtime:
            source = f"vehicle {self.agent}" if self.rounds else "the plant"
            log.warning("agent %d: %s has gone; waiting for it", self.agent, source)

    def _log_drops(self) -> None:
        if self.drops.total():
            log.info("agent %d: dropped %s", self.agent, self.drops.snapshot())

    # -- the run -----------------------------------------------------------------------

    def run(self) -> int:
        """The exit status: 0, 3 when the plant or a neighbour never came, 4 when the
        plant went away before its last step."""
        agent, timing = self.agent, self.timing
        source = keys.member("vehicle", agent) if self.rounds else keys.member("plant", 0)
        expected = {source, *(keys.member("agent", j) for j in self.nbrs)}
        waiting = partial(log.info, "agent %d: %s", agent)
        met = partial(check, self.bus, self.hello) if self.hello is not None else None
        if not self.members.wait_for(expected, timing.startup_timeout, waiting, met=met):
            missing = sorted(expected - self.members.alive())
            log.error("agent %d: gave up waiting for %s", agent, ", ".join(missing))
            return 3
        if self.hello is not None:
            check(self.bus, self.hello)
        roster = Roster(self.members, "agent", self.nbrs, timing.silent_rounds)
        graph = _Graph(self.members, self.core.cfg, agent)
        log.info("agent %d: ready, neighbours %s", agent, self.nbrs)
        mem: Memory | None = None
        last, status = -1, 0
        cpu = time.process_time()
        while True:
            # The first state may be of any step: an agent can join a running fleet.
            msg = self.inbox.take(last, newest=timing.realtime or last < 0)
            if msg is None:
                if last < self.steps - 1:
                    at = f"step {last + 1} of {self.steps}"
                    log.error("agent %d: the plant went away at %s", agent, at)
                    status = 4
                break
            if msg.step >= self.steps:
                break
            self.step = msg.step
            self._had_state = self.clock.now()
            self._apply_missions(msg.step - 1)
            change = self._boundary(roster, first=last < 0)
            silent = roster.silent()
            graph.check(silent)
            # A silent neighbour whose process is alive must be able to hear us, or two
            # that lost each other would wait for each other for ever. It gets ρ s, the
            # packet of a z at consensus, where it starts again with us (with_neighbours).
            probed = silent - roster.inactive_tokens if silent else silent
            # An isolated neighbour waits for us as any other: it gets ρ s too, which
            # tells it nothing it could use against the fleet.
            probed |= self._isolated
            mem = self._memory(mem, msg, last, change, roster)
            if msg.step > 0:
                self._agree()  # one that joins a fleet under way, before its rounds
            mem, out, spent = self._rounds(mem, msg, last < 0, probed, roster)
            self._agree()  # after step 0's rounds, which are not on the clock
            cpu, since = time.process_time(), cpu
            self._metrics = MetricsMsg(
                msg.step,
                agent,
                spent.solve_ms,
                spent.compute_ms,
                spent.barrier_ms,
                spent.sent,
                out.memory.fallbacks,
                self.drops.total(),
                (cpu - since) * 1e3,
                spent.local_cpu_ms,
                spent.truncated,
            )
            self.health.truncated += spent.truncated
            self.health.fallbacks = out.memory.fallbacks
            self.health.step(msg.step, spent.solve_ms, spent.barrier_ms, self._metrics.cpu_ms)
            last = msg.step
        if self._metrics is not None:  # no command follows the last step's
            self.bus.publish(self.ports.metrics, encode(self._metrics))
        return status

    def _boundary(self, roster: Roster, first: bool) -> Change | None:
        """Who of the neighbours is live, decided at the step boundary only."""
        change = roster.update(self.barrier.heard() if roster.inactive else ())
        if change is not None:
            for j in sorted(change.gone):
                log.warning("agent %d: neighbour %d is gone; going on without it", self.agent, j)
            for j in sorted(change.back):
                log.info("agent %d: neighbour %d is back", self.agent, j)
        # At the first boundary too: a neighbour that died and came back while this
        # agent waited for its peers was released from the barrier by then.
        if change is not None or first:
            self.barrier.expect(roster.active - self._isolated)
        return change

    def _memory(
        self, mem: Memory | None, msg: StateMsg, last: int, change: Change | None, roster: Roster
    ) -> Memory:
        """The memory step k starts from: fresh at step 0, from a neighbour's plan when
        joining later, moved on by the steps missed since the last."""
        core, k = self.core, msg.step
        if mem is None:
            S = None if k == 0 else self._neighbour_spline(roster.active, msg.t)
            if S is None and k > 0:
                log.warning("agent %d: joined at step %d without a neighbour's plan", self.agent, k)
            elif S is not None:
                log.info("agent %d: rejoined at step %d from a neighbour's plan", self.agent, k)
            return core.with_neighbours(core.start(msg.x, self.s_init, S), roster.active)
        if k > last + 1:
            mem = core.skip(mem, k - last - 1)
        if change is not None:
            mem = core.with_neighbours(mem, roster.active)
        return mem

    def _rounds(
        self, mem: Memory, msg: StateMsg, first: bool, probed: set[int], roster: Roster
    ) -> tuple[Memory, StepOut, _Spent]:
        """Step k's ADMM rounds; cmd_i(k) goes out with the last one's plan. K_init
        rounds at t = 0 only: an agent that joins later does one round a step, as its
        neighbours do, so the barrier tags agree."""
        core, k = self.core, msg.step
        spent = _Spent()
        rounds = max(1, core.cfg.admm.K_init) if k == 0 else 1
        others = self._others(k)
        for r in range(rounds):
            with self.gate:
                t0, c0 = time.perf_counter(), time.thread_time()
                out = core.plan(mem, msg.x, msg.t, k, not first and r == 0, others)
                spent.compute_ms += (time.perf_counter() - t0) * 1e3
                spent.local_cpu_ms += (time.thread_time() - c0) * 1e3
            spent.solve_ms += out.solve_ms
            spent.truncated += out.truncated
            if r == rounds - 1:
                self._command(out.plan)
            spent.sent += self._send(k, r, out, probed)
            t0 = time.perf_counter()
            arrived = self.barrier.wait(k, r, self._until(k))
            got = {j: w for j, w in arrived.items() if w is not None and w is not FORGED}
            forged = {j for j, w in arrived.items() if w is FORGED}
            roster.record(got)
            with self.gate:
                t1, c1 = time.perf_counter(), time.thread_time()
                mem = core.absorb(out.memory, got, forged)
                spent.barrier_ms += (t1 - t0) * 1e3
                spent.compute_ms += (time.perf_counter() - t1) * 1e3
                spent.local_cpu_ms += (time.thread_time() - c1) * 1e3
            if mem.rejected:
                self._rejected(mem, got, roster, k)
        return mem, out, spent

    def _agree(self) -> None:
        """With rounds on clocks, the fleet's epoch, once (net.clock.FleetEpoch)."""
        if self.rounds is not None and self._epoch is None:
            self._epoch = self.epoch.agree(self.rounds.lead)
            log.info(
                "agent %d: step 1 at %.3f on this clock",
                self.agent,
                self._epoch + self.rounds.period,
            )

    def _until(self, k: int) -> float | None:
        """How long step k's round may wait: the barrier's own timeout, or with rounds on
        clocks what is left of the step's deadline, or of a fraction of a step after its
        state came if that came late (net.clock.ClockRounds.wait). Step 0's K_init rounds
        (Algorithm 1's initialisation) come before the clock: the fleet agrees on its
        epoch after them, so they wait as the processes wait for each other at the start."""
        if self.rounds is None:
            return None
        if self._epoch is None:
            return self.timing.startup_timeout
        return self.rounds.wait(self.epoch.epoch(), k, self._had_state)

    def _rejected(self, mem: Memory, got: dict[int, np.ndarray], roster: Roster, k: int) -> None:
        """Count the implausible packets; stop waiting for a neighbour that lied too often."""
        cfg = self.core.cfg
        for j, reason in mem.rejected.items():
            if j in got:  # a forged one was counted as it came
                detail = describe(reason, j, got[j], mem.S, cfg.admm.rho, cfg.horizon.s_T)
                self.drops.count("implausible", detail)
        if mem.isolated != self._isolated:
            for j in sorted(mem.isolated - self._isolated):
                log.warning("agent %d: %s", self.agent, isolation(j, mem, k))
            self._isolated = mem.isolated
            self.health.isolated = sorted(mem.isolated)
            self.barrier.expect(roster.active - mem.isolated)

    def _command(self, plan: Plan) -> None:
        core = self.core
        cmd = encode(
            plan_to_msg(
                plan, self.agent, core.problem.command_degree, core.cfg.horizon.T, self._metrics
            )
        )
        # The logger subscribes to the commands as well: one put serves both.
        self.bus.publish(self.ports.cmd, cmd)
        self._metrics = None
        self._latest = cmd
        if self.published is not None:
            self.published.put(self.agent, plan)

    def _send(self, k: int, r: int, out: StepOut, probed: set[int]) -> int:
        """w_i→j to every live neighbour, ρ s to every probed one; the bytes sent."""
        sent, sender, t = 0, self.agent, self._now()
        liar = self.liar
        if liar is not None:
            sender = liar.sender(self.agent, self.core.cfg.formation.vehicles, t)
        for j, w in out.outbox.items():
            if liar is not None:
                w = liar.packet(j, w, t)
            packet = encode(AdmmMsg(k, r, sender, j, w, self.clock.stamp()), self.wire)
            self.bus.publish(self.ports.admm_out[j], packet)
            sent += len(packet)
        for j in probed:
            w = self.core.cfg.admm.rho * out.memory.S
            probe = encode(AdmmMsg(k, r, self.agent, j, w, self.clock.stamp()), self.wire)
            self.bus.publish(self.ports.admm_out[j], probe)
            sent += len(probe)
        return sent

    def _neighbour_spline(self, live: set[int], t: float) -> np.ndarray | None:
        """The s spline of a live neighbour's last plan, moved onto the horizon at t."""
        dt = self.core.cfg.horizon.dt
        for j in sorted(live):
            for key, payload in self.bus.get(keys.spline(self.fleet, j), timeout=2.0):
                if isinstance(msg := receive(self.decoder, self.drops, key, payload, 0), CmdMsg):
                    return self.core.catch_up(msg.s, round((t - msg.t0) / dt))
        return None


@dataclass
class _Spent:
    """What one step's rounds took, for its metrics."""

    solve_ms: float = 0.0
    compute_ms: float = 0.0
    local_cpu_ms: float = 0.0
    barrier_ms: float = 0.0
    sent: int = 0  # bytes of ADMM packets
    truncated: int = 0  # solves that hit max_iter or ran out of line search


def run_agent(
    core: AgentCore,
    options: NodeOptions,
    emulation: LinkEmulation | None = None,
    encoding: str = "f64",
    liar: Liar | None = None,
    starting: dict[int, Plan] | None = None,
) -> int:
    """Run `AgentNode` until the plant's last step; returns the exit status."""
    with AgentNode(core, options, emulation, encoding, liar, starting) as node:
        return node.run()


class _Graph:
    """Warns when the scenario's graph minus the agents known dead falls apart; looks
    only when the membership has changed."""

    def __init__(self, members: Membership, cfg: ControllerConfig, agent: int) -> None:
        offs = offsets(cfg.formation, cfg.n_q)
        self.members, self.agent = members, agent
        self.n, self.edges = len(offs), edges(cfg.graph, offs)
        self._version = -1
        self._seen: set[int] = set()
        self._gone: set[int] = set()

    def check(self, silent: set[int]) -> None:
        if self.members.version == self._version and silent <= self._gone:
            return
        self._version = self.members.version
        alive = self.members.alive()
        up = {i for i in range(self.n) if keys.member("agent", i) in alive}
        self._seen |= up
        gone = (self._seen - up) | silent
        if gone != self._gone:
            self._gone = gone
            warn_if_split(log, f"agent {self.agent}", self.n, self.edges, gone)
