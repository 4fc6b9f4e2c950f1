"""The vehicle process shell (`flotilla vehicle --id I`): one vehicle, on its own clock.

Rounds on clocks (net.clock): step k begins at epoch + k·ΔT/speed on this process's
clock. It reads the vehicle's state and publishes it to agent i, waits for cmd_i(k) up
to the step's deadline (the fraction `network.realtime_fraction` of the step), has the
vehicle fly it (or fly on along its last plan when the command is late), and publishes
what was executed for the observer (`trace/<i>`). It hears agent i only: nothing waits
for the fleet.

Every step goes to its own journal (with `out`), from which a restarted process picks
its vehicle up: the steps it missed while it was down are flown as the vehicle would
have flown them without it, its last plan and then its safe manoeuvre, and traced, so
that the observer's record has no gap.
"""

from __future__ import annotations

import logging
import time
from contextlib import ExitStack
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from agents.command import command_basis
from agents.core import Plan
from agents.process import msg_to_plan
from agents.vehicles import controller_vehicle
from net import keys
from net.barrier import NeighbourBarrier
from net.bus import Bus
from net.clock import ClockRounds, FleetEpoch
from net.codec import Decoder, encode, receive
from net.drops import DropCounter
from net.health import Health
from net.hello import Hello, announce, check
from net.membership import Membership
from net.messages import CmdMsg, StateMsg, StatusMsg, TraceMsg
from net.node import Node
from sim.fleet.runner import StepRecord
from sim.onboard.vehicle import Flown, OnboardVehicle, VehicleEndedError
from sim.plant import journal
from sim.plant.hold import exhausted
from sim.scenario import Scenario
from sim.vehicles import plant_vehicle

log = logging.getLogger("flotilla.vehicle")


@dataclass(frozen=True)
class VehiclePorts:
    """Vehicle i's inputs and outputs on the bus; its health report goes out once a
    second on `health/vehicle/<i>`, and it answers and puts the epoch (net.clock)."""

    cmd: str  # in: cmd_i(k), from agent i only
    agent_alive: str  # in: agent i's token; without it the vehicle holds
    state: str  # out: x_i(t_k), to agent i
    trace: str  # out: what it executed in step k, to the observer
    status: str  # out: holding (its agent is gone), or no longer
    alive: str  # out: its token, declared once every input is in place

    @classmethod
    def of(cls, fleet: str, i: int) -> VehiclePorts:
        return cls(
            cmd=keys.cmd(fleet, i),
            agent_alive=keys.alive(fleet, "agent", i),
            state=keys.state(fleet, i),
            trace=keys.trace(fleet, i),
            status=keys.status(fleet, i),
            alive=keys.alive(fleet, "vehicle", i),
        )


def journal_path(out: Path, i: int) -> Path:
    return out / f"vehicle-{i}" / journal.NAME


