"""`flotilla record`: the observer of a fleet without a plant. It gathers every vehicle's
trace (`trace/*`) and the agents' metrics (on their commands and `metrics/*`, as the
plant does) into the plant's RunLog (sim.watch.traces), and at the end writes what the
plant writes: summary.json, timeseries.npz, the figures and, asked, report.json.

It is the one process that hears every vehicle. The run ends when a vehicle traced the
last step, and every vehicle's traces and the agents' metrics are in, or _GRACE_S after
(a vehicle still missing then is gone: its missing steps are held, sim.watch.traces).
When told to stop (`stop`), or when no trace came for `network.startup_timeout` s, it
writes the steps traced so far, the summary marked incomplete with the reason, as a
stopped plant does.
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from agents.command import command_basis
from net import keys
from net.bus import Bus
from net.codec import Decoder, receive
from net.drops import DropCounter
from net.health import Health
from net.messages import CmdMsg, MetricsMsg, TraceMsg
from net.node import Node
from sim.fleet.runner import RunLog
from sim.plant.process import STOPPED, PlantReport
from sim.scenario import Scenario
from sim.vehicles import plant_vehicle
from sim.watch.output import write_plant_report, write_run
from sim.watch.traces import Traces, standing

log = logging.getLogger("flotilla.record")

ROLE = "observer"
# No trace at all came: nothing to write (the plant's status when its agents never come).
NO_FLEET = 3
# How long the run's last packets are waited for once every vehicle traced its last step.
_GRACE_S = 5.0


@dataclass(frozen=True)
class RecordPorts:
    """The observer's inputs and outputs on the bus; its health report goes out once a
    second on `health/observer/0`."""

    trace_in: str  # in: what every vehicle executed, step by step
    cmd_in: str  # in: an agent's metrics of its previous step ride on its command
    metrics_in: str  # in: an agent's last metrics, which no command carries
    alive: str  # out: the token, declared once every input is in place

    @classmethod
    def of(cls, fleet: str) -> RecordPorts:
        p = keys.prefix(fleet)
        return cls(
            trace_in=f"{p}/{keys.Kind.TRACE}/*",
            cmd_in=f"{p}/{keys.Kind.CMD}/*",
            metrics_in=f"{p}/{keys.Kind.METRICS}/*",
            alive=keys.alive(fleet, ROLE, 0),
        )


class RecordNode(Node):
    """The observer on the bus: entering opens its ports, leaving closes them."""

    def __init__(self, scn: Scenario, bus: Bus, steps: int) -> None:
        self.scn, self.bus, self.steps = scn, bus, steps
        self.ports = RecordPorts.of(scn.run.fleet)
        vehicle = plant_vehicle(scn)  # the shapes, and where the vehicles start
        start = standing(vehicle)
        n = command_basis(scn.horizon, scn.run.vehicle).n  # a command's coefficients
        n_u = start.u.shape[-1]
        self.decoder = Decoder(vehicle.n_q, n, vehicle.n_x, scn.substeps, n_u)
        self.drops = DropCounter(log)
        self.traces = Traces(scn, steps, start)
        self._changed = threading.Condition()  # guards `traces`, wakes `run` on news
        self._heard = time.monotonic()  # the last trace's arrival

    def _open(self, stack: ExitStack) -> None:
        bus, p = self.bus, self.ports
        self.health = Health(bus, self.scn.run.fleet, ROLE, 0, drops=self.drops)
        stack.callback(self.health.close)
        stack.callback(bus.subscribe(p.trace_in, self._on_trace).undeclare)
        stack.callback(bus.subscribe(p.cmd_in, self._on_cmd).undeclare)
        stack.callback(bus.subscribe(p.metrics_in, self._on_metrics).undeclare)
        stack.callback(bus.declare_alive(p.alive).undeclare)

    # -- the bus's threads ---------------------------------------------------------------

    def _on_trace(self, key: str, payload: bytes) -> None:
        # Any step, at any time: a vehicle that was down sends the steps it missed.
        msg = receive(self.decoder, self.drops, key, payload, 0)
        if not isinstance(msg, TraceMsg):
            return
        with self._changed:
            refused = self.traces.add(msg)
            self._heard = time.monotonic()
            newest = self.traces.last - 1
            self._changed.notify_all()
        if refused is not None:
            self._refused(key, refused)
        elif newest > self.health.last_step:
            self.health.step(newest)

    def _keep(self, key: str, metrics: MetricsMsg) -> None:
        with self._changed:
            refused = self.traces.keep(metrics)
            self._changed.notify_all()
        if refused is not None:
            self._refused(key, refused)

    def _refused(self, key: str, why: str) -> None:
        reason, _, detail = why.partition(": ")
        self.drops.count(reason, f"{key}: {detail}")

    def _on_cmd(self, key: str, payload: bytes) -> None:
        msg = receive(self.decoder, self.drops, key, payload, 0)
        if isinstance(msg, CmdMsg) and msg.metrics is not None:
            self._keep(key, msg.metrics)

    def _on_metrics(self, key: str, payload: bytes) -> None:
        if isinstance(msg := receive(self.decoder, self.drops, key, payload, 0), MetricsMsg):
            self._keep(key, msg)

    # -- the run -------------------------------------------------------------------------

    def run(self, stop: threading.Event, quiet_s: float) -> str | None:
        """Wait for the run's end; returns why it ended early, or None when it ran to its
        last step."""
        with self._changed:
            while not self.traces.done:
                if stop.is_set():
                    return "stopped"
                if time.monotonic() - self._heard > quiet_s:
                    return f"no trace for {quiet_s:g} s"
                self._changed.wait(0.1)
            # The other vehicles' last traces may be a clock offset behind; the last
            # step's metrics go out after its traces, on `metrics/<i>`; packets on
            # different keys need not arrive in the order they were sent; a vehicle
            # that came back may still be sending the steps it missed.
            deadline = time.monotonic() + _GRACE_S
            while not (stop.is_set() or self.traces.settled) and time.monotonic() < deadline:
                self._changed.wait(0.1)
        return None

    def result(self, cut_short: bool) -> tuple[RunLog, int, list[tuple[int, int]]]:
        """The run so far (`Traces.cut`), the steps every vehicle traced, and the
        (step, vehicle) gaps."""
        with self._changed:
            steps = self.traces.cut(cut_short)
            return self.traces.runlog(steps), self.traces.complete, self.traces.gaps(steps)

    def report(self, runlog: RunLog) -> PlantReport:
        """The plant's report as far as an observer knows it: the late commands per step
        and every agent's metrics; the step times are the vehicles' own."""
        with self._changed:
            metrics = dict(self.traces.metrics)
        missed = [[i for i, r in enumerate(rs) if r.late] for rs in runlog.steps]
        return PlantReport(missed=missed, metrics=metrics, dropped=self.drops.snapshot())


def observe(
    scn: Scenario,
    bus: Bus,
    steps: int,
    out: Path,
    stop: threading.Event | None = None,
    report: Path | None = None,
) -> tuple[int, dict | None]:
    """Observe a run of `steps` steps and write its outputs to `out` (and the plant's
    report.json to `report`); returns the exit status (0; STOPPED when `stop` was set
    before the end; NO_FLEET when no vehicle traced a step) and the summary written."""
    stop = stop or threading.Event()
    with RecordNode(scn, bus, steps) as node:
        log.info("record: listening for %d vehicles, %d steps", scn.vehicles, steps)
        early = node.run(stop, scn.network.startup_timeout)
        runlog, done, gaps = node.result(cut_short=early is not None)
        status = STOPPED if early == "stopped" else 0
        if not runlog.steps:
            log.error("record: %s, and no vehicle traced a step: nothing to write", early)
            return status or NO_FLEET, None
        incomplete = None
        if early is not None:
            incomplete = (
                f"{early} after {done} of the {steps} planned steps traced by every vehicle"
            )
            log.warning("record: %s; writing the steps traced", incomplete)
        if gaps:
            k, i = gaps[0]
            log.warning(
                "record: %d vehicle-steps never traced (the first: vehicle %d, step %d): "
                "held where last seen, marked holding",
                len(gaps),
                i,
                k,
            )
        summary = write_run(scn, runlog, out, incomplete)
        if report is not None:
            write_plant_report(report, node.report(runlog), scn.vehicles)
    return status, summary


def run_record(
    scn: Scenario,
    bus: Bus,
    steps: int,
    out: Path,
    stop: threading.Event | None = None,
    report: Path | None = None,
) -> int:
    """`observe`, for a launcher: the exit status only."""
    return observe(scn, bus, steps, out, stop, report)[0]
