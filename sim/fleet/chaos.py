"""`flotilla chaos`: a real-time fleet run for a long time while faults are injected at
seeded random times, and a report of whether it came back from each.

The schedule is drawn from `numpy.random.default_rng(seed)` before anything starts. The
run is cut into slots of `SLOT_WALL_S` wall seconds after the first simulated minute,
one fault per slot, each over well before its slot ends so that the fleet has time to
recover before the next:

- `kill`: an agent SIGKILLed and started again a few seconds later (it rejoins). The
  new process is a standby (`Spare`): started before the kill with that agent's
  arguments, it has imported, loaded the scenario and built its core, and joins on a
  word; a cold start spends 2 to 5 wall seconds on that on a loaded machine;
- `hang`: an agent SIGSTOPped, SIGCONTed a second or two later;
- `loss`: a lossy spell on one ADMM link, a `links.overrides` entry with its window, so
  that it is part of the scenario every process shares;
- `plant`: the plant SIGKILLed once and restarted with `--resume` from its journal;
- `value`: one agent sending wrong values (agents.faults) from a time on. It is in the
  scenario from the start with its `after` time: an agent restarted with another
  `faults` entry would not share the fleet's scenario hash (sim.fleet.handshake), and a
  neighbour isolated for lying stays isolated for the rest of the run, so one such
  fault a run is what the machinery can show, its end being the isolation.

Recovery is read afterwards from the plant's journal: a kill or a hang ends when the
vehicle's commands come again, a plant restart when the new plant steps; from then on,
the first simulated time from which every vehicle's ‖q̃‖ ≤ 5 cm and the s-spread ≤ 1e-2
hold until the next fault begins (or the run ends); none, if that never happens.
Memory is each process's health reports, from a baseline once it has settled
(`MEMORY_SETTLE_WALL_S`) to its last report before its last step, for every process
that ran (a restarted agent is a new process).
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from agents.faults import KINDS as VALUE_KINDS
from net import keys
from net.bus import ZenohBus
from net.health import PERIOD_S, decode
from net.rejected import Rejected
from sim.fleet.launch import (
    PLANT_GRACE,
    Child,
    _popen,
    _report_ready,
    die_with_parent,
    stop_processes,
)
from sim.fleet.netcfg import zenoh_config
from sim.fleet.runner import Fleet
from sim.plant import journal
from sim.preflight import StartupError
from sim.scenario import Scenario
from sim.watch import stream, strict_json
from sim.watch.summary import timeseries

MAX_PATH_ERROR = 0.05  # m
MAX_SPREAD = 1e-2
MAX_GROWTH_PCT = 10.0
WARMUP_S = 60.0  # simulated: no fault, and no memory figure, before the first minute
# A slot holds its fault's start (in its first fifth: 1.6 s), a kill's 3 s at most dead,
# the restart (a standby's: under 1 s) and the fleet regrouping after it (1 to 2 s at
# speed 20): docs/design.md, "Chaos".
SLOT_WALL_S = 8.0
TAIL_WALL_S = 5.0  # fault-free at the end, to see the last recovery
# A process's memory figure starts once it has run this long (wall; a third of the run
# if that is shorter) and its first simulated minute: a restarted agent still grows by
# 10 % once or twice in its first minute, and is flat after (docs/design.md, "Chaos").
MEMORY_SETTLE_WALL_S = 60.0
BACK_TIMEOUT_S = 30.0  # wall: a restarted agent that sends no report by then is late
STANDBY_TIMEOUT_S = 120.0  # wall: the first standby's start, waited for before the fleet's
# A value fault's size, by kind, well beyond what the packet checks let through.
VALUE = {"offset": 50.0, "frozen": 0.0, "scaled": 3.0, "noise": 20.0, "wrong_id": 0.0}


@dataclass
class Fault:
    """One injected fault; times in simulated seconds (planned), wall from the start."""

    kind: str  # kill, hang, loss, plant, value
    target: str  # "agent 3", "plant", "link 0->1"
    at: float  # planned start
    length_wall: float  # wall seconds to the restart or SIGCONT (0: none)
    detail: dict = field(default_factory=dict)
    # As it happened: simulated from the plant's health reports and the wall clock since,
    # wall seconds since chaos began.
    sim_start: float | None = None
    sim_restart: float | None = None  # a kill's restart, a hang's SIGCONT
    sim_end: float | None = None  # back: for a kill or a hang, its commands come again
    wall_start: float | None = None
    wall_end: float | None = None  # the restart, the SIGCONT
    restart_wall_s: float | None = None  # a kill's: from the restart to its commands
    recovered_at: float | None = None  # simulated


def schedule(scn: Scenario, duration: float, seed: int, speed: float) -> list[Fault]:
    """Every fault of the run, from the seed alone."""
    rng = np.random.default_rng(seed)
    slot = SLOT_WALL_S * speed
    n = int((duration - WARMUP_S - TAIL_WALL_S * speed) // slot)
    if n < 2:
        raise StartupError(
            f"--duration {duration:g}: too short for two faults at speed {speed:g}",
            f"give --duration {WARMUP_S + (2 * SLOT_WALL_S + TAIL_WALL_S) * speed:g} or more",
        )
    # One plant restart and one value fault a run; the rest drawn.
    kinds = ["plant", "value", *(str(k) for k in rng.choice(["kill", "hang", "loss"], n - 2))]
    rng.shuffle(kinds)
    links = scn.edges
    faults = []
    for k, kind in enumerate(kinds):
        at = round(WARMUP_S + k * slot + rng.uniform(0.0, 0.2) * slot, 1)
        agent = int(rng.integers(scn.vehicles))
        if kind == "kill":
            faults.append(Fault(kind, f"agent {agent}", at, round(rng.uniform(2.0, 3.0), 1)))
        elif kind == "hang":
            faults.append(Fault(kind, f"agent {agent}", at, round(rng.uniform(1.0, 2.5), 1)))
        elif kind == "plant":
            faults.append(Fault(kind, "plant", at, 1.0))
        elif kind == "loss":
            a, b = links[int(rng.integers(len(links)))]
            a, b = (a, b) if rng.random() < 0.5 else (b, a)
            until = round(at + float(rng.uniform(0.1, 0.3)) * slot, 1)
            loss = round(float(rng.uniform(0.3, 0.7)), 2)
            detail = {"sender": a, "receiver": b, "loss": loss, "until": until}
            faults.append(Fault(kind, f"link {a}->{b}", at, 0.0, detail))
        else:
            value_kind = str(rng.choice(VALUE_KINDS))
            detail = {"kind": value_kind, "value": VALUE[value_kind], "seed": seed}
            faults.append(Fault(kind, f"agent {agent}", at, 0.0, detail))
    return faults


def scenario_overrides(faults: list[Fault]) -> list[str]:
    """The `--set` values that put the loss spells and the value fault in the scenario."""
    spells = [
        f"{{sender={f.detail['sender']}, receiver={f.detail['receiver']}, "
        f"loss={f.detail['loss']}, after={f.at!r}, until={f.detail['until']!r}}}"
        for f in faults
        if f.kind == "loss"
    ]
    values = [
        f'{{agent={f.target.split()[1]}, kind="{f.detail["kind"]}", after={f.at!r}, '
        f"value={f.detail['value']!r}, seed={f.detail['seed']}}}"
        for f in faults
        if f.kind == "value"
    ]
    return [f"links.overrides=[{', '.join(spells)}]", f"faults=[{', '.join(values)}]"]


SPARE_READY = "spare: ready"
SPARE_GO = "go"


def spare(argv: list[str]) -> int:
    """A standby's own code: `flotilla agent` with `argv` (sim.cli.main), up to where it
    would open its bus; there it says it is ready and waits for the line `go` on stdin
    before it opens the bus and joins the fleet. Its core is built before that wait,
    where `flotilla agent` builds it after opening the bus."""
    import sim.cli
    from agents import process

    built: dict[int, object] = {}
    make_core, open_bus = process.make_core, sim.cli._bus

    def prepared(cfg, agent: int):
        if agent not in built:
            built[agent] = make_core(cfg, agent)
        return built[agent]

    def joining(scn, own, args):
        prepared(scn.controller, args.id)
        print(SPARE_READY, flush=True)
        if sys.stdin.readline().strip() != SPARE_GO:
            raise SystemExit(0)  # not needed after all
        return open_bus(scn, own, args)

    process.make_core, sim.cli._bus = prepared, joining
    return sim.cli.main(argv)


class Log:
    """chaos.log: every process's lines, each with the wall seconds since chaos began."""

    def __init__(self, path: Path) -> None:
        self._f, self._lock, self.t0 = path.open("w"), threading.Lock(), time.monotonic()

    def write(self, line: str, who: str = "chaos") -> None:
        with self._lock:
            self._f.write(f"{time.monotonic() - self.t0:8.2f} [{who}] {line.rstrip()}\n")
            self._f.flush()

    def pump(self, child: Child, ready: threading.Event | None = None) -> None:
        """A child's output, line by line (a standby's SPARE_READY sets `ready`)."""
        for line in child.proc.stdout:  # type: ignore[union-attr]
            if ready is not None and line.strip() == SPARE_READY:
                ready.set()
                continue
            self.write(line, child.name)

    def close(self) -> None:
        self._f.close()


