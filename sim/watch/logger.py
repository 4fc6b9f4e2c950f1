"""`flotilla logger`: a watcher of one fleet that records its run in Rerun.

The logger only subscribes (to `state/*`, `cmd/*`, `metrics/*`, `status/*` and
`mission`, not to the ADMM traffic: the plans it draws are the commands the plant
flies) and declares `alive/logger/0`, for which nobody waits, so it can come and go
without the fleet noticing. The bus callbacks only queue the raw packets: the fleet's
publishers block on congestion, so a callback that waited for a viewer or a disk would
slow the run. One worker thread decodes, assembles and logs.

A step is logged once the states of step k and the plans issued at step k of every
vehicle are in; a logger that starts late begins with the first step it sees whole.
Metrics are logged at their own step when every agent's have come. Each kind of row
is one entity with one instance per vehicle, and rows go out as columns every 0.1 s:
a dozen calls for many steps keep the logger's share of a busy machine small.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import queue
import socket
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from urllib.parse import quote

import casadi as ca
import numpy as np
import rerun as rr
import zenoh
from matplotlib import colormaps

from agents.command import command_basis
from agents.config import ObstacleConfig
from agents.flat import Frame
from agents.mission import changes_speed, live, schedule
from agents.problem import make_flat
from agents.process import msg_to_plan
from agents.separation import Separation, slots
from net import keys
from net.bus import Bus, Subscription, Token, ZenohBus
from net.codec import Decoder, receive
from net.drops import DropCounter
from net.health import Health
from net.messages import CmdMsg, MetricsMsg, StateMsg, StatusMsg
from net.mission import MissionMsg, MissionQueue
from net.session import ZenohConfig
from sim.fleet.initial import starting_plans
from sim.fleet.runner import Fleet
from sim.preflight import StartupError
from sim.scenario import Scenario
from sim.vehicles import plant_vehicle
from sim.watch.blueprint import blueprint
from sim.watch.separation import distances
from sim.watch.summary import desired
from sim.watch.verdict import Monitor

log = logging.getLogger("flotilla.logger")

# Points of a plan drawn over its horizon.
_PLAN_POINTS = 51
# Path samples per metre of arc length.
_PATH_DENSITY = 2.0
# Steps kept waiting for missing pieces; older ones can no longer complete in practice.
_MAX_PENDING = 64
_METRICS_SLACK = 4  # steps
# After the plant has gone, the last metrics may still be on their way from the agents.
_QUIET_S, _QUIET_MAX_S = 0.3, 3.0
# Rows wait at most this long (s) before they are logged and flushed: what a killed
# logger can lose, and the delay a live viewer shows.
_SEND_S = 0.1
# m: a half-plane this close to its plan's hull is drawn as active.
_ACTIVE = 0.01
_METRICS = ("solve_ms", "barrier_ms", "bytes_sent", "cpu_ms", "truncated")


@dataclass(frozen=True)
class Sinks:
    """Where the recording goes; any combination, at least one."""

    web: bool = False
    spawn: bool = False
    viewer: str | None = None  # a running viewer's gRPC URL
    save: Path | None = None
    web_port: int = 9090
    grpc_port: int = 9877  # not 9876, where a spawned native viewer listens
    # Where the web viewer's data stream listens. It has no authentication: loopback
    # unless asked (in a container, 0.0.0.0 behind a published port), never otherwise
    # in secure mode (`loopback_only`).
    bind: str = "127.0.0.1"

    def any(self) -> bool:
        return self.web or self.spawn or self.viewer is not None or self.save is not None


def open_bus(cfg: ZenohConfig) -> ZenohBus:
    """The session of `cfg`, retrying connections every 0.1-0.5 s instead of zenoh's
    1-4 s: a logger is often started before the fleet, and one retry late it would miss
    the first seconds of a run."""
    conf = cfg.to_json()
    conf["connect"]["retry"] = {
        "period_init_ms": 100,
        "period_max_ms": 500,
        "period_increase_factor": 1.5,
    }
    return ZenohBus(zenoh.open(zenoh.Config.from_json5(json.dumps(conf))))


def check_ports(sinks: Sinks, launched: bool = False) -> None:
    """rerun only logs a gRPC port it cannot bind, and the viewer would stay empty: say
    so before anything starts. `launched`: the logger `flotilla launch` starts, which
    takes no port flags."""
    if not sinks.web:
        return
    for port, flag in ((sinks.grpc_port, "--grpc-port"), (sinks.web_port, "--web-port")):
        with socket.socket() as s:
            try:
                s.bind((sinks.bind, port))
            except OSError as e:
                fix = f"change {flag}"
                if launched:
                    fix = f"free it, or start `flotilla logger SCENARIO --web {flag} PORT` apart"
                raise StartupError(
                    f"the logger's {flag} {port} on {sinks.bind}: {e.strerror}", fix
                ) from None


def loopback(host: str) -> bool:
    """Whether `host` is an address only this machine reaches."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def open_recording(scn: Scenario, sinks: Sinks) -> tuple[rr.RecordingStream, str | None]:
    """A recording streaming to `sinks`, with the fleet's layout; returns it and, with
    `web`, the URL of a web viewer that opens already connected to it."""
    rec = rr.RecordingStream("flotilla", recording_id=f"{scn.run.name}-{uuid.uuid4().hex[:12]}")
    out: list = []
    url = None
    if sinks.save is not None:
        sinks.save.parent.mkdir(parents=True, exist_ok=True)
        out.append(rr.FileSink(sinks.save))
    if sinks.viewer is not None:
        out.append(rr.GrpcSink(sinks.viewer))
    if sinks.spawn:
        # The native viewer listens on rerun's default port, 9876.
        rr.spawn(connect=False)
        out.append(rr.GrpcSink())
    if sinks.web:
        # The web viewer's own server (the page, not the data) binds where rerun puts it.
        check_ports(sinks)
        out.append(rr.GrpcServerSink(sinks.bind, sinks.grpc_port))
    rec.set_sinks(*out, default_blueprint=blueprint(scn.n_q))
    if sinks.web:
        grpc = f"rerun+http://127.0.0.1:{sinks.grpc_port}/proxy"
        rr.serve_web_viewer(web_port=sinks.web_port, open_browser=False, connect_to=grpc)
        url = f"http://127.0.0.1:{sinks.web_port}/?url={quote(grpc, safe='')}"
    rec.send_recording_name(f"{scn.run.name}: {scn.vehicles} vehicles")
    return rec, url