class VehicleNode(Node):
    """Vehicle i on the bus. Entering opens its `VehiclePorts`, its reporter's thread and
    its epoch; leaving closes them and its journal; `run` goes from the step the fleet is
    at (step 0 for a fleet that starts) to the last."""

    def __init__(
        self,
        scn: Scenario,
        vehicle: OnboardVehicle,
        i: int,
        bus: Bus,
        steps: int,
        rounds: ClockRounds,
        out: Path | None = None,
        resume: bool = False,
        hello: Hello | None = None,
    ) -> None:
        self.scn, self.vehicle, self.i, self.bus, self.steps = scn, vehicle, i, bus, steps
        self.rounds, self.clock, self.hello = rounds, rounds.clock, hello
        self.fleet, self.dt = scn.run.fleet, scn.horizon.dt
        self.ports = VehiclePorts.of(self.fleet, i)
        self.basis = command_basis(scn.horizon, scn.run.vehicle)
        self.decoder = Decoder(plant_vehicle(scn).n_q, self.basis.n, vehicle.n_x)
        self.drops = DropCounter(logging.getLogger(f"flotilla.vehicle.{i}"))
        self.cmds: NeighbourBarrier[CmdMsg] = NeighbourBarrier(
            [i], rounds.fraction * rounds.period, self.drops
        )
        self.step = 0  # the step under way, against which commands are stale
        self.silent = 0  # steps in a row without a command in time
        self.holding = False
        self._last_x = np.zeros(vehicle.n_x)  # the last state reported
        self._header = {**journal.header(scn, steps), "vehicle": i}
        self._journal = journal_path(out, i) if out is not None else None
        self._resume = resume
        self._stack = ExitStack()

    def _open(self, stack: ExitStack) -> None:
        bus, p = self.bus, self.ports
        if self.hello is not None:
            stack.callback(announce(bus, self.hello).undeclare)
            check(bus, self.hello)  # a second process for this vehicle stops here
        self.health = Health(bus, self.fleet, "vehicle", self.i, drops=self.drops)
        stack.callback(self.health.close)
        self.epoch = FleetEpoch(bus, self.fleet, "vehicle", self.i, self.clock, self.drops)
        stack.callback(self.epoch.close)
        stack.callback(bus.subscribe(p.cmd, self._on_cmd).undeclare)
        self.members = Membership(bus, keys.prefix(self.fleet), self.drops)
        stack.callback(self.members.close)
        stack.callback(bus.declare_alive(p.alive).undeclare)

    def _on_cmd(self, key: str, payload: bytes) -> None:
        msg = receive(self.decoder, self.drops, key, payload, self.step)
        if isinstance(msg, CmdMsg):
            self.cmds.offer(msg.sender, msg.step, 0, msg)

    def _still(self, x: np.ndarray, t: float) -> Plan:
        """Before any command: hold the controlled point where it is."""
        q = plant_vehicle(self.scn).controlled_point(x[None])[0]
        Y, frame = controller_vehicle(self.scn.run.vehicle).still(self.basis, x, q)
        return Plan(-1, t, Y, np.zeros(self.basis.n), frame, True)

    # -- the run -----------------------------------------------------------------------

    def run(self) -> int:
        """The exit status: 0, or 3 when its agent never came."""
        i, rounds = self.i, self.rounds
        resumed, at = self._resumed()
        agent = keys.member("agent", i)
        # A vehicle restarted under a running fleet goes on whether its agent is up or not.
        wait = 2.0 if resumed else self.scn.network.startup_timeout
        met = partial(check, self.bus, self.hello) if self.hello is not None else None
        say = partial(log.info, "vehicle %d: %s", i)
        if not self.members.wait_for({agent}, wait, say, met=met) and not resumed:
            log.error("vehicle %d: gave up waiting for %s", i, agent)
            return 3
        record = journal.Journal(self._journal, self._header, at) if self._journal else None
        if record is not None:
            self._stack.callback(record.close)
        k, plan = 0, None
        if resumed is not None:
            k, plan = resumed.step, resumed.plans[0]
            self.vehicle.restore(resumed.X[0])
            log.info("vehicle %d: resuming at step %d from %s", i, k, self._journal)
        # A fleet under way answers with its epoch at once; one that starts has none yet.
        epoch = self.epoch.follow(1.0)
        try:
            if epoch is None and k == 0:
                plan = self._initial_step(record)
                k, epoch = 1, self.epoch.epoch() if plan is not None else None
            if epoch is None:
                log.error("vehicle %d: no agent of the fleet came to an epoch", i)
                return 3
            now = rounds.step_at(epoch, self.clock.now())
            if k < now:
                log.warning(
                    "vehicle %d: the fleet is at step %d; flying %d to %d", i, now, k, now - 1
                )
                plan = self._catch_up(k, min(now, self.steps), plan, record)
                k = now
            log.info("vehicle %d: step %d at %.3f on this clock", i, k, rounds.start(epoch, k))
            self._steps(k, plan, record)
            end = self.steps
        except VehicleEndedError as e:
            end = self.step
            log.warning("vehicle %d: %s; the run ends at step %d", i, e, end)
        # The state of the step after the last tells the agent the run is over.
        self.bus.publish(
            self.ports.state, encode(StateMsg(self.steps, end * self.dt, i, self._last_x))
        )
        return 0

    def _initial_step(self, record: journal.Journal | None) -> Plan | None:
        """Step 0 of a fleet that starts: its state at once, and cmd(0) as soon as the
        agents' K_init initial rounds give it, for as long as processes wait for each
        other at the start; the epoch comes from the agents after those rounds. None
        if it never does."""
        timeout = self.scn.network.startup_timeout
        x = self._last_x = self.vehicle.read_state(0, 0.0)
        self.bus.publish(self.ports.state, encode(StateMsg(0, 0.0, self.i, x)))
        got = self.cmds.wait(0, 0, timeout)
        if self.epoch.follow(timeout) is None:
            return None
        plan = msg_to_plan(got[self.i]) if self.i in got else self._still(x, 0.0)
        self._hold(0, self.i not in got)
        self._record(0, plan, self.vehicle.fly(plan, 0, 0.0), self.i not in got, record)
        return plan

    def _resumed(self) -> tuple[journal.Resumed | None, int | None]:
        if not (self._resume and self._journal):
            return None, None
        head = journal.header_of(self._journal) if self._journal.exists() else None
        if head is None or head.get("vehicle") != self.i:
            log.warning(
                "vehicle %d: no journal of this vehicle to resume from; starting afresh", self.i
            )
            return None, None
        return journal.read(self._journal, self._header)

    def _steps(self, k0: int, plan: Plan | None, record: journal.Journal | None) -> None:
        bus, p, rounds, i, dt = self.bus, self.ports, self.rounds, self.i, self.dt
        epoch_of = self.epoch.epoch
        cpu = time.process_time()
        for k in range(k0, self.steps):
            t = k * dt
            epoch = epoch_of()
            if k > 0:  # state 0 goes out at once: step 0's rounds take longer than a step
                self.clock.sleep_until(rounds.start(epoch, k))
            self.step = k
            x = self._last_x = self.vehicle.read_state(k, t)
            bus.publish(p.state, encode(StateMsg(k, t, i, x)))
            sent = self.clock.now()
            plan = plan or self._still(x, t)
            got = self.cmds.wait(k, 0, rounds.wait(epoch, k, sent))
            late = i not in got
            if not late:
                plan = msg_to_plan(got[i])
            self._hold(k, late)
            if exhausted(plan, t, dt, self.scn.horizon.T):
                plan = self.vehicle.hold(x, t, plan)
            flown = self.vehicle.fly(plan, k, t)
            self._record(k, plan, flown, late, record)
            if late:
                self.health.missed += 1
            cpu, since = time.process_time(), cpu
            self.health.step(k, cpu_ms=(cpu - since) * 1e3)

    def _hold(self, k: int, late: bool) -> None:
        """Whether the vehicle holds: its agent's token has gone, or it was silent for
        `network.silent_rounds` steps in a row (as the plant decides for a fleet)."""
        self.silent = self.silent + 1 if late else 0
        gone = keys.member("agent", self.i) not in self.members.alive()
        holding = gone or self.silent >= self.scn.network.silent_rounds
        if holding != self.holding:
            if holding:
                log.warning(
                    "vehicle %d: agent %d is gone; flying its last plan, then holding",
                    self.i,
                    self.i,
                )
            else:
                log.info("vehicle %d: agent %d is back", self.i, self.i)
            self.holding = holding
            if not holding:
                self.bus.publish(self.ports.status, encode(StatusMsg(k, self.i, False)))
        if holding:
            self.bus.publish(self.ports.status, encode(StatusMsg(k, self.i, True)))

    def _catch_up(
        self, k0: int, k1: int, plan: Plan | None, record: journal.Journal | None
    ) -> Plan:
        """Steps k0 to k1 − 1, missed while the process was down: the last plan, then the
        vehicle's safe manoeuvre, as the vehicle flew them with no process to command it."""
        for k in range(k0, k1):
            t = k * self.dt
            x = self._last_x = self.vehicle.read_state(k, t)
            plan = plan or self._still(x, t)
            if exhausted(plan, t, self.dt, self.scn.horizon.T):
                plan = self.vehicle.hold(x, t, plan)
            self._record(k, plan, self.vehicle.fly(plan, k, t), True, record, holding=True)
        return plan

    def _record(
        self,
        k: int,
        plan: Plan,
        flown: Flown,
        late: bool,
        record: journal.Journal | None,
        holding: bool | None = None,
    ) -> None:
        holding = self.holding if holding is None else holding
        s = flown.samples
        trace = TraceMsg(
            k, self.i, s.t, s.q[:, 0], s.u[:, 0], s.s[:, 0], s.s_dot[:, 0], flown.x,
            late or plan.fallback, late, holding,
        )  # fmt: skip
        self.bus.publish(self.ports.trace, encode(trace))
        if record is not None:
            rec = StepRecord(0.0, late or plan.fallback, 0, holding, late)
            record.step(k, flown.x[None], [plan], s, [rec])


def run_vehicle(
    scn: Scenario,
    vehicle: OnboardVehicle,
    i: int,
    bus: Bus,
    steps: int,
    rounds: ClockRounds,
    out: Path | None = None,
    resume: bool = False,
    hello: Hello | None = None,
) -> int:
    """Run `VehicleNode` to the last step; returns the exit status."""
    with VehicleNode(scn, vehicle, i, bus, steps, rounds, out, resume, hello) as node:
        return node.run()
