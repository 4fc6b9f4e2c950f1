"""flotilla record: a run gathered from the vehicles' traces is the plant's run."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from agents.command import command_basis
from net import keys
from net.bus import Bus, ZenohBus
from net.codec import encode
from net.health import decode
from net.messages import CmdMsg, MetricsMsg, TraceMsg
from net.session import ZenohConfig
from sim.fleet.runner import RunLog, simulate
from sim.plant.process import STOPPED
from sim.scenario import Scenario, load
from sim.vehicles import plant_vehicle
from sim.watch.output import write_run
from sim.watch.record import NO_FLEET, RecordPorts, observe
from sim.watch.traces import Traces, standing
from tests.test_net_support import gate, wait_until, zenoh_buses
from tests.test_runtime import free_port_base

DURATION = 1.0
CLI = [sys.executable, "-m", "sim.cli"]


@pytest.fixture(scope="module")
def reference() -> tuple[Scenario, RunLog]:
    scn = load("unicycle", [])
    return scn, simulate(scn, DURATION)


@pytest.fixture(scope="module")
def start(reference):
    return standing(plant_vehicle(reference[0]))


def traces_of(log: RunLog, n_x: int = 3) -> list[TraceMsg]:
    """What each vehicle process of the reference run would have published (of a
    vehicle kind with n_x states: the unicycle's 3)."""
    out = []
    for k, (s, records) in enumerate(zip(log.samples, log.steps, strict=True)):
        for i, r in enumerate(records):
            x = np.zeros(n_x)  # the state at the step's end: the observer does not use it
            out.append(
                TraceMsg(
                    k, i, s.t, s.q[:, i], s.u[:, i], s.s[:, i], s.s_dot[:, i], x,
                    r.fallback, r.late, r.holding,
                )
            )  # fmt: skip
    return out


def metrics_of(log: RunLog, k: int, i: int) -> MetricsMsg:
    r = log.steps[k][i]
    return MetricsMsg(k, i, r.solve_ms, 0.0, 0.0, 0, 0, 0, 0.0, 0.0, r.truncated)


def assert_same_outputs(got: Path, expected: Path) -> None:
    a = json.loads((got / "summary.json").read_text())
    b = json.loads((expected / "summary.json").read_text())
    assert_close(a, b)
    with np.load(got / "timeseries.npz") as x, np.load(expected / "timeseries.npz") as y:
        assert x.files == y.files
        for name in x.files:
            np.testing.assert_allclose(x[name], y[name], rtol=0, atol=1e-12, err_msg=name)


def assert_close(a: object, b: object, where: str = "") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for n, (u, v) in enumerate(zip(a, b, strict=True)):
            assert_close(u, v, f"{where}[{n}]")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert b == pytest.approx(a, rel=0, abs=1e-12), where
    else:
        assert a == b, where


def test_the_traces_of_a_run_in_any_order_are_its_runlog(reference, start, tmp_path) -> None:
    scn, log = reference
    steps = len(log.steps)
    traces = Traces(scn, steps, start)
    shuffled = traces_of(log)
    random.Random(0).shuffle(shuffled)
    for m in shuffled:
        assert traces.add(m) is None
    for k in range(steps):
        for i in range(scn.vehicles):
            traces.keep(metrics_of(log, k, i))
    assert traces.done and traces.complete == steps and not traces.gaps(steps)
    write_run(scn, traces.runlog(steps), tmp_path / "got")
    write_run(scn, log, tmp_path / "expected")
    assert_same_outputs(tmp_path / "got", tmp_path / "expected")


def test_a_step_never_traced_is_held_where_last_seen_and_marked(reference, start) -> None:
    scn, log = reference
    steps = len(log.steps)
    traces = Traces(scn, steps, start)
    missing = {(3, 1), (4, 1), (0, 2)}
    for m in traces_of(log):
        if (m.step, m.vehicle) not in missing:
            assert traces.add(m) is None
    assert traces.complete == 0 and traces.done  # the last step is in: the run is over
    assert traces.gaps(steps) == sorted(missing)
    got = traces.runlog(steps)
    a, ref = got.arrays(), log.arrays()
    n = scn.substeps
    for k in (3, 4):  # vehicle 1 stays where its step 2 ended
        np.testing.assert_array_equal(
            a["q"][k * n : (k + 1) * n, 1], np.tile(ref["q"][3 * n - 1, 1], (n, 1))
        )
        assert a["holding"][k, 1] and a["late"][k, 1] and a["fallback"][k, 1]
    np.testing.assert_array_equal(a["q"][:n, 2], np.tile(start.q[0, 2], (n, 1)))
    others = [i for i in range(scn.vehicles) if i not in (1, 2)]
    np.testing.assert_array_equal(a["q"][:, others], ref["q"][:, others])
    assert not a["holding"][:, others].any()
    # A trace that comes late (the vehicle came back with the steps it missed) fills it.
    assert traces.add(traces_of(log)[3 * scn.vehicles + 1]) is None
    assert (3, 1) not in traces.gaps(steps)
    np.testing.assert_array_equal(
        traces.runlog(steps).arrays()["q"][3 * n : 4 * n, 1], ref["q"][3 * n : 4 * n, 1]
    )


def test_a_run_cut_short_leaves_out_the_step_in_flight(reference, start) -> None:
    scn, log = reference
    traces = Traces(scn, len(log.steps), start)
    for m in traces_of(log):
        if m.step < 4 or (m.step == 4 and m.vehicle != 5):
            assert traces.add(m) is None
    # Vehicle 5 is a clock offset behind: step 4 is in flight, not a gap.
    assert (traces.complete, traces.last) == (4, 5)
    assert (traces.cut(in_flight=True), traces.cut(in_flight=False)) == (4, 5)
    assert traces.gaps(traces.cut(in_flight=True)) == []


def test_traces_outside_the_run_or_twice_or_off_the_clock_are_refused(reference, start) -> None:
    scn, log = reference
    steps = len(log.steps)
    traces = Traces(scn, steps, start)
    first = traces_of(log)[0]
    assert traces.add(first) is None
    assert traces.add(first).startswith("duplicate:")
    beyond = TraceMsg(steps, 0, first.t, first.q, first.u, first.s, first.s_dot, first.x, 0, 0, 0)
    assert traces.add(beyond).startswith("value:")
    off = TraceMsg(1, 0, first.t + 0.5, first.q, first.u, first.s, first.s_dot, first.x, 0, 0, 0)
    assert traces.add(off).startswith("value:")
    assert traces.last == 1
    assert traces.keep(metrics_of(log, steps - 1, 0)) is None
    beyond_run = MetricsMsg(steps, 0, 1.0, 0.0, 0.0, 0, 0, 0, 0.0, 0.0, 0)
    assert traces.keep(beyond_run).startswith("value:")
    assert list(traces.metrics) == [(steps - 1, 0)]


def _publish(
    bus: Bus,
    fleet: str,
    log: RunLog,
    n: int,
    upto: int | None = None,
    n_x: int = 3,
    dead: tuple[int, int] | None = None,
) -> None:
    """The fleet's side: every vehicle's traces of each step (vehicle 0's in reverse, as a
    vehicle that came back sends the steps it missed), the agents' metrics riding on
    their commands (of n coefficients), the last step's on their own, and some garbage.
    `dead` = (vehicle, step): that vehicle's process dies before that step."""
    steps = len(log.steps) if upto is None else upto
    traces = [m for m in traces_of(log, n_x) if m.step < steps]
    if dead is not None:
        traces = [m for m in traces if (m.vehicle, m.step >= dead[1]) != (dead[0], True)]
    late = [m for m in traces if m.vehicle == 0][::-1]
    for m in [m for m in traces if m.vehicle != 0] + late:
        bus.publish(keys.trace(fleet, m.vehicle), encode(m))
    bus.publish(keys.trace(fleet, 1), b"\x93not a trace")
    N = len(log.steps[0])
    for k in range(1, steps):
        for i in range(N):
            cmd = CmdMsg(
                k, 0.0, i, 3, 1.0, np.zeros((2, n)), np.zeros(n), np.zeros(3), False,
                metrics_of(log, k - 1, i),
            )  # fmt: skip
            bus.publish(keys.cmd(fleet, i), encode(cmd))
    for i in range(N):
        bus.publish(keys.metrics(fleet, i), encode(metrics_of(log, steps - 1, i)))


def _observer(scn, bus, steps, out, stop, report=None):
    result: dict = {}

    def run() -> None:
        result["status"], result["summary"] = observe(scn, bus, steps, out, stop, report)

    thread = threading.Thread(target=run)
    thread.start()
    return thread, result


def _wait_for_token(sender: Bus, fleet: str) -> None:
    up = threading.Event()
    watch = sender.watch_alive(
        RecordPorts.of(fleet).alive, lambda key, alive: up.set() if alive else None
    )
    try:
        assert up.wait(60), "the observer never declared its token"
    finally:
        watch.undeclare()


def test_the_observer_over_zenoh_writes_what_the_plant_writes(reference, tmp_path) -> None:
    scn, log = reference
    fleet = scn.run.fleet
    steps = len(log.steps)
    with zenoh_buses(2) as (observer_bus, fleet_bus):
        stop = threading.Event()
        out, report = tmp_path / "record", tmp_path / "report.json"
        thread, result = _observer(scn, observer_bus, steps, out, stop, report)
        _wait_for_token(fleet_bus, fleet)
        gate(observer_bus, fleet_bus)
        _publish(fleet_bus, fleet, log, command_basis(scn.horizon, scn.run.vehicle).n)
        thread.join(60)
        assert not thread.is_alive()
    assert result["status"] == 0
    write_run(scn, log, tmp_path / "expected")
    assert_same_outputs(out, tmp_path / "expected")
    assert result["summary"]["complete"]
    plant = json.loads(report.read_text())
    assert plant["missed"] == [[] for _ in range(steps)]
    assert plant["solve_ms"] == [[r.solve_ms for r in rs] for rs in log.steps]
    assert plant["dropped"] == {"malformed": 1}


def test_a_vehicle_that_dies_is_held_and_the_others_are_recorded(reference, tmp_path) -> None:
    scn, log = reference
    fleet, steps, n = scn.run.fleet, len(log.steps), command_basis(scn.horizon, scn.run.vehicle).n
    with zenoh_buses(2) as (observer_bus, fleet_bus):
        thread, result = _observer(scn, observer_bus, steps, tmp_path / "record", None)
        _wait_for_token(fleet_bus, fleet)
        gate(observer_bus, fleet_bus)
        _publish(fleet_bus, fleet, log, n, dead=(4, 6))
        thread.join(60)
        assert not thread.is_alive()
    assert result["status"] == 0
    summary = result["summary"]
    # The run went to its end; vehicle 4 flew without being heard, as a holding vehicle.
    assert summary["complete"] and summary["fleet"]["steps"] == steps
    assert summary["status"] == "degraded", summary["verdict"]
    with np.load(tmp_path / "record" / "timeseries.npz") as ts:
        q = ts["q"]
    ref = log.arrays()["q"]
    sub = scn.substeps
    others = [i for i in range(scn.vehicles) if i != 4]
    np.testing.assert_array_equal(q[:, others], ref[:, others])
    np.testing.assert_array_equal(q[: 6 * sub, 4], ref[: 6 * sub, 4])
    np.testing.assert_array_equal(
        q[6 * sub :, 4], np.tile(ref[6 * sub - 1, 4], (len(q) - 6 * sub, 1))
    )


def test_a_stopped_observer_writes_the_steps_traced_marked_incomplete(reference, tmp_path) -> None:
    scn, log = reference
    fleet, steps = scn.run.fleet, len(log.steps)
    with zenoh_buses(2) as (observer_bus, fleet_bus):
        stop = threading.Event()
        thread, result = _observer(scn, observer_bus, steps, tmp_path / "record", stop)
        _wait_for_token(fleet_bus, fleet)
        gate(observer_bus, fleet_bus)
        heard = []
        health = fleet_bus.subscribe(
            keys.health(fleet, "observer", 0),
            lambda key, payload: heard.append(decode(key, payload)),
        )
        _publish(fleet_bus, fleet, log, command_basis(scn.horizon, scn.run.vehicle).n, upto=4)
        # Its health report says when it has the 4 steps (once a second).
        assert wait_until(lambda: any(h.step == 3 for h in heard), timeout=10)
        health.undeclare()
        stop.set()
        thread.join(60)
        assert not thread.is_alive()
    assert result["status"] == STOPPED
    summary = result["summary"]
    assert not summary["complete"]
    assert summary["incomplete_reason"].startswith("stopped after 4 of the")
    assert summary["fleet"]["steps"] == 4


def test_an_observer_that_hears_no_vehicle_writes_nothing(tmp_path) -> None:
    quick = load("unicycle", ["network.startup_timeout=0.5"])
    with zenoh_buses(1) as (bus,):
        status, summary = observe(quick, bus, 5, tmp_path / "record")
    assert (status, summary) == (NO_FLEET, None)
    assert not (tmp_path / "record").exists()


def test_flotilla_record_stopped_by_sigterm_writes_the_steps_traced(reference, tmp_path) -> None:
    """The command, as a process over Zenoh: the fleet's side here listens where the
    plant would, and the observer connects to it as to any fleet in peer mode."""
    scn, log = reference
    fleet, port = scn.run.fleet, free_port_base(scn.vehicles + 1)
    out = tmp_path / "record"
    cmd = [*CLI, "record", "unicycle", "--set", f"network.port={port}", "--out", str(out)]
    cmd += ["--duration", str(DURATION)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        bus = ZenohBus.open(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"]))
        try:
            _wait_for_token(bus, fleet)
            heard = []
            bus.subscribe(
                keys.health(fleet, "observer", 0), lambda k, p: heard.append(decode(k, p))
            )
            _publish(bus, fleet, log, command_basis(scn.horizon, scn.run.vehicle).n, upto=3)
            assert wait_until(lambda: any(h.step == 2 for h in heard), timeout=10)
            proc.send_signal(signal.SIGTERM)
            output = proc.communicate(timeout=60)[0]
        finally:
            bus.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == STOPPED, output[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fleet"]["steps"] == 3 and not summary["complete"]
    assert f"stopped after 3 of the {len(log.steps)} planned" in summary["incomplete_reason"]
    assert "incomplete: stopped after 3" in output  # the table it prints