def _colours(n: int) -> np.ndarray:
    """The vehicles' colours, the same as in the PNG figures (sim.watch.figures)."""
    tab10 = colormaps["tab10"]
    return np.array([[round(255 * c) for c in tab10(i % 10)] for i in range(n)], np.uint8)


class _PlanPoints:
    """The planned controlled-point trajectory of a plan over [0, T], in the world.

    The vehicle's flat model on the command's basis gives the position (agents.flat);
    its CasADi graph is built once, here, before any thread runs (graphs are not
    thread-safe), and only evaluated per plan."""

    def __init__(self, scn: Scenario) -> None:
        h = scn.horizon
        tau = np.linspace(0.0, h.T, _PLAN_POINTS)
        cfg = scn.controller
        basis = command_basis(h, scn.run.vehicle)
        flat = cfg.kind.flat(basis, cfg.model)
        Y = ca.SX.sym("Y", basis.n, cfg.n_q)
        self._position = ca.Function("plan_position", [Y], [flat.position_at(tau)(Y)])

    def __call__(self, msg: CmdMsg) -> np.ndarray:
        local = np.asarray(self._position(msg.y.T))
        return Frame.from_wire(msg.frame).to_world(local)


class StepLogger:
    """Rerun rows of one fleet: the static scene once, then one step at a time."""

    def __init__(self, scn: Scenario, rec: rr.RecordingStream, duration: float) -> None:
        self.scn, self.rec = scn, rec
        self.N = scn.vehicles
        self.dt = scn.horizon.dt
        self.vehicle = plant_vehicle(scn)
        self.n_q = scn.n_q
        self.fleet = Fleet(scn)
        h = scn.horizon
        self.basis = command_basis(h, scn.run.vehicle)  # the spline the plans carry
        self.plan_points = _PlanPoints(scn)
        # The scene: a plane with y up for 2-D fleets, a space with z up for 3-D ones.
        self._root = "plane" if self.n_q == 2 else "space"
        self._points, self._strips, self._arrows = (
            (rr.Points2D, rr.LineStrips2D, rr.Arrows2D)
            if self.n_q == 2
            else (rr.Points3D, rr.LineStrips3D, rr.Arrows3D)
        )
        self._axes = "xyz"[: self.n_q]
        self._marked = self.vehicle.marked
        offs = self.fleet.offsets
        rel = offs - offs.mean(axis=0)
        # The formation's outline: offsets in order of their angle about the barycentre.
        order = np.lexsort((np.hypot(*rel.T), np.arctan2(rel[:, 1], rel[:, 0])))
        self._outline = np.append(order, order[0])
        size = float(np.ptp(offs, axis=0).max()) if self.N > 1 else 1.0
        self._arrow = 0.25 * max(size, 1.0)
        self._steps: list[int] = []
        self._rows: defaultdict[str, list] = defaultdict(list)
        self._metric_steps: list[int] = []
        self._metric_rows: defaultdict[str, list] = defaultdict(list)
        self.verdict = Monitor(scn.verdict, self.N)
        # The active half-planes (agents.separation), drawn in the plane from the plans of
        # the step before, as every agent drew its own, with the agents' own function.
        cfg = scn.controller
        self.separation = (
            Separation(make_flat(cfg), cfg, slots(cfg)) if slots(cfg) and self.n_q == 2 else None
        )
        self._previous = starting_plans(scn) if self.separation else {}
        self._duration = duration
        self._static(duration)
        for m in scn.mission:  # the scheduled paths (live ones: FleetLogger._on_mission)
            if m.path:
                self.new_path(round(m.at / self.dt))

    def _static(self, duration: float) -> None:
        rec, N = self.rec, self.N
        s0 = self.scn.run.s_init
        s = np.linspace(
            s0 - 50.0,
            s0 + self.scn.cost.U_d * duration + 100.0,
            max(2, round((self.scn.cost.U_d * duration + 150.0) * _PATH_DENSITY)),
        )
        colours = _colours(N)
        names = [f"vehicle {i}" for i in range(N)]
        labels = [str(i) for i in range(N)]
        root, Points, Strips, Arrows = self._root, self._points, self._strips, self._arrows
        if self.n_q == 2:
            # y up, as in the paper's figures and plane.png (a 2D view draws y down).
            rec.log(root, rr.Transform3D(mat3x3=np.diag([1.0, -1.0, 1.0])), static=True)
        else:
            rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            f"{root}/path",
            Strips([self.fleet.path.position(s)], colors=[[150, 150, 150]]),
            static=True,
        )
        dot = rr.components.Radius.ui_points(5.0)
        rec.log(
            f"{root}/vehicles",
            Arrows.from_fields(colors=colours, labels=labels, radii=[0.4]),
            static=True,
        )
        if self._marked:
            rec.log(f"{root}/hands", Points.from_fields(colors=colours, radii=dot), static=True)
        rec.log(
            f"{root}/desired",
            Points.from_fields(
                colors=colours // 2 + 127, radii=rr.components.Radius.ui_points(3.0)
            ),
            static=True,
        )
        rec.log(f"{root}/plans", Strips.from_fields(colors=colours), static=True)
        for name, colour in (("desired", [110, 140, 200]), ("actual", [30, 30, 30])):
            rec.log(f"{root}/formation/{name}", Strips.from_fields(colors=[colour]), static=True)
        errors = ("errors/norm", *(f"errors/{a}" for a in self._axes))
        for entity in (*errors, *(f"timing/{m}" for m in _METRICS)):
            rec.log(entity, rr.SeriesLines(colors=colours, names=names), static=True)
        rec.log("consensus/spread", rr.SeriesLines(names=["max s − min s"]), static=True)
        # The closest two controlled points, drawn between them in the plane, and the
        # separation asked for (agents.separation); the obstacles (agents.obstacles).
        red = [[220, 60, 60]]
        rec.log(f"{root}/closest", Strips.from_fields(colors=red), static=True)
        rec.log("safety/closest", rr.SeriesLines(names=["closest pair"]), static=True)
        if self.scn.safety.separation:
            rec.log(
                "safety/separation", rr.SeriesLines(colors=red, names=["separation"]), static=True
            )
        if outlines := [_outline(o, self.n_q) for o in self.fleet.scn.obstacles]:
            rec.log(f"{root}/obstacles", Strips(outlines, colors=red), static=True)
        if self.separation is not None:
            rec.log(f"{root}/constraints", Strips.from_fields(radii=[0.15]), static=True)

    def new_path(self, k: int) -> None:
        """A mission's path (agents.mission), drawn from step k on, from its start."""
        path = self.fleet.schedule.path(k * self.dt)
        left = max(self._duration - k * self.dt, 0.0)
        s = np.linspace(
            0.0, self.scn.cost.U_d * left + 100.0, max(2, round((left + 100.0) * _PATH_DENSITY))
        )
        self.rec.set_time("step", sequence=k)
        self.rec.set_time("sim_time", duration=k * self.dt)
        self.rec.log(
            f"{self._root}/mission_path",
            self._strips([path.position(s)], colors=[[90, 90, 90]]),
        )

    def controlled_point(self, x: np.ndarray) -> np.ndarray:
        """q_i(t_k), as the plant computes it (sim.vehicles)."""
        return self.vehicle.controlled_point(x)

    def path_parameter(self, k: int, plans: list[CmdMsg]) -> np.ndarray:
        """s_i(t_k) on the plan issued at step k, as the plant evaluates it: S[0] for a
        fresh plan, further along for a fallback that re-issues an older one."""
        tau = np.array([round((k * self.dt - p.t0) / self.dt) * self.dt for p in plans])
        B = self.basis.matrix(tau)
        return np.einsum("in,in->i", B, np.stack([p.s for p in plans]))

    def log_step(
        self, k: int, states: list[StateMsg], plans: list[CmdMsg], holding: list[bool]
    ) -> None:
        """Buffer step k's rows; `send` logs them. The run's verdict (sim.watch.verdict) is
        judged here too, and each time it worsens that is an event."""
        x = np.stack([m.x for m in states])
        q = self.controlled_point(x)
        s = self.path_parameter(k, plans)
        q_d = desired(self.fleet, s[None, :], np.array([k * self.dt]))[0]
        e = q - q_d
        body, heading = self.vehicle.pose(x)
        self._steps.append(k)
        row = self._rows
        row["origins"].append(body)
        row["vectors"].append(self._arrow * heading)
        if self._marked:
            row["hands"].append(q)
        row["desired"].append(q_d)
        row["plans"] += [self.plan_points(p) for p in plans]
        row["formation/desired"].append(q_d[self._outline])
        row["formation/actual"].append(q[self._outline])
        row["errors/norm"].append(np.linalg.norm(e, axis=-1))
        for a, axis in enumerate(self._axes):
            row[f"errors/{axis}"].append(e[:, a])
        row["spread"].append(s.max() - s.min())
        if self.N > 1:
            d = distances(q[None])[0]
            i, j = np.unravel_index(int(np.argmin(d)), d.shape)
            row["closest"].append(np.stack([q[i], q[j]]))
            row["closest_m"].append(d[i, j])
        if self.separation is not None:
            row["constraints"].append(self._constraints(k, plans))
        for p in plans:
            if p.fallback:
                self.event(k, f"agent {p.sender}: solver failed, previous plan re-issued", "WARN")
        fallback = np.array([p.fallback for p in plans])
        for f in self.verdict.update(k * self.dt, np.linalg.norm(e, axis=-1), s, fallback, holding):
            agents = ", ".join(str(a) for a in f.agents)
            level = "ERROR" if f.status == "diverged" else "WARN"
            self.event(k, f"run {f.status}: {f.rule} (agents {agents})", level)

    def _constraints(self, k: int, plans: list[CmdMsg]) -> list[tuple[np.ndarray, int]]:
        """The active half-planes of step k's plans, drawn against the plans before them:
        for each, a segment of its boundary by the vehicle, and the vehicle."""
        sep, t = self.separation, k * self.dt
        own = {p.sender: msg_to_plan(p) for p in plans}
        out = []
        half = 1.5 * max(sep.d, sep.clearance, 1.0)
        for i, plan in own.items():
            if plan.step != k:
                continue  # a stand-in or a fallback: not planned against these
            a, b, margin = sep.kept(i, {**self._previous, i: self._previous.get(i, plan)}, plan, t)
            c = sep.positions(plan, t)
            for slot, piece in zip(*np.nonzero(margin > -_ACTIVE), strict=True):
                n = a[slot, piece]
                if not n.any():
                    continue
                on = c[piece] - (n @ c[piece] - b[slot, piece]) * n
                along = np.array([-n[1], n[0]]) * half
                out.append((np.stack([on - along, on + along]), i))
        self._previous = own
        return out

    def log_metrics(self, k: int, metrics: list[MetricsMsg | None]) -> None:
        """Buffer one step's metrics; an agent whose metrics never came is a gap (NaN)."""
        self._metric_steps.append(k)
        for attr in _METRICS:
            self._metric_rows[attr].append([getattr(m, attr) if m else math.nan for m in metrics])

    def event(self, k: int, text: str, level: str = "INFO") -> None:
        self.rec.set_time("step", sequence=k)
        self.rec.set_time("sim_time", duration=k * self.dt)
        self.rec.log("events", rr.TextLog(text, level=level))

    def _index(self, steps: list[int]) -> list[rr.TimeColumn]:
        ks = np.asarray(steps, np.int64)
        return [
            rr.TimeColumn("step", sequence=ks),
            rr.TimeColumn("sim_time", duration=ks * self.dt),
        ]

    def send(self) -> None:
        """Log the buffered rows as columns: a dozen calls for many steps, where one
        call per row would cost the machine the fleet runs on about twice the CPU."""
        rec, N = self.rec, self.N
        if self._steps:
            idx, row = self._index(self._steps), self._rows
            per_step = [N] * len(self._steps)
            once = [1] * len(self._steps)

            root = self._root

            def points(name: str) -> list:
                positions = np.concatenate(row[name])
                return self._points.columns(positions=positions).partition(per_step)

            def strips(name: str, lengths: list[int]) -> list:
                return self._strips.columns(strips=row[name]).partition(lengths)

            def scalars(name: str) -> list:
                return rr.Scalars.columns(scalars=np.concatenate(row[name])).partition(per_step)

            arrows = self._arrows.columns(
                origins=np.concatenate(row["origins"]), vectors=np.concatenate(row["vectors"])
            )
            rec.send_columns(f"{root}/vehicles", indexes=idx, columns=arrows.partition(per_step))
            if self._marked:
                rec.send_columns(f"{root}/hands", indexes=idx, columns=points("hands"))
            rec.send_columns(f"{root}/desired", indexes=idx, columns=points("desired"))
            rec.send_columns(f"{root}/plans", indexes=idx, columns=strips("plans", per_step))
            for name in ("formation/desired", "formation/actual"):
                rec.send_columns(f"{root}/{name}", indexes=idx, columns=strips(name, once))
            for name in ("errors/norm", *(f"errors/{a}" for a in self._axes)):
                rec.send_columns(name, indexes=idx, columns=scalars(name))
            spread = rr.Scalars.columns(scalars=np.asarray(row["spread"]))
            rec.send_columns("consensus/spread", indexes=idx, columns=spread)
            if self.separation is not None:
                per = [len(c) for c in row["constraints"]]
                segments = [seg for c in row["constraints"] for seg, _ in c]
                colours = _colours(N)[[i for c in row["constraints"] for _, i in c]]
                columns = self._strips.columns(strips=segments, colors=colours)
                rec.send_columns(f"{root}/constraints", indexes=idx, columns=columns.partition(per))
            if row["closest"]:
                rec.send_columns(f"{root}/closest", indexes=idx, columns=strips("closest", once))
                closest = rr.Scalars.columns(scalars=np.asarray(row["closest_m"]))
                rec.send_columns("safety/closest", indexes=idx, columns=closest)
                if self.scn.safety.separation:
                    asked = np.full(len(self._steps), self.scn.safety.separation)
                    rec.send_columns(
                        "safety/separation",
                        indexes=idx,
                        columns=rr.Scalars.columns(scalars=asked),
                    )
            self._steps, self._rows = [], defaultdict(list)
        if self._metric_steps:
            idx = self._index(self._metric_steps)
            per_step = [N] * len(self._metric_steps)
            for attr in _METRICS:
                values = np.asarray(self._metric_rows[attr], float).ravel()
                column = rr.Scalars.columns(scalars=values).partition(per_step)
                rec.send_columns(f"timing/{attr}", indexes=idx, columns=column)
            self._metric_steps, self._metric_rows = [], defaultdict(list)


