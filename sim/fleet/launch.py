"""`flotilla launch`: the plant and every agent (or the NSB process) as separate OS
processes.

The launcher only starts, watches and stops: the processes meet over Zenoh exactly as
they do when started by hand in separate terminals. It prefixes their logs, reports
readiness from liveliness tokens, stops everything on Ctrl-C, SIGTERM, the end of the
run or the death of any one process (named, with a non-zero exit), and leaves no
orphans: the children are asked by the kernel to terminate if the launcher dies.
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from net import keys
from net.bus import ZenohBus
from net.membership import Membership
from sim.fleet.netcfg import zenoh_config
from sim.fleet.roles import commanders
from sim.scenario import Scenario
from sim.watch.verdict import DIVERGED

_PR_SET_PDEATHSIG = 1
# What a logger prints once it listens (sim.watch.logger.run_logger).
_LOGGER_LISTENING = "logger: watching fleet"


def die_with_parent() -> None:
    """Runs in the child before exec: SIGTERM when the launcher goes, however it goes."""
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    name: str
    proc: subprocess.Popen

    def describe_exit(self) -> str:
        rc = self.proc.returncode
        if rc is not None and rc < 0:
            return f"killed by {signal.Signals(-rc).name}"
        return f"exit status {rc}"


def _pump(child: Child, out) -> None:
    for line in child.proc.stdout:  # type: ignore[union-attr]
        out.write(f"[{child.name}] {line}")
        out.flush()


def launch(
    scn: Scenario,
    cli_args: Sequence[str],
    extra: dict[str, Sequence[str]] | None = None,
    out=sys.stdout,
    logger: Sequence[str] | None = None,
    clock_spread: float | None = None,
) -> int:
    """Start `flotilla plant` and `flotilla agent --id i` (or `flotilla nsb`, where
    `controller.kind = "nsb"` with the central estimate; with the estimate from
    neighbours the agents run the NSB law) with the same scenario arguments `cli_args`;
    `extra` adds arguments per role ("plant", "agent", "nsb", "vehicle", "record"). With
    `logger`, start `flotilla logger` with those extra arguments first; the run never
    depends on it. With `clock_spread` (rounds on clocks, network.timing = "clock"),
    no plant: `flotilla record` first, then `flotilla vehicle --id i` and the agents,
    their clocks offset evenly over [-clock_spread, clock_spread] s. The observer, which
    listens only to the fleet's endpoints, meets the fleet once it is up, seconds before
    the first trace: the vehicles trace step 0 after the agents' initial rounds."""
    extra = extra or {}
    base = [sys.executable, "-m", "sim.cli"]
    if clock_spread is not None:
        specs = _clocked(scn, base, cli_args, extra, clock_spread)
    else:
        specs = [("plant", [*base, "plant", *cli_args, *extra.get("plant", ())])]
    if scn.control.nsb_process:
        specs.append(("nsb", [*base, "nsb", *cli_args, *extra.get("nsb", ())]))
    elif clock_spread is None:
        specs += [
            (f"agent {i}", [*base, "agent", *cli_args, "--id", str(i), *extra.get("agent", ())])
            for i in range(scn.vehicles)
        ]
    children: list[Child] = []
    watching: list[Child] = []
    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum, frame) -> None:
        received.append(signum)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if logger is not None:
            cmd = [*base, "logger", *cli_args, *logger]
            watching.append(_start_logger(cmd, stop, out))
        for name, cmd in specs:
            child = Child(name, _popen(cmd))
            children.append(child)
            threading.Thread(target=_pump, args=(child, out), daemon=True).start()
        pids = ", ".join(f"{c.name}={c.proc.pid}" for c in [*watching, *children])
        out.write(f"flotilla launch: started {pids}\n")
        _report_ready(scn, children, stop, out)
        status = _supervise(children, stop, received, out)
        if status in (0, DIVERGED):
            _let_finish(watching)
        return status
    finally:
        # The plant, stopped before its last step, writes the outputs of the steps done.
        stop_processes([c.proc for c in children], grace=PLANT_GRACE)
        stop_processes([c.proc for c in watching])
        for s, h in old.items():
            signal.signal(s, h)


_OBSERVER = "record"


def _clocked(
    scn: Scenario,
    base: list[str],
    cli_args: Sequence[str],
    extra: dict[str, Sequence[str]],
    spread: float,
) -> list[tuple[str, list[str]]]:
    """The observer, then vehicle i and agent i for every i, with their clock offsets."""
    n = scn.vehicles
    offsets = np.linspace(-spread, spread, 2 * n) if n > 0 else np.zeros(0)
    specs = [(_OBSERVER, [*base, "record", *cli_args, *extra.get("record", ())])]
    for i in range(n):
        for role, off in (("vehicle", offsets[2 * i]), ("agent", offsets[2 * i + 1])):
            own = ["--id", str(i), "--clock-offset", repr(float(off))]
            specs.append((f"{role} {i}", [*base, role, *cli_args, *own, *extra.get(role, ())]))
    return specs