class Spare:
    """A standby for agent `name`: a process started ahead with that agent's arguments,
    which imports, loads the scenario, builds its core and waits (`spare`); on `go` it
    opens its bus and joins as a restarted agent does, a new process with nothing of the
    killed one. What a cold start spends before that (2 to 5 s on a loaded 2-core
    machine, docs/design.md, "Chaos") is then spent before the kill."""

    def __init__(self, name: str, argv: list[str], log: Log) -> None:
        code = "import sys; from sim.fleet.chaos import spare; sys.exit(spare(sys.argv[1:]))"
        proc = subprocess.Popen(
            [sys.executable, "-c", code, *argv],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            preexec_fn=die_with_parent,
        )
        self.name, self.ready = name, threading.Event()
        self.child = Child(f"{name} (standby)", proc)
        threading.Thread(target=log.pump, args=(self.child, self.ready), daemon=True).start()

    def go(self) -> Child:
        """Join now (one still preparing joins once it is ready)."""
        self.child.name = self.name
        stdin = self.child.proc.stdin
        assert stdin is not None
        stdin.write(SPARE_GO + "\n")
        stdin.close()
        return self.child


class HealthLog:
    """Every health report heard: (wall time, step, resident bytes) by process."""

    def __init__(self, scn: Scenario) -> None:
        self.bus = ZenohBus.open(zenoh_config(scn, None))
        self.reports: dict[str, list[tuple[float, int, int]]] = {}
        self._lock = threading.Lock()
        prefix = keys.prefix(scn.run.fleet)
        self.bus.subscribe(f"{prefix}/{keys.Kind.HEALTH}/**", self._on_report)

    def _on_report(self, key: str, payload: bytes) -> None:
        try:
            msg = decode(key, payload)
        except Rejected:
            return  # a malformed report says nothing of memory
        with self._lock:
            rows = self.reports.setdefault(keys.member(msg.role, msg.id), [])
            rows.append((time.monotonic(), msg.step, msg.rss_bytes))

    def reported(self, name: str, since: float) -> bool:
        """Whether process `name` (`agent/3`) has reported a step since `since`."""
        with self._lock:
            rows = self.reports.get(name, [])
            return bool(rows) and rows[-1][0] >= since and rows[-1][1] >= 0

    def plant_step(self, since: float = 0.0) -> tuple[int, float] | None:
        """The plant's last reported step and when it came, if after `since`."""
        with self._lock:
            rows = self.reports.get(keys.member("plant", 0))
            return (rows[-1][1], rows[-1][0]) if rows and rows[-1][0] >= since else None

    def close(self) -> None:
        self.bus.close()


