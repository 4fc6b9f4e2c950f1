"""Faults with real processes over Zenoh: a killed agent, its restart, a lossy spell on
one link, a killed and restarted plant."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from agents.roster import Change, Roster, connected_without
from net import keys
from net.barrier import NeighbourBarrier
from net.bus import Bus, MemoryBus, MemoryHub, ZenohBus
from net.codec import Decoder, encode, receive
from net.drops import DropCounter
from net.membership import Membership
from net.messages import StateMsg, StatusMsg
from sim.fleet.inprocess import run_shells
from sim.fleet.netcfg import zenoh_config
from sim.fleet.runner import StepRecord
from sim.plant import journal
from sim.plant.core import PlantCore
from sim.plant.hold import exhausted, safe_plan
from sim.plant.process import hold_plan
from sim.scenario import load
from tests.test_logger import memory_logger, read_rrd, standing_plan
from tests.test_net_support import gate, zenoh_buses
from tests.test_runtime import CLI, free_port_base

SPEED = 10.0  # dt = 1 s of the marine scenario: 100 ms of wall clock per step


class StepWatch:
    """The newest step the plant has published, seen from outside the fleet."""

    def __init__(self, port: int) -> None:
        scn = load("marine", [f"network.port={port}"])
        self.bus = ZenohBus.open(zenoh_config(scn, None))
        self.step = -1
        self._cond = threading.Condition()
        decoder, drops = Decoder(2, 13, 6), DropCounter()

        def on_state(key: str, payload: bytes) -> None:
            msg = receive(decoder, drops, key, payload, 0)
            if isinstance(msg, StateMsg):
                with self._cond:
                    self.step = max(self.step, msg.step)
                    self._cond.notify_all()

        self.bus.subscribe(keys.state("marine", 0), on_state)
        self._plant = threading.Event()
        self.bus.watch_alive(
            keys.alive("marine", "plant", 0), lambda key, alive: alive and self._plant.set()
        )

    def wait_for_plant(self, timeout: float) -> None:
        """Until this session sees the plant: a lockstep run started after that cannot
        be over before the watch has connected."""
        assert self._plant.wait(timeout), "the plant did not come up"

    def wait_for(self, step: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.step < step:
                left = deadline - time.monotonic()
                assert left > 0, f"step {step} not reached, last {self.step}"
                self._cond.wait(left)

    def close(self) -> None:
        self.bus.close()


class Fleet:
    """The plant and six agents, each started (and killed) on its own."""

    def __init__(self, tmp: Path, port: int, duration: float, lockstep: bool = False) -> None:
        self.tmp, self.port = tmp, port
        self.args = ["marine", "--set", f"network.port={port}", "--duration", str(duration)]
        self.args += ["--lockstep"] if lockstep else ["--realtime", "--speed", str(SPEED)]
        self.out = tmp / "run"
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: list[Path] = []

    def start(self, name: str, *more: str) -> None:
        role = "plant" if name.startswith("plant") else "agent"
        cmd = [*CLI, role, *self.args, *more]
        if role == "agent":
            cmd += ["--id", name.split()[1]]
        else:
            cmd += ["--out", str(self.out)]
        log = self.tmp / f"{name.replace(' ', '')}-{len(self.logs)}.log"
        self.logs.append(log)
        self.procs[name] = subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT)

    def kill(self, name: str) -> None:
        p = self.procs.pop(name)
        p.send_signal(signal.SIGKILL)
        p.wait()

    def start_all(self) -> None:
        for name in ["plant", *(f"agent {i}" for i in range(6))]:
            self.start(name)

    def wait_all(self, timeout: float) -> dict[str, int]:
        deadline = time.monotonic() + timeout
        return {n: p.wait(max(0.1, deadline - time.monotonic())) for n, p in self.procs.items()}

    def succeeded(self, status: dict[str, int]) -> str:
        """Every log; asserts first that every process ended well."""
        text = self.text()
        assert all(rc == 0 for rc in status.values()), (status, text)
        return text

    def text(self) -> str:
        return "\n".join(f"== {p.name}\n{p.read_text()[-3000:]}" for p in self.logs)

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


@contextmanager
def fleet_and_watch(
    tmp: Path, duration: float, lockstep: bool = False
) -> Iterator[tuple[Fleet, StepWatch]]:
    """A fleet on free ports and a watch on its steps, both stopped however the test ends."""
    port = free_port_base(8)
    fleet, watch = Fleet(tmp, port, duration, lockstep), StepWatch(port)
    try:
        yield fleet, watch
    finally:
        watch.close()
        fleet.stop()


def kill_in_lockstep(fleet: Fleet, watch: StepWatch, victim: str = "agent 3") -> tuple[dict, float]:
    """Start the plant and six agents in lockstep, kill `victim` once step 40 is in, and
    wait for the rest: the exit statuses and the seconds the run took after the kill."""
    fleet.start("plant")
    watch.wait_for_plant(60)
    for i in range(6):
        fleet.start(f"agent {i}")
    watch.wait_for(40, 120)
    t0 = time.monotonic()
    fleet.kill(victim)
    status = fleet.wait_all(120)
    return status, time.monotonic() - t0


def _errors(out: Path, t: float) -> np.ndarray:
    ts = np.load(out / "timeseries.npz")
    return ts["path_error"][np.searchsorted(ts["t"], t)]


def test_a_killed_agent_holds_its_vehicle_and_rejoins(tmp_path: Path) -> None:
    with fleet_and_watch(tmp_path, 200.0) as (fleet, watch):
        fleet.start_all()
        watch.wait_for(80, 120)
        fleet.kill("agent 3")
        watch.wait_for(100, 60)
        fleet.start("agent 3")
        status = fleet.wait_all(120)
    text = fleet.succeeded(status)
    assert "neighbour 3 is gone" in text and "neighbour 3 is back" in text, text
    assert "agent 3 is gone; vehicle 3 flies its last plan" in text, text
    assert "agent 3: rejoined at step" in text, text
    at_150, at_200 = _errors(fleet.out, 150.0), _errors(fleet.out, 199.9)
    print(f"path errors at 150 s: {np.round(at_150, 4)}; at 200 s: {np.round(at_200, 4)}")
    assert np.delete(at_150, 3).max() <= 0.011  # measured 3.6 mm in two runs
    assert at_200.max() <= 0.0065  # measured 2.1 mm in two runs
    summary = json.loads((fleet.out / "summary.json").read_text())
    assert summary["fleet"]["steps"] == 200
    worst = summary["fleet"]["max_path_error_after_60s"]
    print(f"max path error after 60 s: {worst:.4f}")
    assert worst <= 0.03  # the rejoin's transient included: measured 8 to 10 mm in four runs


def test_a_killed_agent_does_not_stall_a_lockstep_run(tmp_path: Path) -> None:
    # The round under way when it dies is released at once, not after the lockstep
    # timeout (30 s).
    with fleet_and_watch(tmp_path, 100.0, lockstep=True) as (fleet, watch):
        status, rest = kill_in_lockstep(fleet, watch)
    text = fleet.succeeded(status)
    assert "agent 3 is gone" in text, text
    print(f"the last 60 steps after the kill: {rest:.1f} s")
    assert rest < 20.0
    others = np.delete(_errors(fleet.out, 99.9), 3).max()
    print(f"max path error of the others at 100 s: {others:.4f}")
    assert others <= 0.0075  # measured 2.5 mm


def test_neighbours_say_when_the_graph_falls_apart(tmp_path: Path) -> None:
    # The ring 0-1-2-3-4-5 without 3 is a line; without 0 as well it is {1, 2} and {4, 5}.
    # Real time: a lockstep run can be over before the watching session has connected.
    with fleet_and_watch(tmp_path, 80.0) as (fleet, watch):
        fleet.start_all()
        watch.wait_for(30, 120)
        fleet.kill("agent 3")
        watch.wait_for(50, 60)
        fleet.kill("agent 0")
        status = fleet.wait_all(120)
    text = fleet.succeeded(status)
    split = "the communication graph without agent 0, agent 3 is disconnected"
    assert split in text, text
    assert "without agent 3 is disconnected" not in text, "a ring without one is a line"


def test_a_hung_agent_is_dropped_while_silent_and_taken_back(tmp_path: Path) -> None:
    # SIGSTOP keeps the token alive (until zenoh's lease of 10 s): only the silence of
    # network.silent_rounds = 20 rounds (2 s here) tells.
    with fleet_and_watch(tmp_path, 120.0) as (fleet, watch):
        fleet.start_all()
        watch.wait_for(30, 120)
        fleet.procs["agent 2"].send_signal(signal.SIGSTOP)
        watch.wait_for(60, 60)
        fleet.procs["agent 2"].send_signal(signal.SIGCONT)
        status = fleet.wait_all(120)
    text = fleet.succeeded(status)
    assert "neighbour 2 is gone" in text and "neighbour 2 is back" in text, text
    assert "agent 2 is gone" in text and "agent 2 is back" in text, text
    ts = np.load(fleet.out / "timeseries.npz")
    worst = ts["path_error"][ts["t"] >= 110.0].max()
    print(f"max path error from 110 s: {worst:.4f}")
    assert worst <= 0.0135  # measured 4.5 mm at 120 s in two runs


def test_a_lossy_spell_on_one_link_passes(tmp_path: Path) -> None:
    # 50 % loss on 0 → 1 from 60 s to 90 s, lockstep over Zenoh: the same run as a
    # clean one before the spell, another during it, and back in formation after it.
    port = free_port_base(8)
    spell = "links.overrides=[{sender=0, receiver=1, loss=0.5, after=60.0, until=90.0}]"
    args = ["marine", "--duration", "160", "--lockstep", "--out", str(tmp_path / "spell")]
    for s in (f"network.port={port}", "links.seed=5", spell):
        args += ["--set", s]
    res = subprocess.run([*CLI, "launch", *args], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:]
    assert "dropped (emulated-loss)" in res.stdout
    run_shells(load("marine"), 160, tmp_path / "clean")
    ts = np.load(tmp_path / "spell" / "timeseries.npz")
    clean = np.load(tmp_path / "clean" / "timeseries.npz")
    before, during = ts["t"] < 60.0, (ts["t"] >= 60.0) & (ts["t"] < 90.0)
    assert np.array_equal(ts["q"][before], clean["q"][before])
    assert not np.array_equal(ts["q"][during], clean["q"][during])
    worst = ts["path_error"][ts["t"] >= 130.0].max()
    print(f"max path error after 130 s: {worst:.4f}")
    assert worst <= 0.015  # measured 5.2 mm in two runs


def test_two_neighbours_that_lost_each_other_meet_again(caplog, tmp_path: Path) -> None:
    # Both directions of 0 ↔ 1 dead from 20 s to 50 s: each takes the other for silent
    # after network.silent_rounds and stops its ADMM with it, but still tells it ρ s, so
    # once the link is back each hears the other and takes it back.
    cut = "{sender=%d, receiver=%d, loss=1.0, after=20.0, until=50.0}"
    spell = f"links.overrides=[{cut % (0, 1)}, {cut % (1, 0)}]"
    scn = load("marine", [spell, "network.silent_rounds=10"])
    with caplog.at_level("INFO", logger="flotilla.agent"):
        run_shells(scn, 90, tmp_path / "run")
    text = caplog.text
    assert "agent 0: neighbour 1 is gone" in text and "agent 1: neighbour 0 is gone" in text
    assert "agent 0: neighbour 1 is back" in text and "agent 1: neighbour 0 is back" in text
    # Once the link is back, every agent's ADMM counts the live neighbours only; one that
    # still weighed its lost neighbour would pull its s apart (measured with that bug:
    # a spread of 0.14 after 60 s).
    ts = np.load(tmp_path / "run" / "timeseries.npz")
    spread = ts["s"].max(1) - ts["s"].min(1)
    assert spread[ts["t"] >= 60.0].max() <= 1.3e-3  # measured 4.2e-4


def test_a_killed_plant_is_restarted_and_the_run_finishes(tmp_path: Path) -> None:
    with fleet_and_watch(tmp_path, 120.0) as (fleet, watch):
        fleet.start_all()
        watch.wait_for(50, 120)
        fleet.kill("plant")
        time.sleep(1.0)  # ten steps' worth of wall clock without a plant
        fleet.start("plant", "--resume")
        status = fleet.wait_all(120)
    text = fleet.succeeded(status)
    assert "the plant has gone; waiting for it" in text, text
    assert "plant: resuming at step" in text, text
    ts = np.load(fleet.out / "timeseries.npz")
    assert len(ts["t"]) == 120 * 20  # the whole run, the part before the restart included
    assert np.all(np.diff(ts["t"]) > 0)
    worst = ts["path_error"][ts["t"] >= 100.0].max()
    print(f"max path error after 100 s: {worst:.4f}")
    assert worst <= 0.0135  # measured 4.5 mm in two runs


# -- the pieces, in process -------------------------------------------------------------


@pytest.fixture(params=["memory", "zenoh"])
def pair(request) -> Iterator[tuple[Bus, Bus]]:
    if request.param == "memory":
        hub = MemoryHub()
        yield MemoryBus(hub), MemoryBus(hub)
    else:
        with zenoh_buses(2) as (a, b):
            yield a, b


def test_a_queryable_answers_a_get_on_either_bus(pair) -> None:
    answering, asking = pair
    latest: dict[str, bytes] = {}
    q = answering.declare_queryable(keys.spline("f", 2), lambda key: latest.get("plan"))
    gate(answering, asking)
    assert asking.get(keys.spline("f", 2), timeout=2.0) == []  # nothing to say yet
    latest["plan"] = b"\x01\x02"
    assert asking.get(keys.spline("f", 2), timeout=2.0) == [(keys.spline("f", 2), b"\x01\x02")]
    assert asking.get(keys.spline("f", 3), timeout=0.5) == []
    q.undeclare()
    assert asking.get(keys.spline("f", 2), timeout=0.5) == []


def test_the_barrier_waits_only_for_the_expected_and_hears_the_others() -> None:
    barrier: NeighbourBarrier[int] = NeighbourBarrier([1, 2], timeout=5.0)
    barrier.expect({1})
    barrier.offer(1, 0, 0, 10)
    t0 = time.monotonic()
    assert barrier.wait(0, 0) == {1: 10}  # at once, without waiting for 2
    assert time.monotonic() - t0 < 1.0
    barrier.offer(2, 1, 0, 20)
    assert barrier.heard() == {2}
    barrier.expect({1, 2})
    assert barrier.heard() == set()
    barrier.offer(1, 1, 0, 11)
    assert barrier.wait(1, 0) == {1: 11, 2: 20}


def test_the_roster_drops_the_dead_and_the_silent_and_takes_them_back() -> None:
    hub = MemoryHub()
    buses = {i: MemoryBus(hub) for i in (1, 2)}
    for i, b in buses.items():
        b.declare_alive(keys.alive("f", "agent", i))
    members = Membership(MemoryBus(hub), keys.prefix("f"))
    roster = Roster(members, "agent", [1, 2], silent_rounds=3)
    assert roster.update() is None
    buses[1].close()  # killed: its token goes
    assert roster.update() == Change(frozenset({1}), frozenset())
    for _ in range(3):  # 2 is alive but says nothing
        roster.record(set())
    assert roster.update() == Change(frozenset({2}), frozenset())
    assert roster.update({2}) == Change(frozenset(), frozenset({2}))  # heard again
    MemoryBus(hub).declare_alive(keys.alive("f", "agent", 1))  # restarted
    assert roster.update() == Change(frozenset(), frozenset({1}))
    assert roster.active == {1, 2}


def test_a_graph_without_its_dead_members_can_fall_apart() -> None:
    ring = [(i, (i + 1) % 6) for i in range(6)]
    assert connected_without(6, ring, {3})
    assert not connected_without(6, ring, {1, 4})


@pytest.mark.parametrize("vehicle", ["marine", "unicycle"])
def test_a_vehicle_without_an_agent_holds_safely(vehicle: str) -> None:
    # Under way at 1 m/s when the agents go: the safe plan, flown and issued again as
    # each one runs out.
    scn = load(vehicle, ["initial.speeds=[1.0, 1.0, 1.0, 1.0, 1.0, 1.0]"])
    plant, dt, T = PlantCore(scn), scn.horizon.dt, scn.horizon.T
    X = plant.initial_states()
    plans = [safe_plan(plant, X, i, 0.0, hold_plan(plant, X, i, 0.0)) for i in range(6)]
    issued = 0
    for k in range(round(1.5 * T / dt)):
        for i in range(scn.vehicles):
            if exhausted(plans[i], k * dt, dt, T):
                plans[i] = safe_plan(plant, X, i, k * dt, plans[i])
                issued += 1
        X, samples = plant.advance(X, k * dt, plans)
    assert issued == scn.vehicles  # once each, after the first horizon
    velocity = (samples.q[-1] - samples.q[-2]) / (samples.t[-1] - samples.t[-2])
    if vehicle == "marine":
        # On the heading it had, at the hold speed, over ground: the current is the
        # autopilot's to fight.
        heading = np.column_stack([np.cos(scn.initial.headings), np.sin(scn.initial.headings)])
        assert np.abs(velocity - scn.plant.hold_speed * heading).max() < 0.02
    else:
        assert np.abs(velocity).max() < 1e-9  # stopped
        assert np.abs(samples.u).max() < 1e-9


def test_the_journal_gives_back_every_whole_step(tmp_path: Path) -> None:
    scn = load("marine")
    plant = PlantCore(scn)
    X = plant.initial_states()
    plans = [hold_plan(plant, X, i, 0.0) for i in range(6)]
    path, header = tmp_path / journal.NAME, {"scenario": "marine", "vehicles": 6}
    record = journal.Journal(path, header)
    states = []
    for k in range(3):
        X, samples = plant.advance(X, k * 1.0, plans)
        states.append(X)
        record.step(k, X, plans, samples, [StepRecord(1.0, False, 2)] * 6)
    record.close()
    with path.open("ab") as f:
        f.write(b"\x85\xa1k")  # a torn record, as a killed plant leaves it
    resumed, end = journal.read(path, header)
    assert resumed is not None and resumed.step == 3
    assert np.array_equal(resumed.X, states[-1])
    assert len(resumed.runlog.samples) == 3 and end < path.stat().st_size
    assert journal.read(path, {"scenario": "other"})[0] is None
    journal.Journal(path, header, end).close()  # the torn record is cut off
    assert path.stat().st_size == end


def test_the_logger_shows_a_holding_vehicle_and_logs_every_step(tmp_path: Path) -> None:
    logger, rec, bus, finish, X = memory_logger(tmp_path / "h.rrd")
    for k in range(4):
        for i in range(6):
            bus.publish(keys.state("marine", i), encode(StateMsg(k, float(k), i, X[i])))
            if i != 3 or k == 0:  # agent 3 is gone after step 0
                bus.publish(keys.cmd("marine", i), encode(standing_plan(X, k, i)))
        if k in (1, 2):
            bus.publish(keys.status("marine", 3), encode(StatusMsg(k, 3, True)))
        if k == 3:
            bus.publish(keys.status("marine", 3), encode(StatusMsg(k, 3, False)))
    finish()
    rec.disconnect()
    assert logger.logged == [0, 1, 2]  # step 3 lacks agent 3's plan: it is not holding
    rows = read_rrd(tmp_path / "h.rrd")
    events = sorted((k, text) for k, r in rows["/events"] for text in r["TextLog:text"])
    assert (1, "vehicle 3 holding: its agent is gone; it flies its last plan, then holds") in events
    assert (3, "vehicle 3: its agent is back") in events
