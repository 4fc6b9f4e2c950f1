"""The Rerun logger: what it records, how a browser shows it, and that the fleet never
notices it: not when it starts late, not when it is killed, not when fed bad packets."""

from __future__ import annotations

import base64
import http.client
import io
import json
import os
import queue
import re
import shutil
import signal
import socket
import struct
import subprocess
import threading
import time
import warnings
from pathlib import Path

import msgpack
import numpy as np
from PIL import Image
from rerun.chunk import RrdReader

from net import keys
from net.bus import MemoryBus, MemoryHub, ZenohBus
from net.codec import encode
from net.messages import AdmmMsg, CmdMsg, MetricsMsg, StateMsg
from sim.fleet.inprocess import run_shells
from sim.fleet.netcfg import zenoh_config
from sim.plant.core import PlantCore
from sim.scenario import load
from sim.watch.logger import FleetLogger, Sinks, open_recording
from tests.system_deps import unavailable
from tests.test_runtime import CLI, fleet_args, free_port_base

ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
N = 6
# Entities with a row per step, and in it one instance per vehicle, with their main
# component; the marine hands and the metrics come on top.
PER_VEHICLE = {
    "/plane/vehicles": "Arrows2D:origins",
    "/plane/desired": "Points2D:positions",
    "/plane/plans": "LineStrips2D:strips",
    "/errors/norm": "Scalars:scalars",
    "/errors/x": "Scalars:scalars",
    "/errors/y": "Scalars:scalars",
}
HANDS = {"/plane/hands": "Points2D:positions"}
METRICS = {
    f"/timing/{m}": "Scalars:scalars"
    for m in ("solve_ms", "barrier_ms", "bytes_sent", "cpu_ms", "truncated")
}
# Entities with a row per step and one instance in it.
PER_STEP = {
    "/plane/formation/desired": "LineStrips2D:strips",
    "/plane/formation/actual": "LineStrips2D:strips",
    "/consensus/spread": "Scalars:scalars",
}

Rows = dict[str, list[tuple[int, dict[str, list]]]]


def read_rrd(path: Path) -> Rows:
    """The temporal rows of a recording: entity -> [(step, {component: values})], with
    the row's sim_time in seconds under "sim_time"."""
    with warnings.catch_warnings():
        # A file whose writer was killed has no footer; rerun reads it all the same.
        warnings.simplefilter("ignore")
        chunks = RrdReader(path).stream().to_chunks()
    out: Rows = {}
    for c in chunks:
        if c.is_static:
            continue
        rb = c.to_record_batch()
        names = [n for n in rb.schema.names if ":" in n]
        columns = {n: rb.column(n).to_pylist() for n in names}
        times = rb.column("sim_time").to_pylist()
        rows = out.setdefault(c.entity_path, [])
        for j, k in enumerate(rb.column("step").to_pylist()):
            row = {n: columns[n][j] for n in names if columns[n][j] is not None}
            rows.append((k, row | {"sim_time": times[j].total_seconds()}))
    return out


def by_step(rows: list[tuple[int, dict[str, list]]], component: str) -> dict[int, list]:
    out: dict[int, list] = {}
    for k, row in rows:
        assert k not in out, f"step {k} logged twice"
        out[k] = row[component]
    return out


def at_steps(rows: Rows, entity: str, component: str, steps: int) -> np.ndarray:
    values = by_step(rows[entity], component)
    assert sorted(values) == list(range(steps)), entity
    return np.array([values[k] for k in range(steps)], float)