class Chaos:
    """The fleet's processes, started, killed and restarted by name."""

    def __init__(
        self, scn: Scenario, cli_args: list[str], out: Path, speed: float, steps: int
    ) -> None:
        self.scn, self.cli_args, self.out, self.speed = scn, cli_args, out, speed
        self.steps, self.run_wall_s = steps, steps * scn.horizon.dt / speed
        self.children: dict[str, Child] = {}
        # name → wall (monotonic) of every restart: each began a new process
        self.restarted: dict[str, list[float]] = {}
        self.log = Log(out / "chaos.log")
        self.health = HealthLog(scn)
        self.t0 = time.monotonic()
        self.spare: Spare | None = None  # the next kill's standby
        self.spares: list[Child] = []  # every standby started, for `close`

    def argv(self, name: str, *more: str) -> list[str]:
        """The `flotilla` arguments of process `name` (`plant`, `agent 3`)."""
        role, _, i = name.partition(" ")
        argv = [role, *self.cli_args, *more]
        return argv + (["--out", str(self.out)] if role == "plant" else ["--id", i])

    def start(self, name: str, *more: str, again: bool = False) -> None:
        """Start process `name`; `again` (a restart): from its standby if it has one."""
        sp = self.spare
        if again and sp is not None and sp.name == name and sp.child.proc.poll() is None:
            self.children[name], self.spare = sp.go(), None
            return
        child = Child(name, _popen([sys.executable, "-m", "sim.cli", *self.argv(name, *more)]))
        self.children[name] = child
        threading.Thread(target=self.log.pump, args=(child,), daemon=True).start()

    def stand_by(self, faults: list[Fault]) -> None:
        """A standby for the next kill's agent, if a kill is still to come."""
        nxt = next((f for f in faults if f.kind == "kill" and f.sim_start is None), None)
        if nxt is not None:
            self.spare = Spare(nxt.target, self.argv(nxt.target), self.log)
            self.spares.append(self.spare.child)

    def send(self, name: str, sig: signal.Signals) -> None:
        self.children[name].proc.send_signal(sig)
        if sig == signal.SIGKILL:
            self.children[name].proc.wait()

    def now(self) -> float:
        """Simulated time now, from the plant's last health report and the wall clock
        since, for one report's period at most: a plant that falls behind its clock (or
        has finished) is not run ahead of, so no fault comes after the run's end."""
        last = self.health.plant_step()
        if last is None:
            return 0.0
        step, when = last
        since = min(time.monotonic() - when, PERIOD_S)
        return (step + 1) * self.scn.horizon.dt + since * self.speed

    def wall(self) -> float:
        return time.monotonic() - self.t0

    def wait_until(self, t: float) -> bool:
        """Until simulated time t; False if the plant has done its last step first (a
        plant behind its clock can be: no fault is injected after the run)."""
        while True:
            last = self.health.plant_step()
            if self.children["plant"].proc.poll() is not None or (
                last is not None and last[0] >= self.steps - 2
            ):
                return False
            if self.now() >= t:
                return True
            time.sleep(0.05)

    def inject(self, f: Fault, faults: list[Fault]) -> None:
        # Loss spells and value faults are in the scenario: they begin at their time.
        in_scenario = f.kind in ("loss", "value")
        f.sim_start, f.wall_start = f.at if in_scenario else self.now(), self.wall()
        name = "plant" if f.kind == "plant" else f.target
        if f.kind in ("kill", "plant"):
            self.send(name, signal.SIGKILL)
            time.sleep(f.length_wall)
            restart = time.monotonic()
            self.restarted.setdefault(name, []).append(restart)
            if f.kind == "kill":
                f.sim_restart = self.now()
            f.wall_end = self.wall()
            standby = self.spare is not None and self.spare.name == name
            self.log.write(f"{name} started again{' (its standby)' if standby else ''}")
            self.start(name, *(["--resume"] if f.kind == "plant" else []), again=True)
        if f.kind == "plant":
            # Simulated time stands still without a plant: the new one resumes at its
            # journal's step, and the clock is read from its reports again.
            plant = self.children[name].proc
            while self.health.plant_step(restart) is None and plant.poll() is None:
                time.sleep(0.05)
            f.sim_end = self.now()
        elif f.kind == "kill":
            # The next standby once this agent is back, not while it starts: on a loaded
            # machine its start would slow this one's down.
            deadline = restart + BACK_TIMEOUT_S
            member = keys.member("agent", int(f.target.split()[1]))
            while not self.health.reported(member, restart) and time.monotonic() < deadline:
                time.sleep(0.05)
            self.stand_by(faults)
        elif f.kind == "hang":
            self.send(name, signal.SIGSTOP)
            time.sleep(f.length_wall)
            self.send(name, signal.SIGCONT)
            f.sim_restart, f.wall_end = self.now(), self.wall()
        elif f.kind == "loss":  # its end is in the scenario
            f.sim_end, f.wall_end = f.detail["until"], self.wall()
        else:  # a value fault's end is its isolation, from its start on
            f.sim_end, f.wall_end = f.sim_start, self.wall()
        self.log.write(f"{f.kind} {f.target} at {f.sim_start:.1f} s, over by {self.wall():.2f}")

    def close(self) -> None:
        procs = [c.proc for c in self.children.values()]
        procs += [c.proc for c in self.spares if c.proc not in procs]
        stop_processes(procs, grace=PLANT_GRACE)
        self.health.close()
        self.log.close()


