"""`flotilla top SCENARIO`: a live view of a running fleet, from any host that reaches it.

One row per process (the plant, every agent, the logger): up or down from its liveliness
token, and the rest from the health report it publishes once a second (`net.health`):
its last step, its publications per key class, the age of each neighbour's last ADMM
packet, solve and barrier-wait percentiles, CPU a step, resident memory, drops and
truncated solves. `top` only listens: it declares no token and publishes nothing, so in
secure mode it connects as the `observer` role, and the fleet pays nothing for it
beyond the reports it sends anyway.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

from net import keys
from net.bus import Bus
from net.drops import DropCounter
from net.health import HealthMsg, decode
from net.membership import Membership
from net.rejected import Rejected
from sim.fleet.roles import commanders
from sim.scenario import Scenario
from sim.watch import strict_json

log = logging.getLogger("flotilla.top")

_GREEN, _RED, _YELLOW, _DIM, _RESET = "\x1b[32m", "\x1b[31m", "\x1b[33m", "\x1b[2m", "\x1b[0m"
# A neighbour whose last packet is older than this many steps is shown in yellow.
_STALE_STEPS = 2.0


def add_parser(
    sub: argparse._SubParsersAction, scenario_args: Callable, net_args: Callable
) -> None:
    p = sub.add_parser(
        "top",
        help="a live terminal view of a running fleet",
        description="Watch a running fleet from any host that can reach it: one row per "
        "process with up/down, last step, publications and bytes a second per key class, "
        "the age of each neighbour's last ADMM packet, solve and barrier-wait p50/p99, CPU "
        "a step, resident memory, drops and truncated solves. It only listens (the "
        "observer role in secure mode).",
    )
    scenario_args(p)
    net_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object per refresh")
    p.add_argument("--seconds", type=float, help="stop after S seconds (default: on Ctrl-C)")
    p.add_argument(
        "--interval", type=float, default=1.0, help="seconds between refreshes (default 1)"
    )


class Top:
    """What `top` knows of one fleet: liveliness and the newest report of each process."""

    def __init__(self, scn: Scenario, bus: Bus) -> None:
        self.fleet, self.N, self.dt = scn.run.fleet, scn.vehicles, scn.horizon.dt
        # The agents, or the one NSB process that commands every vehicle.
        self.controllers = list(dict.fromkeys(commanders(scn).values()))
        # What steps the fleet: the plant, or (rounds on clocks) every vehicle's process,
        # with the observer that records them.
        if scn.network.timing == "clock":
            self.sources = [keys.member("vehicle", i) for i in range(self.N)]
            self.sources.append(keys.member("observer", 0))
        else:
            self.sources = [keys.member("plant", 0)]
        self.drops = DropCounter(log)
        self._lock = threading.Lock()
        self._reports: dict[str, tuple[HealthMsg, float]] = {}
        self._seen: set[str] = set()
        prefix = keys.prefix(self.fleet)
        self._sub = bus.subscribe(f"{prefix}/{keys.Kind.HEALTH}/**", self._on_report)
        self.members = Membership(bus, prefix, self.drops)

    def _on_report(self, key: str, payload: bytes) -> None:
        try:
            msg = decode(key, payload)
        except Rejected as e:
            self.drops.count(e.reason, f"{key}: {e.detail}")
            return
        with self._lock:
            self._reports[keys.member(msg.role, msg.id)] = (msg, time.monotonic())

    def names(self, alive: set[str]) -> list[str]:
        """The fleet's processes, and any logger seen."""
        names = [*self.sources, *self.controllers]
        with self._lock:
            reported = set(self._reports)
        self._seen |= {n for n in alive | reported if n.startswith("logger/")}
        return names + sorted(self._seen)

    def snapshot(self) -> dict:
        alive = self.members.alive()
        now = time.monotonic()
        with self._lock:
            reports = dict(self._reports)
        rows = [_row(n, n in alive, reports.get(n), now) for n in self.names(alive)]
        # The fleet's step: the plant's, or the furthest vehicle's.
        steppers = [reports[n][0] for n in self.sources[: self.N] if n in reports]
        lead = max(steppers, key=lambda m: m.step, default=None)
        return {
            "time": time.time(),
            "fleet": self.fleet,
            "step": lead.step if lead else None,
            "step_rate_hz": lead.step_hz if lead else None,
            "processes": rows,
            "dropped_reports": self.drops.total(),
        }

    def close(self) -> None:
        self._sub.undeclare()
        self.members.close()


def _pcts(p: tuple[float, float] | None) -> dict | None:
    return None if p is None else {"p50": p[0], "p99": p[1]}


