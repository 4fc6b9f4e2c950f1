"""A fleet with no centre: one process per vehicle, rounds on clocks (network.timing =
"clock"), the epoch agreed over the bus, clock offsets, a vehicle killed and restarted."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from agents.core import Plan
from agents.process import AgentPorts
from net import keys
from net.bus import MemoryBus, MemoryHub
from net.clock import Clock, ClockRounds, FleetEpoch
from net.drops import DropCounter
from sim.fleet.runner import RunLog, StepRecord
from sim.onboard.process import VehiclePorts
from sim.onboard.replay import ReplayedVehicle
from sim.onboard.simulated import SimulatedVehicle
from sim.onboard.vehicle import VehicleEndedError
from sim.plant import journal
from sim.plant.core import PlantCore, Samples
from sim.plant.process import hold_plan
from sim.scenario import load
from sim.watch.output import write_run
from tests.test_runtime import CLI, free_port_base

# -- the clock and the epoch -------------------------------------------------------------


def test_a_stamp_gives_the_delay_plus_the_offset_across_the_wrap() -> None:
    sender, receiver = Clock(), Clock(offset=0.25)
    stamp = sender.stamp()
    assert receiver.lag(stamp) == pytest.approx(0.25, abs=5e-3)
    assert sender.lag(stamp) == pytest.approx(0.0, abs=5e-3)
    behind = Clock(offset=-0.1)
    assert behind.lag(stamp) == pytest.approx(-0.1, abs=5e-3)
    # Across the wrap of 2**32 µs the difference is still the short way round.
    assert Clock().lag((sender.stamp() + 2**32 - 1000) % 2**32) == pytest.approx(1e-3, abs=5e-3)


def _epochs(n: int) -> tuple[list[FleetEpoch], list[DropCounter]]:
    hub = MemoryHub()
    drops = [DropCounter() for _ in range(n)]
    return [FleetEpoch(MemoryBus(hub), "f", "agent", i, Clock(), drops[i]) for i in range(n)], drops


def test_the_first_proposal_is_the_fleets_epoch_and_a_later_agent_takes_it() -> None:
    (a, b, c), _ = _epochs(3)
    e = a.agree(lead=5.0, timeout=0.1)
    assert e == pytest.approx(time.time() + 5.0, abs=0.5)
    assert b.agree(lead=50.0, timeout=0.1) == e  # it answers: no second proposal
    assert c.follow(timeout=0.1) == e
    for x in (a, b, c):
        x.close()


def test_crossing_proposals_settle_on_the_earlier() -> None:
    hub = MemoryHub()
    a = FleetEpoch(MemoryBus(hub), "f", "agent", 0, Clock(), DropCounter())
    ea = a.agree(lead=8.0, timeout=0.0)
    # Another agent that proposed before it heard a's put: its put comes after a's.
    other = MemoryBus(hub)
    other.publish(keys.epoch("f", "agent", 1), msgpack.packb(ea - 3.0))
    assert a.epoch() == ea - 3.0
    other.publish(keys.epoch("f", "agent", 2), msgpack.packb(ea + 1.0))  # later: ignored
    assert a.epoch() == ea - 3.0


def test_a_vehicle_waits_for_an_agents_epoch_and_none_comes_without_one() -> None:
    hub = MemoryHub()
    v = FleetEpoch(MemoryBus(hub), "f", "vehicle", 0, Clock(), DropCounter())
    assert v.follow(timeout=0.2) is None
    a = FleetEpoch(MemoryBus(hub), "f", "agent", 0, Clock(), DropCounter())
    e = a.agree(lead=2.0, timeout=0.0)
    assert v.follow(timeout=0.2) == e


def test_a_malformed_or_far_epoch_is_counted_and_ignored() -> None:
    hub = MemoryHub()
    drops = DropCounter()
    v = FleetEpoch(MemoryBus(hub), "f", "vehicle", 0, Clock(), drops)
    liar = MemoryBus(hub)
    liar.publish(keys.epoch("f", "agent", 1), b"\xc1")  # msgpack's never-used byte
    liar.publish(keys.epoch("f", "agent", 1), msgpack.packb(time.time() + 10 * 86400.0))
    liar.publish(keys.epoch("f", "agent", 1), msgpack.packb("soon"))
    assert drops.snapshot() == {"epoch": 3}
    assert v.follow(timeout=0.1) is None


def test_the_deadline_and_the_step_under_way() -> None:
    r = ClockRounds(period=0.1, fraction=0.5, lead=1.0, clock=Clock())
    assert r.start(100.0, 3) == pytest.approx(100.3)
    assert r.deadline(100.0, 3) == pytest.approx(100.35)
    assert r.step_at(100.0, 99.0) == 0
    assert r.step_at(100.0, 100.449) == 4
    assert r.bound() == pytest.approx(0.05)
    # On time, the wait ends at the deadline; a state that came late gets f·P, up to the
    # next step's start.
    now = time.time()
    assert r.wait(now - 0.31, 3, since=now - 0.01) == pytest.approx(0.04, abs=5e-3)
    assert r.wait(now - 0.31, 3, since=now) == pytest.approx(0.05, abs=5e-3)
    assert r.wait(now - 0.37, 3, since=now) == pytest.approx(0.03, abs=5e-3)
    assert r.wait(now - 0.45, 3, since=now) == 0.0


# -- one vehicle, simulated or replayed --------------------------------------------------


def _fleet_run(scn, steps: int) -> tuple[list[np.ndarray], list[Samples], list[list[Plan]]]:
    """The plant of the whole fleet, each vehicle holding a plan that drives it on."""
    plant = PlantCore(scn)
    X = plant.initial_states()
    plans = [hold_plan(plant, X, i, 0.0) for i in range(scn.vehicles)]
    states, samples, flown = [X], [], []
    for k in range(steps):
        t = k * scn.horizon.dt
        X_nav = plant.measure(X, t)
        X, s = plant.advance(X, t, plans, X_nav)
        states.append(X)
        samples.append(s)
        flown.append(list(plans))
    return states, samples, flown


@pytest.mark.parametrize("scenario", ["marine", "marine-field", "unicycle-field"])
def test_a_simulated_vehicle_flies_as_its_column_of_the_fleets_plant(scenario: str) -> None:
    scn = load(scenario)
    states, samples, flown = _fleet_run(scn, 5)
    for i in (0, scn.vehicles - 1):
        v = SimulatedVehicle(scn, i)
        for k in range(5):
            t = k * scn.horizon.dt
            v.read_state(k, t)
            out = v.fly(flown[k][i], k, t)
            np.testing.assert_allclose(out.x, states[k + 1][i], rtol=0, atol=1e-12)
            np.testing.assert_allclose(out.samples.q[:, 0], samples[k].q[:, i], atol=1e-12)


def test_a_replay_gives_the_recorded_states_and_what_was_executed(tmp_path: Path) -> None:
    scn = load("marine")
    states, samples, flown = _fleet_run(scn, 4)
    path = tmp_path / journal.NAME
    record = journal.Journal(path, journal.header(scn, 4))
    for k in range(4):
        recs = [StepRecord(0.0, False, 0) for _ in range(scn.vehicles)]
        record.step(k, states[k + 1], flown[k], samples[k], recs)
    record.close()
    v = ReplayedVehicle(path, 2, states[0][2])
    assert v.steps == 4
    np.testing.assert_array_equal(v.read_state(0, 0.0), states[0][2])
    np.testing.assert_array_equal(v.read_state(3, 3.0), states[3][2])
    out = v.fly(flown[3][0], 3, 3.0)  # whatever it is told, it flies what was recorded
    np.testing.assert_array_equal(out.x, states[4][2])
    np.testing.assert_array_equal(out.samples.u[:, 0], samples[3].u[:, 2])
    with pytest.raises(VehicleEndedError, match="ends after step 3"):
        v.fly(flown[3][0], 4, 4.0)


# -- a fleet of processes over Zenoh -------------------------------------------------------

SPEED = 10.0  # marine's ΔT = 1 s: 100 ms of wall clock a step
N = 3


class ClockedFleet:
    """Vehicle and agent processes of a three-vehicle marine fleet on clocks."""

    def __init__(self, tmp: Path, duration: float, *overrides: str) -> None:
        self.tmp, self.out = tmp, tmp / "run"
        port = free_port_base(2 * N + 2)
        sets = ["network.timing=clock", f"network.port={port}", f"formation.vehicles={N}"]
        sets += overrides
        self.scn = load("marine", sets)
        self.args = ["marine", *(a for s in sets for a in ("--set", s))]
        self.args += ["--realtime", "--speed", str(SPEED), "--duration", str(duration)]
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: list[Path] = []

    def start(self, role: str, i: int, offset: float = 0.0, *more: str) -> None:
        cmd = [*CLI, role, *self.args, "--id", str(i), "--clock-offset", repr(float(offset)), *more]
        if role == "vehicle":
            cmd += ["--out", str(self.out)]
        log = self.tmp / f"{role}{i}-{len(self.logs)}.log"
        self.logs.append(log)
        self.procs[f"{role} {i}"] = subprocess.Popen(
            cmd, stdout=log.open("w"), stderr=subprocess.STDOUT
        )

    def start_all(self, offsets: list[float] | None = None) -> None:
        offsets = offsets or [0.0] * (2 * N)
        for i in range(N):
            self.start("vehicle", i, offsets[2 * i])
            self.start("agent", i, offsets[2 * i + 1])

    def wait_all(self, timeout: float) -> dict[str, int]:
        deadline = time.monotonic() + timeout
        return {n: p.wait(max(0.1, deadline - time.monotonic())) for n, p in self.procs.items()}

    def text(self) -> str:
        return "\n".join(f"== {p.name}\n{p.read_text()[-3000:]}" for p in self.logs)

    def run(self) -> tuple[RunLog, dict]:
        """Every vehicle's journal as one run, and its summary (sim.watch.output)."""
        steps = [list(journal.executed(self.out / f"vehicle-{i}" / journal.NAME)) for i in range(N)]
        log = RunLog()
        for k in range(min(len(s) for s in steps)):
            assert all(s[k][0] == k for s in steps), "a journal misses a step"
            col = [s[k][2] for s in steps]
            cat = {
                a: np.concatenate([getattr(c, a) for c in col], 1) for a in ("q", "u", "s", "s_dot")
            }
            log.add(Samples(col[0].t, **cat), [StepRecord(0.0, False, 0)] * N, [])
        return log, write_run(self.scn, log, self.tmp / "merged")

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