def run(
    scn: Scenario, cli_args: list[str], faults: list[Fault], out: Path, speed: float, steps: int
) -> dict:
    """Run the fleet through `faults` and return the report (also in out/report.json)."""
    out.mkdir(parents=True, exist_ok=True)
    chaos = Chaos(scn, cli_args, out, speed, steps)
    status: dict[str, int | None] = {}
    try:
        # The first kill's standby before the fleet: its start would slow the fleet's
        # first minute down, and a kill may come right after it.
        chaos.stand_by(faults)
        if chaos.spare is not None:
            chaos.spare.ready.wait(STANDBY_TIMEOUT_S)
        chaos.start("plant")
        for i in range(scn.vehicles):
            chaos.start(f"agent {i}")
        _report_ready(scn, list(chaos.children.values()), threading.Event(), chaos.log)
        for f in faults:
            if not chaos.wait_until(f.at):
                break
            chaos.inject(f, faults)
        plant = chaos.children["plant"].proc
        # A plant still running long after its last step counts as failed, below.
        with contextlib.suppress(subprocess.TimeoutExpired):
            plant.wait(steps * scn.horizon.dt / speed + 120.0)
        for name, c in chaos.children.items():
            try:
                status[name] = c.proc.wait(30.0)
            except subprocess.TimeoutExpired:
                status[name] = None
    finally:
        chaos.close()
    report = _report(scn, faults, chaos, out, steps, status)
    strict_json.write(out / "report.json", report)
    return report


