"""The NSB controller as one process over Zenoh (agents.nsb_process, `flotilla nsb`),
started by `flotilla launch` where `controller.kind = "nsb"`."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from agents.node_options import NodeOptions
from agents.nsb_process import NsbNode
from agents.roster import Roster, release_the_dead
from net import keys
from net.barrier import NeighbourBarrier
from net.bus import MemoryBus, MemoryHub, ZenohBus
from net.codec import encode
from net.membership import Membership
from net.messages import StateMsg
from sim.cli import main
from sim.fleet.netcfg import agent_timing, zenoh_config
from sim.fleet.nsb import make_nsb, simulate_nsb
from sim.fleet.roles import commanders
from sim.scenario import load
from sim.watch.output import write_run
from sim.watch.top import Top
from tests.test_faults import fleet_and_watch, kill_in_lockstep
from tests.test_runtime import StateSteps, free_port_base

CLI = [sys.executable, "-m", "sim.cli"]
NSB = "controller.kind=nsb"
NEIGHBOURS = "controller.estimate=neighbours"


def launch_nsb(overrides: list[str], steps: int, out: Path) -> tuple[str, dict]:
    """Launch `steps` steps of marine (dt = 1 s) under NSB in lockstep with `overrides`;
    its q must equal the in-process reference run's. Returns the launcher's output and
    the launched run's summary."""
    args = ["marine", "--duration", str(steps), "--lockstep", "--out", str(out / "run")]
    for o in [NSB, *overrides]:
        args += ["--set", o]
    res = subprocess.run([*CLI, "launch", *args], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    scn = load("marine", [NSB, *overrides])
    write_run(scn, simulate_nsb(scn, steps * scn.horizon.dt), out / "ref")
    q = np.load(out / "run" / "timeseries.npz")["q"]
    q_ref = np.load(out / "ref" / "timeseries.npz")["q"]
    assert q.shape == q_ref.shape == (steps * 20, 6, 2)
    assert np.abs(q - q_ref).max() <= 1e-9
    return res.stdout, json.loads((out / "run" / "summary.json").read_text())


def test_launch_runs_the_nsb_process_and_reproduces_the_in_process_run(tmp_path: Path) -> None:
    port = free_port_base(2)
    stdout, summary = launch_nsb([f"network.port={port}"], 120, tmp_path)
    started = re.search(r"started (.*)", stdout).group(1)
    pids = {int(p) for p in re.findall(r"=(\d+)", started)}
    assert "nsb=" in started and "agent" not in started
    assert len(pids) == 2 and os.getpid() not in pids  # the plant and the NSB process
    assert "all 2 processes ready" in stdout
    # Formed within a minute, as in process (docs/compare/marine: 24 s).
    assert summary["fleet"]["max_path_error_after_60s"] < 1.0
    assert summary["fleet"]["fallbacks"] == 0


def test_launch_runs_the_distributed_nsb_as_agents_and_reproduces_the_in_process_run(
    tmp_path: Path,
) -> None:
    # One agent per vehicle, each with its own state only, its neighbours' points and s
    # over the bus (estimate/<i>/<j>): the in-process run's numbers (the measured
    # difference is 0).
    port = free_port_base(7)
    stdout, summary = launch_nsb([f"network.port={port}", NEIGHBOURS], 120, tmp_path)
    started = re.search(r"started (.*)", stdout).group(1)
    assert "nsb=" not in started and all(f"agent {i}=" in started for i in range(6))
    assert "all 7 processes ready" in stdout
    assert "agent 3: ready (NSB), neighbours [2, 4]" in stdout
    fleet = summary["fleet"]
    # Measured: 0.60 m and 0.064 m, as in process.
    assert fleet["max_path_error_after_60s"] < 1.0
    assert fleet["max_consensus_spread_after_60s"] < 0.1
    assert fleet["fallbacks"] == 0


def test_the_distributed_nsb_goes_on_without_a_killed_agent(tmp_path: Path) -> None:
    # Its neighbours stop waiting for it in the step under way (lockstep), and estimate
    # the barycenter and move their s without it from then on; its vehicle holds. A
    # neighbour that waited for it would wait the lockstep timeout, 60 s here, a step.
    with fleet_and_watch(tmp_path, 100.0, lockstep=True) as (fleet, watch):
        fleet.args += ["--set", NSB, "--set", NEIGHBOURS, "--set", "network.lockstep_timeout=60"]
        status, rest = kill_in_lockstep(fleet, watch)
    text = fleet.succeeded(status)
    for j in (2, 4):
        assert f"agent {j}: neighbour 3 is gone; going on without it" in text, text
    assert "agent 3 is gone; vehicle 3 flies its last plan" in text, text
    print(f"the last 60 steps after the kill: {rest:.1f} s")
    assert rest < 45.0  # measured 8.4 s, and 16.8 s on a loaded machine
    ts = np.load(fleet.out / "timeseries.npz")
    late = ts["t"] >= 70.0
    others = np.delete(ts["path_error"][late], 3, axis=1).max()
    print(f"max path error of the others after 70 s: {others:.3f} m")
    assert others < 1.0


def test_the_nsb_process_and_the_agents_refuse_the_other_controller(tmp_path: Path) -> None:
    res = subprocess.run([*CLI, "nsb", "marine"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "controller.kind = 'mpc'" in res.stderr
    res = subprocess.run(
        [*CLI, "agent", "marine", "--id", "0", "--set", NSB],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "flotilla nsb" in res.stderr
    res = subprocess.run(
        [*CLI, "nsb", "marine", "--set", NSB, "--set", NEIGHBOURS],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "flotilla agent --id I" in res.stderr


def test_every_vehicle_holds_when_the_nsb_process_is_gone() -> None:
    # The plant's roster and barrier take vehicle i's commands from the NSB process:
    # its token stands for all of them.
    scn = load("marine", [NSB])
    sources = commanders(scn)
    assert set(sources.values()) == {keys.member("nsb", 0)}
    hub = MemoryHub()
    nsb = MemoryBus(hub)
    nsb.declare_alive(keys.alive("f", "nsb", 0))
    watcher = MemoryBus(hub)
    roster = Roster(Membership(watcher, keys.prefix("f")), "agent", list(range(6)), 3, sources)
    barrier: NeighbourBarrier[int] = NeighbourBarrier(list(range(6)), 30.0)
    release_the_dead(watcher, "f", barrier, sources)
    assert roster.update() is None and roster.active == set(range(6))
    nsb.close()
    change = roster.update()
    assert change is not None and change.gone == frozenset(range(6))
    assert barrier.wait(0, 0) == {}  # at once: nobody is waited for any more


def test_the_nsb_process_counts_bad_states_and_goes_on() -> None:
    scn = load("marine", [NSB])
    hub = MemoryHub()
    options = NodeOptions(
        MemoryBus(hub), "marine", 5, 0.0, scn.state_size, agent_timing(scn, False)
    )
    node = NsbNode(make_nsb(scn), options)
    x = np.zeros(scn.state_size)
    node._on_state(keys.state("marine", 0), b"\x93not msgpack")
    node._on_state(keys.state("marine", 7), encode(StateMsg(0, 0.0, 7, x)))  # no vehicle 7
    node._on_state(keys.state("marine", 1), encode(StateMsg(0, 0.0, 0, x)))  # 0's, on 1's key
    node._on_state(keys.state("marine", 2), encode(StateMsg(0, 0.0, 2, x)))
    assert node.drops.total() == 3
    assert node.drops.snapshot()["stranger"] == 1
    assert node.inboxes[2].take(-1, newest=True).vehicle == 2


def test_top_shows_the_nsb_process_in_place_of_the_agents() -> None:
    assert Top(load("marine", [NSB]), MemoryBus(MemoryHub())).names(set()) == ["plant/0", "nsb/0"]
    assert len(Top(load("marine"), MemoryBus(MemoryHub())).names(set())) == 7


def test_a_dead_nsb_process_leaves_every_vehicle_holding(tmp_path: Path) -> None:
    port = free_port_base(2)
    args = ["marine", "--set", NSB, "--set", f"network.port={port}", "--realtime"]
    args += ["--speed", "10", "--duration", "60"]
    plant = subprocess.Popen(
        [*CLI, "plant", *args, "--out", str(tmp_path / "run")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    nsb = subprocess.Popen(
        [*CLI, "nsb", *args], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT
    )
    try:
        bus = ZenohBus.open(zenoh_config(load("marine", [NSB, f"network.port={port}"]), None))
        try:
            assert StateSteps(bus).reached(10, 60), "the run did not get going"
        finally:
            bus.close()
        nsb.kill()
        out, _ = plant.communicate(timeout=60)
    finally:
        for p in (plant, nsb):
            if p.poll() is None:
                p.kill()
    assert plant.returncode == 0, out[-3000:]
    assert "plant: nsb 0 is gone; vehicle 5 flies its last plan, then holds" in out
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "degraded" and "holding" in summary["verdict"]["rule"]


def test_compose_and_netns_refuse_the_nsb_process_but_lay_out_distributed_agents(
    capsys,
) -> None:
    for command in ("compose", "netns"):
        assert main([command, "marine", "--set", NSB]) == 2
        assert f"`flotilla {command}` starts the plant and agents only" in capsys.readouterr().err
    assert main(["compose", "marine", "--set", NSB, "--set", NEIGHBOURS]) == 0
    services = capsys.readouterr().out
    assert services.count('command: ["agent", "marine"') == 6 and '["nsb"' not in services
