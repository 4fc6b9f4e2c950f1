"""Live mission changes (`flotilla mission`, net.mission) on a real-time fleet over Zenoh:
every process applies each change at the announced step, the separation holds while the
fleet regroups, and each formation is reached; a malformed change is dropped and counted."""

from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path

import numpy as np

from net import keys
from net.bus import ZenohBus
from net.membership import Membership
from sim.fleet.netcfg import zenoh_config
from sim.scenario import load
from tests.test_runtime import CLI, free_port_base

SEPARATION = 2.2
APPLIED = re.compile(r"(agent \d|plant): mission applied from step (\d+)")


def mission(port: int, *args: str) -> int:
    """`flotilla mission marine ...`; the step it announced."""
    cmd = [*CLI, "mission", "marine", "--set", f"network.port={port}", "--timeout", "60", *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert done.returncode == 0, done.stderr
    return int(re.search(r"from step (\d+)", done.stdout).group(1))


def launch_marine(tmp_path: Path, port: int, duration: float) -> tuple[subprocess.Popen, Path]:
    """A real-time marine fleet with the separation, ten steps a second, writing its
    outputs to tmp_path/run; the launch and its log."""
    args = ["marine", "--set", f"network.port={port}", "--set", f"safety.separation={SEPARATION}"]
    args += ["--realtime", "--speed", "10", "--duration", f"{duration:g}"]
    log = tmp_path / "launch.log"
    launch = subprocess.Popen(
        [*CLI, "launch", *args, "--out", str(tmp_path / "run")],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
    )
    return launch, log


def applied(text: str) -> dict[int, set[str]]:
    """The processes that logged a mission applied, by the step they applied it from."""
    out: dict[int, set[str]] = {}
    for who, step in APPLIED.findall(text):
        out.setdefault(int(step), set()).add(who)
    return out


def closest(q: np.ndarray) -> float:
    """The least distance between two controlled points over the run."""
    gaps = np.linalg.norm(q[:, :, None] - q[:, None], axis=-1)
    gaps[:, np.arange(q.shape[1]), np.arange(q.shape[1])] = np.inf
    return float(gaps.min())


EVERYONE = {"plant", *(f"agent {i}" for i in range(6))}


def test_a_live_triangle_line_triangle_is_flown_by_every_process_at_the_same_step(
    tmp_path: Path,
) -> None:
    port = free_port_base(8)
    out = tmp_path / "run"
    launch, log = launch_marine(tmp_path, port, 260)
    try:
        scn = load("marine", [f"network.port={port}"])
        bus = ZenohBus.open(zenoh_config(scn, None))
        try:
            line = mission(port, "--formation", "line", "--side", "8", "--lead", "50")
            # A put goes only along this session's own links: to every agent, once it sees them.
            members = Membership(bus, keys.prefix("marine"))
            assert members.wait_for({f"agent/{i}" for i in range(6)}, 30)
            members.close()
            time.sleep(0.5)
            bus.publish(keys.mission("marine"), b"\xc1 not msgpack")
        finally:
            bus.close()
        time.sleep(7.5)  # 75 steps at ten a second: the line is reached before it changes
        triangle = mission(port, "--formation", "triangle")
        assert launch.wait(120) == 0, log.read_text()[-3000:]
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait()
    text = log.read_text()
    assert applied(text) == {line: EVERYONE, triangle: EVERYONE}, text[-3000:]
    assert triangle - line >= 60, (line, triangle)
    # Every agent (and the plant, whose packets come on other keys) dropped the garbage.
    assert len(re.findall(r"agent \d: dropped \{[^}]*'malformed': 1", text)) == 6, text[-3000:]

    summary = json.loads((out / "summary.json").read_text())
    assert [m["step"] for m in summary["missions"]] == [line, triangle]
    ts = np.load(out / "timeseries.npz")
    t, q, q_d = ts["t"], ts["q"], ts["q_d"]
    assert closest(q) >= SEPARATION - 0.01, closest(q)
    err = np.linalg.norm(q - q_d, axis=-1).max(axis=1)
    dt = scn.horizon.dt
    for step, end in ((line, triangle), (triangle, None)):
        after = (t >= step * dt) & (t < step * dt + 60.0)
        reached = t[after][err[after] <= 0.01]
        assert reached.size, (step, err[after].min())
        print(f"from step {step}: within 1 cm after {reached[0] - step * dt:.1f} s")
        if end is not None:
            assert reached[0] < end * dt
    print(f"min separation {closest(q):.3f} m")


def test_mission_says_in_one_line_when_no_fleet_answers_or_the_speed_cannot_change() -> None:
    port = free_port_base(8)
    base = [*CLI, "mission", "marine", "--set", f"network.port={port}", "--timeout", "1"]
    done = subprocess.run([*base, "--formation", "line"], capture_output=True, text=True)
    assert done.returncode == 3, done.stderr
    assert done.stderr.strip().splitlines() == [
        "flotilla: no fleet 'marine' answered within 1 s (is its plant running, and "
        "reachable over --connect?)"
    ]
    # marine has no [[mission]] speed: U_d is no parameter of its problem.
    done = subprocess.run([*base, "--speed", "0.5"], capture_output=True, text=True)
    assert done.returncode == 2 and "U_d is a parameter" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_a_live_path_change_is_flown_by_every_process_from_the_same_step(tmp_path: Path) -> None:
    """`flotilla mission --path line --path-params {...}`: every agent and the plant fly
    the new path from the announced step, from its start (s = 0 on it), and the fleet
    forms on it while the separation holds."""
    port = free_port_base(8)
    out = tmp_path / "run"
    launch, log = launch_marine(tmp_path, port, 220)
    # At the sine's crest, ahead of the fleet (which is 10 to 20 m short of it at the
    # change): it flies on to the line's start.
    params = "{start = [60.0, 14.27], heading = 0.0}"
    try:
        step = mission(port, "--path", "line", "--path-params", params, "--lead", "40")
        assert launch.wait(120) == 0, log.read_text()[-3000:]
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait()
    text = log.read_text()
    assert applied(text) == {step: EVERYONE}, text[-3000:]
    assert "isolates" not in text, text[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    (m,) = summary["missions"]
    assert m["step"] == step
    assert m["path"] == {"kind": "line", "params": {"start": [60.0, 14.27], "heading": 0.0}}
    ts = np.load(out / "timeseries.npz")
    t, q, q_d, s = ts["t"], ts["q"], ts["q_d"], ts["s"]
    at = step * load("marine").horizon.dt
    after = t >= at
    # s restarts on the new path, and the slots are on it: the line y = 14.27 from x = 60.
    assert np.abs(s[after][0]).max() < 0.5
    assert np.abs(q_d[after].mean(axis=1)[:, 1] - 14.27).max() < 1e-6
    assert (q_d[after].mean(axis=1)[:, 0] >= 60.0 - 1e-6).all()
    err = np.linalg.norm(q - q_d, axis=-1).max(axis=1)
    reached = t[after & (err <= 0.01)]
    assert reached.size and reached[0] - at <= 90.0, err[after].min()
    assert closest(q) >= SEPARATION - 0.01, closest(q)
    print(f"path from step {step}: within 1 cm after {reached[0] - at:.1f} s, {closest(q):.3f} m")
