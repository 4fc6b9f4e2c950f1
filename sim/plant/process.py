"""The plant process shell: publishes states, collects commands, advances the physics.

Lockstep: step k starts when every agent's cmd(k) is in (or a long timeout), so the
run is deterministic and reproduces the in-process run. Real time: steps start on a
wall clock scaled by `speed`; a command that misses its deadline is a missed deadline,
counted, and that vehicle flies on along its previous plan.

Faults (docs/design.md): an agent that is gone (its token went, or it was silent for
`network.silent_rounds` steps) is no longer waited for; its vehicle flies the last plan
to its end and then holds (sim.plant.hold), and the plant says so on `status/<i>` every step
until the agent is back. In real time with `out`, every step goes to a journal
(sim.plant.journal) from which a restarted plant resumes; without one, to a temporary
file. Either is the plant's record: it keeps no step in memory, and writes its outputs
and its report from the record once the run is over (sim.watch.stream).
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import AbstractContextManager, ExitStack, nullcontext
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from agents.core import Plan
from agents.mission import changes_speed, live
from agents.process import msg_to_plan
from agents.roster import Change, Roster, release_the_dead
from agents.vehicles import controller_vehicle
from net import keys
from net.barrier import NeighbourBarrier
from net.bus import Bus
from net.codec import Decoder, encode, receive
from net.drops import DropCounter
from net.health import Health
from net.hello import Hello, announce, check
from net.membership import Membership
from net.messages import CmdMsg, MetricsMsg, StateMsg, StatusMsg
from net.mission import MissionMsg, MissionQueue
from net.node import Node
from sim.fleet.roles import commanders
from sim.fleet.runner import StepRecord
from sim.plant import journal
from sim.plant.core import PlantCore
from sim.plant.hold import exhausted, safe_plan
from sim.scenario import Scenario
from sim.watch.output import write_outputs
from sim.watch.stream import Recorded

log = logging.getLogger("flotilla.plant")


class StoppedError(Exception):
    """The plant was told to stop (a signal) before its last step; the message says how."""


@dataclass(frozen=True)
class PlantTiming:
    realtime: bool
    speed: float  # simulated seconds per wall-clock second, real time only
    cmd_timeout: float  # s of wall clock to wait for the commands of a step
    startup_timeout: float
    resume: bool = False  # go on from the journal in `out` (real time)
    silent_rounds: int = 20  # missed deadlines in a row after which an agent is gone


def plant_timing(
    scn: Scenario, realtime: bool, speed: float = 1.0, resume: bool = False
) -> PlantTiming:
    """How the plant waits: a long lockstep timeout, or a fraction of the scaled step
    (as sim.fleet.netcfg.agent_timing for the agents)."""
    net = scn.network
    return PlantTiming(
        realtime=realtime,
        speed=speed if realtime else 1.0,
        cmd_timeout=net.realtime_fraction * scn.horizon.dt / speed
        if realtime
        else net.lockstep_timeout,
        startup_timeout=net.startup_timeout,
        resume=resume,
        silent_rounds=net.silent_rounds,
    )


@dataclass
class PlantReport:
    """What the plant measured, for `bench rounds` and the real-time report: filled from
    the plant's record once the run is over (`of`), every step of the run's record (a
    resumed plant's too)."""

    step_ms: list[float] = field(default_factory=list)  # wall time of every step
    cpu_ms: list[float] = field(default_factory=list)  # the plant process's CPU time in it
    wait_ms: list[float] = field(default_factory=list)  # waiting for the commands
    integrate_ms: list[float] = field(default_factory=list)
    missed: list[list[int]] = field(default_factory=list)  # vehicles late, per step
    metrics: dict[tuple[int, int], MetricsMsg] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    summary: dict | None = None

    def of(self, recorded: Recorded) -> None:
        """The step times and the agents' metrics of a record: each step's `plant`
        field (`PlantNode._steps`)."""
        times = [e["plant"] for e in recorded.extra if e.get("plant")]
        self.step_ms = [t["step_ms"] for t in times if t["step_ms"] is not None]
        self.cpu_ms = [t["cpu_ms"] for t in times if t["cpu_ms"] is not None]
        self.wait_ms = [t["wait_ms"] for t in times]
        self.integrate_ms = [t["integrate_ms"] for t in times]
        self.missed = [list(t["missed"]) for t in times]
        self.metrics = recorded.metrics


def hold_plan(plant: PlantCore, X: np.ndarray, i: int, t: float) -> Plan:
    """Before any command: hold the controlled point where it is (a constant spline)."""
    q = plant.controlled_point(X[i : i + 1])[0]
    Y, frame = controller_vehicle(plant.scn.run.vehicle).still(plant.basis, X[i], q)
    return Plan(-1, t, Y, np.zeros(plant.basis.n), frame, True)


@dataclass(frozen=True)
class PlantPorts:
    """The plant's inputs and outputs on the bus. Besides these, the fleet's tokens
    (`alive/**`) feed its membership and release the command barrier from a dead
    agent, and its health report goes out once a second on `health/plant/0`."""

    cmd_in: str  # in: cmd_i(k) of every agent, step k − 1's metrics on it
    metrics_in: str  # in: an agent's last metrics, which no command carries
    spline: list[str]  # in, when resuming: agent i's last plan, asked for
    state: list[str]  # out: x_i(t_k) to agent i; the state of step `steps` ends the run
    status: list[str]  # out: vehicle i holds (its agent is gone), or no longer
    alive: str  # out: the token, declared once every input is in place

    @classmethod
    def of(cls, fleet: str, N: int) -> PlantPorts:
        return cls(
            cmd_in=f"{keys.prefix(fleet)}/{keys.Kind.CMD}/*",
            metrics_in=f"{keys.prefix(fleet)}/{keys.Kind.METRICS}/*",
            spline=[keys.spline(fleet, i) for i in range(N)],
            state=[keys.state(fleet, i) for i in range(N)],
            status=[keys.status(fleet, i) for i in range(N)],
            alive=keys.alive(fleet, "plant", 0),
        )


class PlantNode(Node):
    """The plant on the bus. Entering opens its `PlantPorts` (and its reporter's
    thread), leaving closes them and the journal, however the run ended; `run` goes
    from the first step (or the journal's next) to the last."""

    def __init__(
        self,
        scn: Scenario,
        bus: Bus,
        steps: int,
        timing: PlantTiming,
        out: Path | None,
        gate: AbstractContextManager | None = None,
        hello: Hello | None = None,
    ) -> None:
        """`gate` is held while the plant integrates (see agents.process.AgentNode);
        `hello` as there (net.hello)."""
        self.hello = hello
        self.scn, self.bus, self.steps, self.timing, self.out = scn, bus, steps, timing, out
        self.gate = gate or nullcontext()
        self.plant = PlantCore(scn)
        self.fleet, self.N = scn.run.fleet, scn.vehicles
        self.ports = PlantPorts.of(self.fleet, self.N)
        self.sources = commanders(scn)
        self.X = self.plant.initial_states()
        self.decoder = Decoder(self.plant.vehicle.n_q, self.plant.basis.n, self.X.shape[1])
        self.drops = DropCounter(logging.getLogger("flotilla.plant"))
        self.cmds: NeighbourBarrier[CmdMsg] = NeighbourBarrier(
            list(range(self.N)), timing.cmd_timeout, self.drops
        )
        self.report = PlantReport()
        self._lock = threading.Lock()  # the metrics heard, written from the bus's thread
        # The agents' metrics heard since the last step went into the record, and each
        # agent's newest step of them.
        self._heard: list[MetricsMsg] = []
        self._newest: dict[int, int] = {}
        self.step = 0  # the step under way, against which commands are stale
        self._header = journal.header(scn, steps)
        self._journal = out / journal.NAME if out is not None and timing.realtime else None
        self._resumed, self._resume_at = (
            journal.read(self._journal, self._header)
            if self._journal and timing.resume
            else (None, None)
        )
        # Live mission changes (net.mission) as they arrived, applied at a step's start:
        # the summary then measures every vehicle against the slot it flew.
        self.missions = MissionQueue(self.drops)
        self._speed_is_parameter = changes_speed(scn.controller)
        self._stack = ExitStack()

    # -- the ports ---------------------------------------------------------------------

    def _open(self, stack: ExitStack) -> None:
        bus, p = self.bus, self.ports
        if self.hello is not None:
            stack.callback(announce(bus, self.hello).undeclare)
            check(bus, self.hello)  # a second plant of a running fleet stops here
        self.health = Health(bus, self.fleet, "plant", 0, drops=self.drops)
        stack.callback(self.health.close)
        stack.callback(bus.subscribe(p.cmd_in, self._on_cmd).undeclare)
        stack.callback(bus.subscribe(p.metrics_in, self._on_metrics).undeclare)
        stack.callback(bus.subscribe(keys.mission(self.fleet), self.missions.offer).undeclare)
        self.members = Membership(bus, keys.prefix(self.fleet), self.drops)
        stack.callback(self.members.close)
        stack.callback(release_the_dead(bus, self.fleet, self.cmds, self.sources).undeclare)
        stack.callback(bus.declare_alive(p.alive).undeclare)

    def _keep(self, metrics: MetricsMsg) -> None:
        with self._lock:
            self._heard.append(metrics)
            newest = self._newest.get(metrics.sender, -1)
            self._newest[metrics.sender] = max(newest, metrics.step)

    def _take_heard(self) -> list[MetricsMsg]:
        with self._lock:
            heard, self._heard = self._heard, []
        return heard

    def _on_cmd(self, key: str, payload: bytes) -> None:
        # Stale commands are still read for the metrics that ride on them.
        if msg := receive(self.decoder, self.drops, key, payload, 0):
            if msg.metrics is not None:
                self._keep(msg.metrics)
            if msg.step >= self.step:
                self.cmds.offer(msg.sender, msg.step, 0, msg)
            else:
                self.drops.count(
                    "stale", f"{key}: the command for step {msg.step} came in step {self.step}"
                )

    def _on_metrics(self, key: str, payload: bytes) -> None:
        if msg := receive(self.decoder, self.drops, key, payload, 0):
            self._keep(msg)

    def _apply_missions(self, k: int) -> None:
        """The changes heard before step k begins, as the agents apply them (agents.mission)."""

        def install(m: MissionMsg) -> None:
            missions = live(self.scn.controller, m, k - 1, self._speed_is_parameter)
            self.scn = replace(self.scn, mission=missions)

        self.missions.apply(install, "plant", log)

    # -- the run -----------------------------------------------------------------------

    def run(self) -> tuple[int, PlantReport]:
        """The exit status (0, or 3 when the agents never came) and what was measured."""
        timing, N, resumed = self.timing, self.N, self._resumed
        agents = set(self.sources.values())
        # A plant that resumes a running fleet goes on with whoever is there.
        wait = min(timing.startup_timeout, 2.0) if resumed else timing.startup_timeout
        met = partial(check, self.bus, self.hello) if self.hello is not None else None
        up = self.members.wait_for(agents, wait, partial(log.info, "plant: %s"), met=met)
        if not up and not resumed:
            missing = ", ".join(sorted(agents - self.members.alive()))
            log.error("plant: gave up waiting for %s", missing)
            return 3, self.report
        if self.hello is not None:
            check(self.bus, self.hello)
        log.info(
            "plant: %s up, %d steps, %s",
            f"{N} agents" if len(agents) == N else ", ".join(sorted(agents)),
            self.steps,
            f"real time x{timing.speed:g}" if timing.realtime else "lockstep",
        )
        plans: list[Plan] = [hold_plan(self.plant, self.X, i, 0.0) for i in range(N)]
        k0 = 0
        if resumed is not None:
            k0, self.X, plans = resumed.step, resumed.X, resumed.plans
            log.info("plant: resuming at step %d from %s", k0, self._journal)
            self._commands_of(k0, plans)
        elif timing.resume:
            log.warning("plant: nothing to resume from; starting the run afresh")
        # The journal, or for a plant that keeps none a temporary file: the steps are on
        # disk, not in memory, however long the run (sim.watch.stream).
        recorder = journal.Journal(
            self._journal, self._header, self._resume_at if resumed else None
        )
        self._stack.callback(recorder.close)
        roster = Roster(self.members, "agent", list(range(N)), timing.silent_rounds, self.sources)
        try:
            self._steps(k0, plans, recorder, roster)
        except StoppedError as e:
            # The steps done are the run: its outputs say so, as those of a whole run do.
            recorded = recorder.read(keep=("plant",))
            done = len(recorded.steps) if recorded else 0
            reason = f"{e} after {done} of the {self.steps} planned steps"
            log.warning("plant: %s; writing the outputs of the steps done", reason)
            if recorded:
                self.report.of(recorded)
                self.report.summary = write_outputs(
                    self.scn, recorded.arrays, self.out, incomplete=reason
                )
            return STOPPED, self.report
        dt, steps = self.scn.horizon.dt, self.steps
        for i in range(N):  # the final state tells the agents the run is over
            self.bus.publish(self.ports.state[i], encode(StateMsg(steps, steps * dt, i, self.X[i])))
        self._collect_metrics(steps - 1, roster.active, timeout=5.0)
        # The last step's metrics came after its record: one record a step, as ever.
        recorded = recorder.read(keep=("plant",), heard=self._take_heard())
        self.report.dropped = self.drops.snapshot()
        if recorded is not None:  # none only for a resumed run that was over already
            self.report.of(recorded)
            self.report.summary = write_outputs(self.scn, recorded.arrays, self.out)
        missed = sum(len(m) for m in self.report.missed)
        if missed:
            log.warning("plant: %d missed command deadlines", missed)
        return 0, self.report

    def _steps(self, k0: int, plans: list[Plan], recorder: journal.Journal, roster: Roster) -> None:
        """Steps k0 to the last: publish the states, wait for the commands, integrate,
        and record each step (with its times and the metrics heard meanwhile)."""
        bus, p, timing, N = self.bus, self.ports, self.timing, self.N
        dt, horizon = self.scn.horizon.dt, self.scn.horizon.T
        period = dt / timing.speed
        t_start = last_start = time.perf_counter()
        last_cpu = time.process_time()
        for k in range(k0, self.steps):
            t = k * dt
            if timing.realtime:
                # Steps start on the clock, not when the previous one finished.
                delay = t_start + (k - k0) * period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            t_step, cpu = time.perf_counter(), time.process_time()
            self.step = k
            self._apply_missions(k)
            change = roster.update(self.cmds.heard() if roster.inactive else ())
            if change is not None or k == k0:
                self._announce(k, change, roster)
            for i in roster.inactive:  # only while a vehicle holds: none in a healthy run
                bus.publish(p.status[i], encode(StatusMsg(k, i, True)))
            X_nav = self.plant.measure(self.X, t)
            for i in range(N):
                bus.publish(p.state[i], encode(StateMsg(k, t, i, X_nav[i])))
            # Step 0's commands come after Algorithm 1's K_init initial rounds, which are
            # not on the clock: in real time they are waited for as the agents were, and
            # the clock starts once they are in.
            initialising = timing.realtime and k == 0
            got = self.cmds.wait(k, 0, timing.startup_timeout if initialising else None)
            t_got = time.perf_counter()
            if initialising:
                t_start = t_got
            roster.record(got)
            late = [i for i in sorted(roster.active) if i not in got]
            for i, msg in got.items():
                plans[i] = msg_to_plan(msg)
            for i in range(N):
                if exhausted(plans[i], t, dt, horizon):
                    plans[i] = safe_plan(self.plant, X_nav, i, t, plans[i])
            with self.gate:
                self.X, samples = self.plant.advance(self.X, t, plans, X_nav)
            t_done = time.perf_counter()
            records = [
                StepRecord(0.0, i in late or plans[i].fallback, 0, i in roster.inactive, i in late)
                for i in range(N)
            ]
            times = {
                "wait_ms": (t_got - t_step) * 1e3,
                "integrate_ms": (t_done - t_got) * 1e3,
                "missed": late,
                # Of the step before this one, whose time closes here.
                "step_ms": (t_step - last_start) * 1e3 if k else None,
                "cpu_ms": (cpu - last_cpu) * 1e3 if k else None,
            }
            recorder.step(k, self.X, plans, samples, records, self._take_heard(), plant=times)
            self.health.missed += len(late)
            if k:
                self.health.step(k - 1, cpu_ms=times["cpu_ms"])
            last_start, last_cpu = t_step, cpu

    def _announce(self, k: int, change: Change | None, roster: Roster) -> None:
        """Wait only for the agents that are there; say which vehicles hold, and which no
        longer do."""
        self.cmds.expect(roster.active)
        for i in sorted(change.gone if change else roster.inactive):
            who = self._who(i)
            log.warning("plant: %s is gone; vehicle %d flies its last plan, then holds", who, i)
        for i in sorted(change.back if change else ()):
            log.info("plant: %s is back; vehicle %d no longer holds", self._who(i), i)
            self.bus.publish(self.ports.status[i], encode(StatusMsg(k, i, False)))

    def _who(self, i: int) -> str:
        """Vehicle i's commander as the logs name it: `agent 3`, `nsb 0`."""
        return self.sources[i].replace("/", " ")

    def _commands_of(self, k: int, plans: list[Plan]) -> None:
        """The agents may have planned step k for the plant that died before it took their
        commands: they do not send them again, so ask for their last plans."""
        for i in range(self.N):
            for key, payload in self.bus.get(self.ports.spline[i], timeout=1.0):
                msg = receive(self.decoder, self.drops, key, payload, k)
                if isinstance(msg, CmdMsg) and msg.step == k:
                    plans[i] = msg_to_plan(msg)

    def _collect_metrics(self, last: int, agents: set[int], timeout: float) -> None:
        """Metrics of the last step may still be on their way: wait a little for them (of
        the agents still there: one that was gone for a while has gaps)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if all(self._newest.get(i, -1) >= last for i in agents):
                    return
            time.sleep(0.02)


# The exit status of a plant stopped before its last step (128 + SIGTERM, as a shell says).
STOPPED = 143


def run_plant(
    scn: Scenario,
    bus: Bus,
    steps: int,
    timing: PlantTiming,
    out: Path | None,
    gate: AbstractContextManager | None = None,
    hello: Hello | None = None,
) -> tuple[int, PlantReport]:
    """Run `PlantNode` for `steps` steps; returns the exit status and its report."""
    with PlantNode(scn, bus, steps, timing, out, gate, hello) as node:
        return node.run()