def test_launch_with_save_records_every_step_of_every_vehicle(tmp_path: Path) -> None:
    port = free_port_base(8)
    out, rrd, steps = tmp_path / "run", tmp_path / "run.rrd", 30
    res = subprocess.run(
        [
            *CLI,
            "launch",
            *fleet_args(port, steps, "--lockstep", "--out", str(out), "--save", str(rrd)),
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert re.search(r"started logger=\d+, plant=\d+", res.stdout)
    assert f"logger: {steps} steps logged, steps 0 .. {steps - 1}" in res.stdout
    rows = read_rrd(rrd)
    for entity, component in (PER_VEHICLE | HANDS | METRICS).items():
        assert at_steps(rows, entity, component, steps).shape[:2] == (steps, N), entity
    for entity, component in PER_STEP.items():
        assert at_steps(rows, entity, component, steps).shape[:2] == (steps, 1), entity
    plans = at_steps(rows, "/plane/plans", "LineStrips2D:strips", steps)
    assert plans.shape == (steps, N, 51, 2)

    scn = load("marine")
    ts = np.load(out / "timeseries.npz")
    sample = slice(None, steps * scn.substeps, scn.substeps)  # sample k * n_sub is t_k
    err = at_steps(rows, "/errors/norm", "Scalars:scalars", steps)
    assert np.abs(err - ts["path_error"][sample]).max() <= 1e-9
    e = ts["q"][sample] - ts["q_d"][sample]
    assert np.abs(at_steps(rows, "/errors/x", "Scalars:scalars", steps) - e[..., 0]).max() <= 1e-9
    assert np.abs(at_steps(rows, "/errors/y", "Scalars:scalars", steps) - e[..., 1]).max() <= 1e-9
    assert all(r["sim_time"] == k * scn.horizon.dt for k, r in rows["/errors/norm"])
    s = ts["s"][sample]
    spread = at_steps(rows, "/consensus/spread", "Scalars:scalars", steps)[:, 0]
    assert np.abs(spread - (s.max(axis=1) - s.min(axis=1))).max() <= 1e-9
    # The closest two controlled points of each step, and the segment drawn between them.
    q = ts["q"][sample]
    gaps = np.linalg.norm(q[:, :, None] - q[:, None], axis=-1) + np.diag(np.full(N, np.inf))
    closest = at_steps(rows, "/safety/closest", "Scalars:scalars", steps)[:, 0]
    assert np.abs(closest - gaps.min(axis=(1, 2))).max() <= 1e-9
    pair = at_steps(rows, "/plane/closest", "LineStrips2D:strips", steps)[:, 0]
    assert np.abs(np.linalg.norm(pair[:, 0] - pair[:, 1], axis=-1) - closest).max() <= 1e-4
    # Positions travel as float32.
    hands = at_steps(rows, "/plane/hands", "Points2D:positions", steps)
    assert np.abs(hands - ts["q"][sample]).max() <= 1e-4
    q_d = at_steps(rows, "/plane/desired", "Points2D:positions", steps)
    assert np.abs(q_d - ts["q_d"][sample]).max() <= 1e-4
    # A marine plan starts at the hand: its first coefficient is y(t_k).
    assert np.abs(plans[:, :, 0] - ts["q"][sample]).max() <= 1e-4

    solve = at_steps(rows, "/timing/solve_ms", "Scalars:scalars", steps)
    barrier = at_steps(rows, "/timing/barrier_ms", "Scalars:scalars", steps)
    sent = at_steps(rows, "/timing/bytes_sent", "Scalars:scalars", steps)
    cpu = at_steps(rows, "/timing/cpu_ms", "Scalars:scalars", steps)
    assert (solve > 0).all() and (barrier >= 0).all() and np.isfinite(barrier).all()
    # The process's CPU in a step holds its solve's.
    assert (cpu >= solve).all()
    # One packet to each of two neighbours per round; K_init rounds at step 0. Its send
    # stamp takes five bytes from 2**16 µs on (all but 65 ms of every 71.6 minutes).
    packet = len(encode(AdmmMsg(1, 0, 0, 1, np.zeros(13), sent=1 << 31)))
    assert (sent[1:] == 2 * packet).all() and (sent[0] == scn.admm.K_init * 2 * packet).all()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert RrdReader(rrd).blueprints(), "the recording carries its layout"


def test_an_in_process_run_of_the_unicycles_records_the_same(tmp_path: Path) -> None:
    scn = load("unicycle")
    steps = 20
    rec, _ = open_recording(scn, Sinks(save=tmp_path / "u.rrd"))
    logger = FleetLogger(scn, rec, steps * scn.horizon.dt)
    run_shells(scn, steps, tmp_path / "run", [logger.attach])
    rec.disconnect()
    assert logger.logged == list(range(steps))
    rows = read_rrd(tmp_path / "u.rrd")
    assert "/plane/hands" not in rows
    ts = np.load(tmp_path / "run" / "timeseries.npz")
    sample = slice(None, steps * scn.substeps, scn.substeps)
    err = at_steps(rows, "/errors/norm", "Scalars:scalars", steps)
    assert np.abs(err - ts["path_error"][sample]).max() <= 1e-9
    # A unicycle's plan starts where the robot is, in the world frame, and reaches far.
    plans = at_steps(rows, "/plane/plans", "LineStrips2D:strips", steps)
    assert np.abs(plans[:, :, 0] - ts["q"][sample]).max() <= 1e-4
    assert (np.linalg.norm(plans[:, :, -1] - plans[:, :, 0], axis=-1) > 10).all()


def memory_logger(rrd: Path, overrides: tuple[str, ...] = ()):
    """A marine logger recording to `rrd`, on an in-memory bus; returns it, the recording,
    a bus to publish on, the call that ends it, and the fleet's initial states."""
    scn = load("marine", overrides)
    rec, _ = open_recording(scn, Sinks(save=rrd))
    logger = FleetLogger(scn, rec, 10.0)
    hub = MemoryHub()
    finish = logger.attach(MemoryBus(hub))
    return logger, rec, MemoryBus(hub), finish, PlantCore(scn).initial_states()


def standing_plan(X: np.ndarray, k: int, i: int, fallback: bool = False, degree: int = 3):
    """cmd_i(k) of a vehicle that stays where it is."""
    y = np.repeat(X[i, :2, None], 13, axis=1)
    return CmdMsg(k, float(k), i, degree, 50.0, y, np.full(13, k), np.zeros(3), fallback)


def test_bad_packets_are_dropped_and_gaps_fallbacks_drops_reported(tmp_path: Path) -> None:
    logger, rec, bus, finish, X = memory_logger(tmp_path / "c.rrd")

    def states(k: int) -> None:
        for i in range(N):
            bus.publish(keys.state("marine", i), encode(StateMsg(k, float(k), i, X[i])))

    def plan(k: int, i: int, fallback: bool = False, degree: int = 3) -> None:
        bus.publish(keys.cmd("marine", i), encode(standing_plan(X, k, i, fallback, degree)))

    def metrics(k: int, dropped: int = 0) -> None:
        for i in range(N):
            msg = MetricsMsg(k, i, 1.0, 2.0, 0.5, 280, 0, dropped if i == 1 else 0, 2.5, 1.5, 0)
            bus.publish(keys.metrics("marine", i), encode(msg))

    bus.publish(keys.state("marine", 0), b"\xc1 not msgpack")
    bus.publish(keys.state("marine", 7), encode(StateMsg(0, 0.0, 7, X[0])))
    plan(0, 0, degree=2)
    states(0)
    for i in range(N):
        plan(0, i)
    metrics(0)
    states(1)
    for i in (0, 1, 2, 4, 5):  # agent 3's plan of step 1 never comes
        plan(1, i)
    metrics(1)
    states(2)
    for i in range(N):
        plan(2, i, fallback=i == 4)
    metrics(2, dropped=2)
    states(0)  # late, and harmless
    finish()
    rec.disconnect()
    assert logger.logged == [0, 2]
    assert {"malformed", "sender", "value"} <= set(logger.drops.snapshot())
    rows = read_rrd(tmp_path / "c.rrd")
    assert sorted(k for k, _ in rows["/errors/norm"]) == [0, 2]
    assert sorted(k for k, _ in rows["/timing/solve_ms"]) == [0, 1, 2]
    events = sorted((k, text) for k, r in rows["/events"] for text in r["TextLog:text"])
    assert events == [
        (1, "step 1 not logged: no plan 3"),
        (2, "agent 1: 2 packets dropped (2 in all)"),
        (2, "agent 4: solver failed, previous plan re-issued"),
    ]


def test_the_logger_shows_the_verdict_each_time_it_worsens(tmp_path: Path) -> None:
    """Vehicles that stand still fall ever further behind their slots: once the verdict
    judges (settle = 2 s here), the run is diverged at once, and that is an event."""
    logger, rec, bus, finish, X = memory_logger(tmp_path / "v.rrd", ("verdict.settle=2.0",))
    for k in range(5):
        for i in range(N):
            bus.publish(keys.state("marine", i), encode(StateMsg(k, float(k), i, X[i])))
            bus.publish(keys.cmd("marine", i), encode(standing_plan(X, k, i)))
    finish()
    rec.disconnect()
    assert logger.logged == [0, 1, 2, 3, 4]
    rows = read_rrd(tmp_path / "v.rrd")
    events = [(k, text) for k, r in rows["/events"] for text in r["TextLog:text"]]
    assert len(events) == 1, events
    k, text = events[0]
    assert k == 2 and text.startswith("run diverged: path error"), events
    assert logger.rows.verdict.status == "diverged"


def _period(output: str) -> tuple[float, float, int]:
    m = re.search(r"period median ([\d.]+) ms, wall ([\d.]+) s for (\d+) steps", output)
    assert m, output[-2000:]
    return float(m.group(1)), float(m.group(2)), int(m.group(3))


def _wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_a_late_logger_picks_up_and_a_killed_one_leaves_its_recording(tmp_path: Path) -> None:
    port = free_port_base(8)
    steps, speed = 80, 10.0  # 0.1 s of wall clock per step
    rrd = tmp_path / "late.rrd"
    mode = ("--realtime", "--speed", str(speed))
    launch = subprocess.Popen(
        [*CLI, "launch", *fleet_args(port, steps, *mode, "--out", str(tmp_path / "run"))],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    scn = load("marine", [f"network.port={port}"])
    bus = ZenohBus.open(zenoh_config(scn, None))
    newest = [-1]

    def on_state(key: str, payload: bytes) -> None:
        newest[0] = max(newest[0], msgpack.unpackb(payload)["k"])

    logger = None
    try:
        sub = bus.subscribe(keys.state("marine", 0), on_state)
        _wait(lambda: newest[0] >= 10, 90, "the run to be under way")
        logger = subprocess.Popen(
            [*CLI, "logger", *fleet_args(port, steps, *mode, "--save", str(rrd))],
            stdout=(tmp_path / "logger.log").open("w"),
            stderr=subprocess.STDOUT,
        )

        def logged() -> list[int]:
            try:
                return sorted(k for k, _ in read_rrd(rrd).get("/errors/norm", []))
            except (ValueError, RuntimeError):  # not there yet, or mid-write
                return []

        # What the recording already holds when the kill comes, read from the file itself:
        # how far the logger is behind the plant depends on the load, this does not.
        on_disk: list[int] = []

        def ten_on_disk() -> bool:
            on_disk[:] = logged()
            return len(on_disk) >= 10

        _wait(ten_on_disk, 30, "the logger to log 10 steps")
        at_kill = on_disk[-1]
        logger.kill()
        logger.wait()
        output, _ = launch.communicate(timeout=120)
        sub.undeclare()
    finally:
        bus.close()
        for p in (launch, logger):
            if p is not None and p.poll() is None:
                p.kill()
    assert launch.returncode == 0, output[-3000:]
    period, wall, n = _period(output)
    assert n == steps
    assert abs(period - 1e3 / speed) <= 0.05 * 1e3 / speed
    assert abs(wall - (steps - 1) / speed) <= 0.05 * (steps - 1) / speed
    rows = read_rrd(rrd)
    got = sorted(k for k, _ in rows["/errors/norm"])
    assert got[0] > 10, "it came late, and began with the next step it saw whole"
    assert got == list(range(got[0], got[-1] + 1)), "and missed none after that"
    # Nothing that was on disk before the kill is lost with it.
    assert at_kill >= 10 and got[-1] >= at_kill, (got[-1], at_kill)
    # A step goes out entity by entity, so the kill may cut the last one between two.
    for entity in PER_VEHICLE | HANDS | PER_STEP:
        ks = sorted(k for k, _ in rows[entity])
        assert ks == list(range(got[0], ks[-1] + 1)) and abs(ks[-1] - got[-1]) <= 1, entity


class DevTools:
    """Just enough of the Chrome DevTools protocol: one page, over one websocket."""

    def __init__(self, ws_url: str) -> None:
        host, port, path = re.fullmatch(r"ws://([^:/]+):(\d+)(/.*)", ws_url).groups()
        self._sock = socket.create_connection((host, int(port)), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        self._sock.sendall(
            f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        self._buf = b""
        head = self._until(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 101"), head
        self._id = 0

    @classmethod
    def page(cls, port: int, timeout: float) -> DevTools:
        deadline = time.monotonic() + timeout
        while True:
            try:
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
                conn.request("GET", "/json/list")
                targets = json.loads(conn.getresponse().read())
                pages = [t for t in targets if t["type"] == "page"]
                if pages:
                    return cls(pages[0]["webSocketDebuggerUrl"])
            except OSError:
                pass
            assert time.monotonic() < deadline, "chromium's DevTools did not come up"
            time.sleep(0.2)

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self._sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("DevTools closed the connection")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _until(self, marker: bytes) -> bytes:
        while marker not in self._buf:
            self._buf += self._sock.recv(4096)
        out, self._buf = self._buf.split(marker, 1)
        return out

    def _message(self) -> tuple[int, bytes]:
        data, opcode = b"", 0
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._read(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._read(8))
            opcode = opcode or b0 & 0x0F
            data += self._read(n)
            if b0 & 0x80:
                return opcode, data

    def call(self, method: str, **params) -> dict:
        self._id += 1
        msg = json.dumps({"id": self._id, "method": method, "params": params}).encode()
        n = len(msg)
        if n < 126:
            head = struct.pack(">BB", 0x81, 0x80 | n)
        else:
            head = struct.pack(">BBH", 0x81, 0x80 | 126, n)
        mask = os.urandom(4)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(msg))
        self._sock.sendall(head + mask + masked)
        while True:
            opcode, data = self._message()
            if opcode == 8:
                raise ConnectionError("DevTools closed the websocket")
            if opcode != 1:
                continue
            reply = json.loads(data)
            if reply.get("id") == self._id:
                assert "error" not in reply, reply
                return reply["result"]

    def close(self) -> None:
        self._sock.close()


# tab10, the vehicles' colours (sim.watch.logger), and the path's grey.
VEHICLE_RGB = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)]
VEHICLE_RGB.append((140, 86, 75))
PATH_RGB = (150, 150, 150)


def plane_pixels(png: bytes) -> dict[str, int]:
    """Pixels of each vehicle's colour and of the path in the plane view, the left 3/5
    of the viewer in its layout (sim.watch.blueprint), below the top bar, above the time bar."""
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w, _ = img.shape
    plane = img[int(0.08 * h) : int(0.85 * h), : int(0.55 * w)]

    def near(rgb: tuple[int, int, int]) -> int:
        return int((np.abs(plane - np.array(rgb)).max(axis=-1) <= 30).sum())

    counts = {f"vehicle {i}": near(rgb) for i, rgb in enumerate(VEHICLE_RGB)}
    counts["path"] = near(PATH_RGB)
    return counts


def shows_the_fleet(counts: dict[str, int]) -> bool:
    vehicles = sum(counts[f"vehicle {i}"] >= 40 for i in range(N))
    return vehicles == N and counts["path"] >= 300


def _lines(proc: subprocess.Popen) -> queue.Queue[str]:
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return lines


def test_the_web_viewer_shows_the_fleet_in_a_real_browser(tmp_path: Path) -> None:
    chromium = shutil.which("chromium")
    if chromium is None:
        unavailable(["chromium"], "this test needs a real browser, Debian's chromium")
    port = free_port_base(8)
    web = free_port_base(3)
    grpc, devtools = web + 1, web + 2
    steps, mode = 150, ("--realtime", "--speed", "5")
    web_args = ("--web", "--web-port", str(web), "--grpc-port", str(grpc))
    logger = subprocess.Popen(
        [*CLI, "logger", *fleet_args(port, steps, *mode, *web_args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    launch = browser = page = None
    counts: dict[str, int] = {}
    try:
        lines, url = _lines(logger), None
        deadline = time.monotonic() + 60
        while url is None:
            line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            if m := re.search(r"web viewer at (\S+)", line):
                url = m.group(1)
        assert url == (
            f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        )
        launch = subprocess.Popen(
            [*CLI, "launch", *fleet_args(port, steps, *mode)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        )
        browser = subprocess.Popen(
            [
                chromium,
                "--headless",
                "--no-sandbox",
                "--enable-unsafe-swiftshader",
                f"--remote-debugging-port={devtools}",
                f"--user-data-dir={tmp_path / 'chromium'}",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        page = DevTools.page(devtools, timeout=30)
        page.call(
            "Emulation.setDeviceMetricsOverride",
            width=1280,
            height=800,
            deviceScaleFactor=1,
            mobile=False,
        )
        page.call("Page.navigate", url=url)
        # The viewer compiles for 10-30 s on a software rasteriser before it draws.
        deadline = time.monotonic() + 60
        while True:
            time.sleep(2)
            png = base64.b64decode(page.call("Page.captureScreenshot", format="png")["data"])
            counts = plane_pixels(png)
            if shows_the_fleet(counts) or time.monotonic() > deadline:
                break
        ARTIFACTS.mkdir(exist_ok=True)
        (ARTIFACTS / "web_viewer.png").write_bytes(png)
    finally:
        if page is not None:
            page.close()
        for p in (browser, launch):
            if p is not None:
                p.terminate()
                p.wait(timeout=30)
        logger.send_signal(signal.SIGTERM)
        logger.wait(timeout=30)
    assert shows_the_fleet(counts), (counts, f"see {ARTIFACTS / 'web_viewer.png'}")
    assert logger.returncode == 0


def test_the_logger_draws_the_slots_of_a_live_mission_from_its_step(tmp_path: Path) -> None:
    from agents.formation import line_offsets, triangle_offsets
    from net.mission import MissionMsg
    from net.mission import encode as encode_mission

    logger, rec, bus, finish, X = memory_logger(tmp_path / "m.rrd")
    for k in range(2):
        for i in range(N):
            bus.publish(keys.state("marine", i), encode(StateMsg(k, float(k), i, X[i])))
            bus.publish(keys.cmd("marine", i), encode(standing_plan(X, k, i)))
    line = MissionMsg(5, {"shape": "line", "side": 8.0}, 0.0)
    late = MissionMsg(1, {"shape": "line", "side": 4.0}, 0.0)  # step 1 is logged
    for payload in (encode_mission(line), encode_mission(late), b"\xc1 not msgpack"):
        bus.publish(keys.mission("marine"), payload)
    finish()
    rec.disconnect()
    plan = logger.rows.fleet.schedule
    assert plan.times == (0.0, 5.0)
    assert np.array_equal(plan.at(4.0), triangle_offsets(20.0, N))
    assert np.array_equal(plan.at(5.0), line_offsets(8.0, N))
    assert logger.drops.snapshot().get("malformed") == 1


def test_the_logger_draws_the_active_half_planes_and_a_mission_path(tmp_path: Path) -> None:
    """The separation's half-planes that bind a plan (agents.separation, the agents' own
    function over the plans the logger hears), and a [[mission]] path from its step."""
    path = 'mission=[{at=8.0, path={kind="line", params={start=[0.0, 0.0], heading=0.0}}}]'
    scn = load("marine", ["safety.separation=2.2", path])
    steps = 12
    rec, _ = open_recording(scn, Sinks(save=tmp_path / "s.rrd"))
    logger = FleetLogger(scn, rec, steps * scn.horizon.dt)
    run_shells(scn, steps, tmp_path / "run", [logger.attach])
    rec.disconnect()
    assert logger.logged == list(range(steps))
    rows = read_rrd(tmp_path / "s.rrd")
    drawn = by_step(rows["/plane/constraints"], "LineStrips2D:strips")
    assert sorted(drawn) == list(range(steps))
    # The crowded start binds the plans (docs/design.md, "Separation"): segments of 2 points.
    assert sum(len(v) for v in drawn.values()) > 0
    assert all(np.shape(seg) == (2, 2) for v in drawn.values() for seg in v)
    (k, row), *_ = rows["/plane/mission_path"]
    assert k == 8
    line = np.array(row["LineStrips2D:strips"][0])
    assert np.allclose(line[:, 1], 0.0) and line[0, 0] == 0.0