def _outline(cfg: ObstacleConfig, n_q: int) -> np.ndarray:
    """An obstacle's outline for the plane: a polygon closed, a circle (a sphere's
    equator in 3-D) as 64 segments."""
    if cfg.points:
        v = np.asarray(cfg.points, float)
        return np.vstack([v, v[:1]])
    a = np.linspace(0.0, 2.0 * np.pi, 65)
    ring = np.zeros((65, n_q))
    ring[:, 0], ring[:, 1] = np.cos(a), np.sin(a)
    return np.asarray(cfg.center, float) + cfg.radius * ring


@dataclass
class _Pieces:
    states: dict[int, StateMsg] = field(default_factory=dict)
    plans: dict[int, CmdMsg] = field(default_factory=dict)


class FleetLogger:
    """Subscribes to one fleet on a bus and logs its steps as they complete.

    `attach` may be given to `sim.fleet.inprocess.run_shells` as an observer: it returns the
    function that drains, flushes and detaches once the run is over.
    """

    def __init__(self, scn: Scenario, rec: rr.RecordingStream, duration: float) -> None:
        self.rows = StepLogger(scn, rec, duration)
        self.rec = rec
        self.N = scn.vehicles
        self.fleet = scn.run.fleet
        # Live mission changes (net.mission) move the slots drawn as the plant's do.
        self._scn, self._mission_key = scn, keys.mission(scn.run.fleet)
        self._speed_is_parameter = changes_speed(scn.controller)
        h = scn.horizon
        self.decoder = Decoder(scn.n_q, self.rows.basis.n, scn.state_size)
        self.drops = DropCounter(log)
        self._missions = MissionQueue(self.drops)
        self._degree, self._horizon = self.rows.basis.degree, h.T
        self._inbox: queue.SimpleQueue[tuple[str, bytes] | None] = queue.SimpleQueue()
        self._pending: dict[int, _Pieces] = {}
        self._metrics: dict[int, dict[int, MetricsMsg]] = {}
        self._dropped = [0] * self.N
        # A holding vehicle's agent sends no plans: the last one, which its autopilot
        # flies on, stands in for them, so that the steps are still logged whole.
        self._holding = [False] * self.N
        self._last_plan: list[CmdMsg | None] = [None] * self.N
        self.logged: list[int] = []
        self.last = -1  # the newest step logged
        self._last_metrics = -1
        self._last_packet = time.monotonic()
        self._plant_seen = threading.Event()
        self.plant_gone = threading.Event()
        self._worker: threading.Thread | None = None
        self._handles: list[Subscription | Token] = []
        self.error: BaseException | None = None
        self.health: Health | None = None  # the logger process's report, for `flotilla top`

    # -- the shell ---------------------------------------------------------------------

    def attach(self, bus: Bus) -> Callable[[], None]:
        prefix = keys.prefix(self.fleet)
        self._worker = threading.Thread(target=self._work, name="flotilla-logger", daemon=True)
        self._worker.start()
        for kind in (keys.Kind.STATE, keys.Kind.CMD, keys.Kind.METRICS, keys.Kind.STATUS):
            self._handles.append(bus.subscribe(f"{prefix}/{kind}/*", self._enqueue))
        self._handles.append(bus.subscribe(self._mission_key, self._enqueue))
        self._handles.append(bus.watch_alive(keys.alive(self.fleet, "plant", 0), self._on_plant))
        self._handles.append(bus.declare_alive(keys.alive(self.fleet, "logger", 0)))
        return self.close

    def _enqueue(self, key: str, payload: bytes) -> None:
        self._last_packet = time.monotonic()
        self._inbox.put((key, payload))

    def _on_plant(self, key: str, alive: bool) -> None:
        if alive:
            self._plant_seen.set()
        elif self._plant_seen.is_set():
            self.plant_gone.set()

    def wait(self, stop: threading.Event) -> None:
        """Until the plant has come and gone (and its last packets are in), `stop`, or
        a failure of the worker."""
        while not (self.plant_gone.wait(0.2) or stop.is_set() or self.error):
            pass
        deadline = time.monotonic() + _QUIET_MAX_S
        while not (stop.is_set() or self.error) and time.monotonic() < deadline:
            if time.monotonic() - self._last_packet >= _QUIET_S:
                break
            time.sleep(0.05)

    def close(self) -> None:
        """Stop listening, log what is in, flush the recording; raises what broke the
        worker, if anything did."""
        for h in self._handles:
            h.undeclare()
        self._handles.clear()
        if self._worker is not None:
            self._inbox.put(None)
            self._worker.join()
            self._worker = None
        if self.error is None:
            for k in sorted(self._metrics):
                self._emit_metrics(k)
            self.rows.send()
        self.rec.flush()
        if self.drops.total():
            log.info("logger: dropped %s", self.drops.snapshot())
        if self.error is not None:
            raise RuntimeError("the logger's worker failed") from self.error

    def _work(self) -> None:
        sent = time.monotonic()
        while True:
            try:
                item = self._inbox.get(timeout=_SEND_S)
            except queue.Empty:
                item = ()
            if item is None:
                return
            if self.error is not None:
                continue  # keep draining, so that the bus never backs up
            try:
                if item:
                    self._handle(*item)
                if time.monotonic() - sent >= _SEND_S:
                    self.rows.send()
                    # Started here, finished by rerun's own threads: a killed logger
                    # leaves a recording of all but its last _SEND_S.
                    self.rec.flush(timeout_sec=0.0)
                    sent = time.monotonic()
            except Exception as e:  # a bug here must not go unnoticed, nor reach the bus
                log.exception("logger: failed on %s", item[0] if item else "a send")
                self.error = e

    # -- the core ----------------------------------------------------------------------

    def _on_mission(self, key: str, payload: bytes) -> None:
        """A step logged already was drawn with the slots it had; the plant refuses such a
        change as well."""

        def install(m: MissionMsg) -> None:
            missions = live(self._scn.controller, m, self.last, self._speed_is_parameter)
            self._scn = replace(self._scn, mission=missions)
            self.rows.fleet.schedule = schedule(self._scn.controller, self.rows.fleet.path)
            if m.path:
                self.rows.new_path(m.step)

        self._missions.offer(key, payload)
        self._missions.apply(install, "logger", log)

    def _handle(self, key: str, payload: bytes) -> None:
        if key == self._mission_key:
            self._on_mission(key, payload)
            return
        msg = receive(self.decoder, self.drops, key, payload, 0)
        if msg is None:
            return
        who = msg.vehicle if isinstance(msg, StateMsg | StatusMsg) else msg.sender
        if who >= self.N:
            self.drops.count("sender", f"{key}: no vehicle {who} in a fleet of {self.N}")
            return
        if isinstance(msg, MetricsMsg):
            self._offer_metrics(msg)
            return
        if isinstance(msg, CmdMsg) and msg.metrics is not None:
            self._offer_metrics(msg.metrics)
        if isinstance(msg, CmdMsg) and (msg.degree, msg.horizon) != (self._degree, self._horizon):
            self.drops.count("value", f"{key}: a plan of another horizon or degree")
            return
        if isinstance(msg, StatusMsg):
            self._on_status(msg)
            if not (msg.holding and (plan := self._last_plan[who])):
                return
            self._offer(msg.step, who, plan, stand_in=True)
            return
        if isinstance(msg, CmdMsg):
            self._last_plan[who] = msg
        self._offer(msg.step, who, msg)

    def _offer(self, step: int, who: int, msg: StateMsg | CmdMsg, stand_in: bool = False) -> None:
        if step <= self.last:
            return  # a piece of a step that is logged already or was given up
        pieces = self._pending.setdefault(step, _Pieces())
        if isinstance(msg, StateMsg):
            pieces.states[who] = msg
        elif stand_in:
            pieces.plans.setdefault(who, msg)
        else:
            pieces.plans[who] = msg
        if len(pieces.states) == len(pieces.plans) == self.N:
            self._complete(step)
        elif len(self._pending) > _MAX_PENDING:
            self._give_up(min(self._pending))

    def _on_status(self, msg: StatusMsg) -> None:
        i = msg.vehicle
        if msg.holding != self._holding[i]:
            self._holding[i] = msg.holding
            if msg.holding:
                text = f"vehicle {i} holding: its agent is gone; it flies its last plan, then holds"
            else:
                text = f"vehicle {i}: its agent is back"
            self.rows.event(msg.step, text, "WARN" if msg.holding else "INFO")

    def _complete(self, k: int) -> None:
        for j in sorted(s for s in self._pending if s < k):
            self._give_up(j)
        pieces = self._pending.pop(k)
        order = range(self.N)
        self.rows.log_step(
            k,
            [pieces.states[i] for i in order],
            [pieces.plans[i] for i in order],
            list(self._holding),
        )
        self.logged.append(k)
        self.last = k
        if self.health is not None:
            self.health.step(k)

    def _give_up(self, k: int) -> None:
        pieces = self._pending.pop(k)
        if self.last < 0:
            return  # the logger started in the middle of this step
        missing = [f"state {i}" for i in range(self.N) if i not in pieces.states]
        missing += [f"plan {i}" for i in range(self.N) if i not in pieces.plans]
        self.rows.event(k, f"step {k} not logged: no {', '.join(missing)}", "WARN")

    def _offer_metrics(self, msg: MetricsMsg) -> None:
        k, i = msg.step, msg.sender
        if k <= self._last_metrics:
            return
        if msg.dropped > self._dropped[i]:
            self.rows.event(
                k,
                f"agent {i}: {msg.dropped - self._dropped[i]} packets dropped "
                f"({msg.dropped} in all)",
                "WARN",
            )
            self._dropped[i] = msg.dropped
        step = self._metrics.setdefault(k, {})
        step[i] = msg
        if len(step) < self.N:
            return
        # In order. The metrics of a step ride on the agents' next commands, over links
        # that need not keep the order between them: a step still missing some is given
        # up only once a step _METRICS_SLACK later is whole.
        for j in sorted(self._metrics):
            if j > k or (len(self._metrics[j]) < self.N and j > k - _METRICS_SLACK):
                break
            self._emit_metrics(j)

    def _emit_metrics(self, k: int) -> None:
        step = self._metrics.pop(k)
        self.rows.log_metrics(k, [step.get(i) for i in range(self.N)])
        self._last_metrics = k


def run_logger(logger: FleetLogger, bus: Bus, stop: threading.Event) -> int:
    """The logger process: log until the plant has gone or `stop` is set."""
    logger.health = Health(bus, logger.fleet, "logger", 0, drops=logger.drops)
    finish = logger.attach(bus)
    log.info("logger: watching fleet %r", logger.fleet)
    logger.wait(stop)
    logger.health.close()
    try:
        finish()
    except RuntimeError:
        return 1
    first = f", steps {logger.logged[0]} .. {logger.last}" if logger.logged else ""
    log.info("logger: %d steps logged%s", len(logger.logged), first)
    return 0