def recovery(t: np.ndarray, ok: np.ndarray, start: float, until: float) -> float | None:
    """The first time ≥ start from which `ok` holds up to `until`; None if none."""
    window = (t >= start) & (t < until)
    idx = np.flatnonzero(window)
    if idx.size == 0:
        return None
    bad = idx[~ok[idx]]
    if bad.size == 0:
        return float(t[idx[0]])
    after = bad[-1] + 1
    return float(t[after]) if after <= idx[-1] else None


def back_at(t: np.ndarray, came: np.ndarray, vehicle: int, since: float | None) -> float | None:
    """The first step time ≥ `since` at which `vehicle`'s command came (`came`: steps ×
    vehicles, neither holding nor late); None if none did."""
    if since is None:
        return None
    idx = np.flatnonzero((t >= since - 1e-9) & came[:, vehicle])
    return float(t[idx[0]]) if idx.size else None


def growth(
    rows: list[tuple[float, int, int]],
    started: float,
    warmup_steps: int,
    settle: float = MEMORY_SETTLE_WALL_S,
) -> dict:
    """One process's memory figure from its health reports (wall, step, bytes): from the
    first report once it has run `settle` wall seconds and `warmup_steps` steps, to its
    last report before its last step (what a plant allocates to write its outputs, its
    steps done, is not the run's). No figure where those two do not exist."""
    stepping = [r for r in rows if r[1] >= 0]
    figure = {
        "started_wall_s": started,
        "rss_start_bytes": None,
        "rss_end_bytes": None,
        "growth_pct": None,
    }
    if not stepping:
        return figure
    first_step, last_step = stepping[0][1], stepping[-1][1]
    start = next(
        (r for r in stepping if r[0] - started >= settle and r[1] - first_step >= warmup_steps),
        None,
    )
    end = next((r for r in reversed(stepping) if r[1] < last_step), None)
    if start is None or end is None or end[0] <= start[0]:
        return figure
    figure.update(
        rss_start_bytes=start[2],
        rss_end_bytes=end[2],
        growth_pct=100.0 * (end[2] - start[2]) / start[2],
        baseline_wall_s=start[0] - started,
        measured_wall_s=end[0] - start[0],
    )
    return figure