# Seconds a stopped plant has to write the outputs of the steps done (summary, arrays
# and figures take a second or two on a loaded machine).
PLANT_GRACE = 20.0


def _popen(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        preexec_fn=die_with_parent,
    )


def _start_logger(cmd: list[str], stop: threading.Event, out, timeout: float = 30.0) -> Child:
    """Start the logger and give it until it listens before the fleet starts, so that
    it sees step 0 (the fleet itself never waits for it)."""
    child = Child("logger", _popen(cmd))
    listening = threading.Event()
    threading.Thread(target=_pump_watcher, args=(child, out, listening), daemon=True).start()
    deadline = time.monotonic() + timeout
    while not (listening.wait(0.1) or stop.is_set() or child.proc.poll() is not None):
        if time.monotonic() > deadline:
            break
    if not listening.is_set():
        out.write("flotilla launch: the logger is not listening; the fleet starts without it\n")
    return child


def _pump_watcher(child: Child, out, listening: threading.Event) -> None:
    """A watcher's log, and its end: said, but no reason to stop the fleet."""
    for line in child.proc.stdout:  # type: ignore[union-attr]
        if _LOGGER_LISTENING in line:
            listening.set()
        out.write(f"[{child.name}] {line}")
        out.flush()
    child.proc.wait()
    if child.proc.returncode:
        out.write(
            f"flotilla launch: {child.name} (pid {child.proc.pid}) ended: "
            f"{child.describe_exit()}; the run does not depend on it\n"
        )
        out.flush()


def _let_finish(watching: list[Child], timeout: float = 15.0) -> None:
    """A logger leaves once it has seen the plant go and written what it got."""
    deadline = time.monotonic() + timeout
    for c in watching:
        # One still busy is asked to stop by stop_processes, and flushes on SIGTERM.
        with contextlib.suppress(subprocess.TimeoutExpired):
            c.proc.wait(max(0.0, deadline - time.monotonic()))


def _report_ready(scn: Scenario, children: list[Child], stop: threading.Event, out) -> None:
    """Readiness from the processes' liveliness tokens, not from sleeping."""
    if scn.network.timing == "clock":
        sources = {keys.member("vehicle", i) for i in range(scn.vehicles)}
        sources.add(keys.member("observer", 0))
    else:
        sources = {keys.member("plant", 0)}
    expected = sources | set(commanders(scn).values())
    t0 = time.monotonic()
    if _wait_for(scn, expected, children, stop):
        out.write(
            f"flotilla launch: all {len(expected)} processes ready after "
            f"{time.monotonic() - t0:.1f} s\n"
        )


def _wait_for(
    scn: Scenario, expected: set[str], children: list[Child], stop: threading.Event
) -> bool:
    """Until every one of `expected` has its token, while the children run."""
    bus = ZenohBus.open(zenoh_config(scn, None))
    members = Membership(bus, keys.prefix(scn.run.fleet))
    try:
        while not stop.is_set() and all(c.proc.poll() is None for c in children):
            if members.wait_for(expected, 0.2):
                return True
        return False
    finally:
        members.close()
        bus.close()


def _supervise(children: list[Child], stop: threading.Event, received: list[int], out) -> int:
    # What ends the run when it is done: the plant, or the observer that records a fleet
    # of vehicle processes (it is first of them too).
    plant = children[0]
    while not stop.is_set():
        for c in children:
            rc = c.proc.poll()
            if rc is None:
                continue
            if c is plant and rc == DIVERGED:
                # The run is over and its outputs written; the agents leave as usual.
                code = _finish(children, out)
                out.write("flotilla launch: the run diverged: see the plant's verdict\n")
                return code or DIVERGED
            if rc != 0:
                out.write(
                    f"flotilla launch: {c.name} (pid {c.proc.pid}) died: "
                    f"{c.describe_exit()}; stopping the fleet\n"
                )
                return 1
        if plant.proc.returncode == 0:
            return _finish(children, out)
        time.sleep(0.05)
    out.write(f"flotilla launch: {signal.Signals(received[0]).name}, stopping the fleet\n")
    return 128 + received[0]


def _finish(children: list[Child], out, timeout: float = 15.0) -> int:
    """The plant is done: the agents see its last state and leave."""
    deadline = time.monotonic() + timeout
    for c in children[1:]:
        try:
            c.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            out.write(f"flotilla launch: {c.name} did not stop after the run\n")
            return 1
        if c.proc.returncode != 0:
            out.write(f"flotilla launch: {c.name} ended with {c.describe_exit()}\n")
            return 1
    out.write("flotilla launch: run complete\n")
    return 0


def stop_processes(procs: list[subprocess.Popen], grace: float = 3.0) -> None:
    """SIGTERM every process still running, then SIGKILL whoever outlasts `grace` s."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def default_out(scn: Scenario) -> Path:
    return Path("runs") / scn.run.name