@pytest.fixture
def clocked(tmp_path: Path):
    fleets: list[ClockedFleet] = []

    def make(duration: float, *overrides: str) -> ClockedFleet:
        fleets.append(ClockedFleet(tmp_path, duration, *overrides))
        return fleets[-1]

    yield make
    for f in fleets:
        f.stop()


def _after(fleet: ClockedFleet, t0: float) -> tuple[float, float]:
    """Max ‖q̃‖ and the s-spread from t0 on, from the merged run's arrays."""
    fleet.run()
    ts = np.load(fleet.tmp / "merged" / "timeseries.npz")
    m = ts["t"] >= t0
    return float(np.nanmax(ts["path_error"][m])), float(np.ptp(ts["s"][m], axis=1).max())


def test_nobody_but_the_observer_reads_every_vehicles_state() -> None:
    ports = AgentPorts.of("f", 2, [1, 3], vehicle=True)
    assert ports.state == keys.state("f", 2) and ports.plant_alive == keys.alive("f", "vehicle", 2)
    v = VehiclePorts.of("f", 2)
    assert (v.cmd, v.state, v.trace) == (keys.cmd("f", 2), keys.state("f", 2), keys.trace("f", 2))


def test_launch_vehicles_forms_and_the_observer_records_what_the_vehicles_flew(
    clocked,
) -> None:
    fleet = clocked(120.0)
    port = fleet.scn.network.port
    cmd = [*CLI, "launch", "marine", "--vehicles", "--speed", str(SPEED), "--duration", "120"]
    cmd += ["--set", f"network.port={port}", "--set", f"formation.vehicles={N}"]
    cmd += ["--out", str(fleet.out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0 and "run complete" in done.stdout, done.stdout[-4000:]
    err, spread = _after(fleet, 60.0)
    print(f"launch --vehicles, 3 vehicles: max |q~| after 60 s {err:.4f} m, s-spread {spread:.2e}")
    # Lockstep's figure is 5 mm; real time on a shared machine loses some packets.
    assert err < 0.05 and spread < 1e-2, done.stdout[-4000:]
    # The observer wrote what the vehicles' own journals hold, step for step.
    recorded = np.load(fleet.out / "timeseries.npz")
    merged = np.load(fleet.tmp / "merged" / "timeseries.npz")
    for name in ("t", "q", "s", "path_error"):
        np.testing.assert_allclose(recorded[name], merged[name], rtol=0, atol=1e-12)
    summary = json.loads((fleet.out / "summary.json").read_text())
    assert summary["complete"] and summary["fleet"]["steps"] == 120


def test_offsets_within_the_bound_are_borne_and_past_it_counted(clocked) -> None:
    period = 1.0 / SPEED
    fleet = clocked(90.0)
    spread_s = 0.1 * period
    fleet.start_all(list(np.linspace(-spread_s, spread_s, 2 * N)))
    status = fleet.wait_all(timeout=120.0)
    assert all(rc == 0 for rc in status.values()), (status, fleet.text())
    err, spread = _after(fleet, 60.0)
    print(
        f"offsets ±{spread_s * 1e3:.0f} ms: max |q~| after 60 s {err:.4f} m, s-spread {spread:.2e}"
    )
    assert err < 0.05 and spread < 1e-2, fleet.text()
    # Past the bound (half a step, less the solve): every packet is late, and said to be.
    far = clocked(30.0)
    far.start_all(list(np.linspace(-0.6 * period, 0.6 * period, 2 * N)))
    status = far.wait_all(timeout=120.0)
    assert all(rc == 0 for rc in status.values()), (status, far.text())
    assert "its clock or the link is off" in far.text()


def test_a_killed_vehicle_is_restarted_from_its_journal_and_rejoins(clocked) -> None:
    # A restart takes a few wall seconds (tens of steps): the run leaves it 20 s more.
    fleet = clocked(400.0)
    fleet.start_all()
    journal_1 = fleet.out / "vehicle-1" / journal.NAME
    deadline = time.monotonic() + 90.0
    while not (journal_1.exists() and len(list(journal.executed(journal_1))) >= 40):
        assert time.monotonic() < deadline, fleet.text()
        time.sleep(0.2)
    victim = fleet.procs.pop("vehicle 1")
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    time.sleep(1.0)  # ten steps without it
    fleet.start("vehicle", 1, 0.0, "--resume")
    status = fleet.wait_all(timeout=180.0)
    assert all(rc == 0 for rc in status.values()), (status, fleet.text())
    text = fleet.text()
    assert "resuming at step" in text and "the fleet is at step" in text, text
    assert "vehicle 1 has gone" in text
    err, spread = _after(fleet, 340.0)
    print(
        f"after a vehicle's restart: max |q~| over the last 60 s {err:.4f} m, s-spread {spread:.2e}"
    )
    assert err < 0.05 and spread < 1e-2, text