def _row(name: str, up: bool, report: tuple[HealthMsg, float] | None, now: float) -> dict:
    role, _, i = name.partition("/")
    row: dict = {"name": name, "role": role, "id": int(i), "up": up}
    if report is None:
        return row | {"report_age_s": None}
    msg, at = report
    return row | {
        "report_age_s": now - at,
        "step": msg.step,
        "step_rate_hz": msg.step_hz,
        "rates": {
            kind: {
                "hz": r.hz,
                "puts_per_s": r.puts_per_s,
                "bytes_per_s": r.bytes_per_s,
                "keys": r.keys,
            }
            for kind, r in sorted(msg.rates.items())
        },
        "neighbour_age_ms": {str(j): age for j, age in sorted(msg.heard_ms.items())},
        # The last packet's delay plus the offset between the two clocks (net.clock).
        "neighbour_lag_ms": {str(j): lag for j, lag in sorted(msg.lag_ms.items())},
        "solve_ms": _pcts(msg.solve_ms),
        "barrier_ms": _pcts(msg.barrier_ms),
        "cpu_ms_per_step": msg.cpu_ms,
        "rss_mb": msg.rss_bytes / 2**20,
        "dropped": msg.dropped,
        "fallbacks": msg.fallbacks,
        "truncated": msg.truncated,
        "missed": msg.missed,
        "isolated": list(msg.isolated),
    }


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _bytes(b: float) -> str:
    return f"{b / 1e3:.1f}k" if b >= 1e3 else f"{b:.0f}"


def render(snap: dict, colour: bool, step_s: float | None = None) -> str:
    """The snapshot as a table; `step_s` is the fleet's wall seconds a step, for what
    counts as a stale neighbour."""

    def paint(text: str, code: str) -> str:
        return f"{code}{text}{_RESET}" if colour else text

    rate = _fmt(snap["step_rate_hz"], ".1f")
    head = f"fleet {snap['fleet']}  step {_fmt(snap['step'], 'd')}  {rate} steps/s"
    if snap["dropped_reports"]:
        head += f"  ({snap['dropped_reports']} malformed reports dropped)"
    lines = [
        head,
        f"{'PROCESS':<10}{'':5}{'STEP':>7}  {'SOLVE p50/p99':>13}  {'BARRIER p50/p99':>15}  "
        f"{'CPU/STEP':>8}  {'RSS':>6}  {'DROP':>5}  {'TRUNC':>5}  PUBLISHED  NEIGHBOURS age(lag)",
    ]
    for r in snap["processes"]:
        state = paint(f"{'up' if r['up'] else 'DOWN':<5}", _GREEN if r["up"] else _RED)
        if r.get("report_age_s") is None:
            lines.append(f"{r['name']:<10}{state}{paint('  no report yet', _DIM)}")
            continue
        solve = r["solve_ms"] or {}
        barrier = r["barrier_ms"] or {}
        pub = "  ".join(
            f"{k} {v['hz']:.1f}/s {_bytes(v['bytes_per_s'])}B/s" for k, v in r["rates"].items()
        )
        ages = []
        for j, age in r["neighbour_age_ms"].items():
            if int(j) in r["isolated"]:  # it still sends; what it sends is not believed
                ages.append(paint(f"{j}:ISOLATED", _RED))
                continue
            text = f"{j}:{_fmt(age, '.0f')}ms"
            if (lag := r["neighbour_lag_ms"].get(j)) is not None:
                text += f"({lag:+.0f})"
            stale = age is None or (step_s is not None and age > _STALE_STEPS * step_s * 1e3)
            ages.append(paint(text, _YELLOW) if stale else text)
        lines.append(
            f"{r['name']:<10}{state}{_fmt(r['step'], 'd'):>7}  "
            f"{_fmt(solve.get('p50')):>6}/{_fmt(solve.get('p99')):<6}  "
            f"{_fmt(barrier.get('p50')):>7}/{_fmt(barrier.get('p99')):<7}  "
            f"{_fmt(r['cpu_ms_per_step']):>8}  {r['rss_mb']:>5.0f}M  {r['dropped']:>5}  "
            f"{r['truncated']:>5}  {pub or '-'}  {' '.join(ages)}"
        )
    return "\n".join(lines)


def watch(
    top: Top,
    out: TextIO,
    as_json: bool,
    seconds: float | None,
    interval: float,
    stop: threading.Event,
) -> int:
    """Refresh every `interval` s on the clock until `seconds` have passed or `stop`."""
    colour = not as_json and out.isatty()
    start = time.monotonic()
    n = 1
    while True:
        due = start + n * interval
        if seconds is not None and due - start > seconds + 1e-9:
            return 0
        if stop.wait(max(0.0, due - time.monotonic())):
            return 0
        snap = top.snapshot()
        if as_json:
            out.write(strict_json.dumps(snap) + "\n")
        else:
            hz = snap["step_rate_hz"]
            table = render(snap, colour, 1.0 / hz if hz else None)
            out.write(("\x1b[H\x1b[2J" if colour else "\n") + table + "\n")
        out.flush()
        n += 1


def main(args: argparse.Namespace) -> int:
    from sim import preflight
    from sim.fleet.netcfg import zenoh_config
    from sim.scenario import ScenarioError, load

    scn = load(args.scenario, args.overrides)
    if args.interval <= 0 or (args.seconds is not None and args.seconds <= 0):
        raise ScenarioError("--interval and --seconds must be positive")
    try:
        # own=None: the session of a process that only watches (observer in secure mode).
        cfg = zenoh_config(scn, None, args.mode, args.listen, args.connect)
    except ValueError as e:
        raise ScenarioError(f"network: {e}") from None
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s", stream=sys.stderr)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    settings = preflight.Settings.of(scn, args.listen, args.connect)
    bus = preflight.open_bus(cfg, settings, "flotilla top")
    top = Top(scn, bus)
    try:
        return watch(top, sys.stdout, args.json, args.seconds, args.interval, stop)
    except BrokenPipeError:  # `flotilla top ... | head`
        return 0
    finally:
        top.close()
        bus.close()