def _memory(chaos: Chaos) -> dict[str, dict]:
    """Every process's memory figure (`growth`): each start of a name is a process of
    its own. The name's figure is its largest growth; `rss` its reports over the run
    (wall s since chaos began, step, bytes), at most one every 10 s."""
    out: dict[str, dict] = {}
    warmup = round(WARMUP_S / chaos.scn.horizon.dt)
    settle = min(MEMORY_SETTLE_WALL_S, chaos.run_wall_s / 3)
    with chaos.health._lock:
        reports = {name: list(rows) for name, rows in chaos.health.reports.items()}
    for name, rows in sorted(reports.items()):
        role, _, i = name.partition("/")
        starts = [chaos.t0, *chaos.restarted.get("plant" if role == "plant" else f"agent {i}", [])]
        processes = []
        for a, b in zip(starts, [*starts[1:], np.inf], strict=True):
            mine = [r for r in rows if a <= r[0] < b]
            processes.append(growth(mine, a, warmup, settle))
        for p in processes:
            p["started_wall_s"] -= chaos.t0
        figures = [p for p in processes if p["growth_pct"] is not None]
        worst = max(figures, key=lambda p: p["growth_pct"]) if figures else processes[-1]
        series, last = [], -np.inf
        for w, k, b in rows:
            if w - last >= 10.0:
                series.append([round(w - chaos.t0, 1), k, b])
                last = w
        out[name] = {
            "rss_start_bytes": worst["rss_start_bytes"],
            "rss_end_bytes": worst["rss_end_bytes"],
            "growth_pct": worst["growth_pct"],
            "processes": processes,
            "rss": series,
        }
    return out


def _report(
    scn: Scenario,
    faults: list[Fault],
    chaos: Chaos,
    out: Path,
    steps: int,
    status: dict[str, int | None],
) -> dict:
    # The journal holds every step the plants did: what the vehicles did, and whose
    # commands came. A plant that never journalled leaves no fault recovered.
    path = out / journal.NAME
    header = journal.header_of(path)
    recorded = None
    if header is not None:
        with path.open("rb") as f:
            recorded = stream.read(f)
    t, ok = np.zeros(0), np.zeros(0, bool)
    if recorded is not None:
        ts = timeseries(Fleet(scn), recorded.arrays)
        spread = ts["s"].max(1) - ts["s"].min(1)
        ok = (ts["path_error"].max(1) <= MAX_PATH_ERROR) & (spread <= MAX_SPREAD)
        t = ts["t"]
        t_step = np.asarray(recorded.steps) * scn.horizon.dt
        came = ~(recorded.arrays["holding"] | recorded.arrays["late"])
        for f in faults:
            if f.kind in ("kill", "hang"):
                f.sim_end = back_at(t_step, came, int(f.target.split()[1]), f.sim_restart)
            if f.kind == "kill" and f.sim_end is not None and f.sim_restart is not None:
                f.restart_wall_s = (f.sim_end - f.sim_restart) / chaos.speed
    for k, f in enumerate(faults):
        if f.sim_end is None:
            continue
        nxt = faults[k + 1].sim_start if k + 1 < len(faults) else None
        f.recovered_at = recovery(t, ok, f.sim_end, nxt if nxt is not None else np.inf)
    memory = _memory(chaos)
    recovered = all(f.recovered_at is not None for f in faults)
    figures = [p["growth_pct"] for m in memory.values() for p in m["processes"]]
    journal_steps = len(set(recorded.steps)) if recorded else 0
    criteria = {
        "every fault recovered": recovered,
        # Every process that ran long enough for a figure, and one of each name at least.
        f"memory growth <= {MAX_GROWTH_PCT:g} % per process": bool(memory)
        and all(m["growth_pct"] is not None for m in memory.values())
        and all(g <= MAX_GROWTH_PCT for g in figures if g is not None),
        "the journal holds every step": journal_steps == steps
        and recorded is not None
        and recorded.steps == list(range(steps)),
        "every process ended well": all(rc == 0 for rc in status.values()),
    }
    return {
        "scenario": scn.run.name,
        "steps_run": steps,
        "journal_steps": journal_steps,
        "faults": [asdict(f) for f in faults],
        "memory": memory,
        "exit_status": status,
        "criteria": criteria,
    }
