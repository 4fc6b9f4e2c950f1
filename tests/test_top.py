"""`flotilla top` against real fleets: a launched one, and one whose agent is killed."""

from __future__ import annotations

import json
import queue
import subprocess
import threading
import time
from pathlib import Path

from tests.test_faults import Fleet
from tests.test_runtime import CLI, fleet_args, free_port_base

SPEED = 10.0  # marine: dt = 1 s, so 10 steps a second
PROCESSES = ["plant/0", *(f"agent/{i}" for i in range(6))]
FIELDS = {
    "up",
    "step",
    "rates",
    "neighbour_age_ms",
    "solve_ms",
    "barrier_ms",
    "cpu_ms_per_step",
    "rss_mb",
    "dropped",
    "truncated",
}


class TopReader:
    """`flotilla top --json` in the background, its objects as they come."""

    def __init__(self, port: int, *more: str) -> None:
        cmd = [*CLI, "top", "marine", "--set", f"network.port={port}", "--json", *more]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.objects: queue.Queue[tuple[float, dict]] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.objects.put((time.monotonic(), json.loads(line)))

    def until(self, ok, timeout: float) -> tuple[float, dict]:
        deadline = time.monotonic() + timeout
        while True:
            at, obj = self.objects.get(timeout=max(0.01, deadline - time.monotonic()))
            if ok(obj):
                return at, obj
            assert time.monotonic() < deadline, obj

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def run_top(*args: str, seconds: float) -> subprocess.CompletedProcess:
    """`flotilla top ... --json --seconds S`, its output captured."""
    cmd = [*CLI, "top", *args, "--json", "--seconds", str(seconds)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def rows(obj: dict) -> dict[str, dict]:
    return {r["name"]: r for r in obj["processes"]}


def reporting(obj: dict) -> bool:
    """Every process is up and its report covers a whole window of steady running."""
    r = rows(obj)
    return all(r[n]["up"] and r[n].get("step") is not None and r[n]["step"] > 60 for n in PROCESSES)


def test_top_shows_every_process_of_a_launched_fleet_at_its_step_rate(tmp_path: Path) -> None:
    port = free_port_base(8)
    args = fleet_args(port, 200.0, "--realtime", "--speed", str(SPEED), "--out", str(tmp_path))
    log = tmp_path / "launch.log"
    launch = subprocess.Popen(
        [*CLI, "launch", *args], stdout=log.open("w"), stderr=subprocess.STDOUT
    )
    try:
        # Once the fleet has run for a while: the rates cover the last 5 s.
        watch = TopReader(port)
        try:
            watch.until(reporting, timeout=90)
        finally:
            watch.stop()
        done = run_top("marine", "--set", f"network.port={port}", seconds=5)
    finally:
        launch.terminate()
        launch.wait(30)
    assert done.returncode == 0, done.stderr + log.read_text()[-3000:]
    objects = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(objects) >= 4, done.stdout
    for obj in objects:
        r = rows(obj)
        assert set(PROCESSES) <= r.keys(), r.keys()
        for name in PROCESSES:
            assert r[name]["up"], r[name]
            assert r[name].keys() >= FIELDS, (name, r[name])
        step_hz = obj["step_rate_hz"]
        assert abs(step_hz - SPEED) <= 0.05 * SPEED, obj
        # One state per vehicle and step from the plant; one command and one packet per
        # neighbour a step from each agent.
        assert abs(r["plant/0"]["rates"]["state"]["hz"] - step_hz) <= 0.05 * step_hz
        assert r["plant/0"]["rates"]["state"]["keys"] == 6
        for i in range(6):
            a = r[f"agent/{i}"]
            for kind in ("cmd", "admm"):
                assert abs(a["rates"][kind]["hz"] - step_hz) <= 0.05 * step_hz, (i, kind, a)
            assert a["rates"]["admm"]["keys"] == 2  # a ring
            assert a["rates"]["cmd"]["bytes_per_s"] > 0
            assert len(a["neighbour_age_ms"]) == 2
            # A neighbour's packet comes every step (100 ms of wall clock).
            assert all(age < 1000 for age in a["neighbour_age_ms"].values()), a
            assert 0 < a["solve_ms"]["p50"] <= a["solve_ms"]["p99"]
            assert a["cpu_ms_per_step"] > 0 and a["rss_mb"] > 10


def test_top_shows_a_killed_agent_down_within_two_seconds(tmp_path: Path) -> None:
    port = free_port_base(8)
    fleet = Fleet(tmp_path, port, 200.0)
    watch = TopReader(port, "--interval", "0.5")
    try:
        fleet.start_all()
        watch.until(reporting, timeout=90)
        fleet.kill("agent 3")
        killed = time.monotonic()
        at, obj = watch.until(lambda o: not rows(o)["agent/3"]["up"], timeout=10)
        assert at - killed <= 2.0, obj
        r = rows(obj)
        assert all(r[n]["up"] for n in PROCESSES if n != "agent/3"), r
    finally:
        watch.stop()
        fleet.stop()
