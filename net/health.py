"""Each process's own account of itself, once a second, on `health/<role>/<i>`.

`flotilla top` shows a running fleet from these reports and from the liveliness tokens.
A process counts what it needs on its hot path with an addition or an append (its puts
and bytes per key in the bus, a step's times, the arrival of a neighbour's packet); a
thread of its own turns that into a report once a second, so the fleet pays the same
whether anyone watches or not, and `top` only listens.

The report is a msgpack map under the fleet's schema version. Every receiver validates
it (`decode`) as it does any other packet: anything malformed raises `Rejected`.
"""

from __future__ import annotations

import logging
import math
import os
import resource
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import msgpack
import numpy as np

from net import keys
from net.bus import Bus
from net.drops import LOGGER_NAME, DropCounter
from net.maps import integer, number, unpack
from net.messages import SCHEMA_VERSION
from net.rejected import Rejected

_log = logging.getLogger(LOGGER_NAME)
PERIOD_S = 1.0
# Rates and percentiles are over the last few periods: a 1 s period holds 10 or 11 steps
# of a fleet at 10 steps a second, a 10 % jitter in any rate counted over it alone.
WINDOW_PERIODS = 5
_TAG = "health"
# Generous for any fleet: a report names its key classes (a handful) and its neighbours.
_MAX_NEIGHBOURS = 1024
_LIMITS = {
    "max_bin_len": 0,
    "max_str_len": 64,
    "max_array_len": 2 * _MAX_NEIGHBOURS,
    "max_map_len": 32,
    "max_ext_len": 0,
}
_MAX_PACKET = 64 * 1024
_COUNTS = ("dropped", "fallbacks", "truncated", "missed")


@dataclass(frozen=True)
class Rate:
    """One key class's publications over the report's period."""

    keys: int  # distinct keys of the class
    puts_per_s: float
    bytes_per_s: float

    @property
    def hz(self) -> float:
        """Puts per second and key: the step rate, for a key published once a step."""
        return self.puts_per_s / self.keys if self.keys else 0.0


@dataclass(frozen=True)
class HealthMsg:
    role: str
    id: int
    step: int  # the last step done, -1 before the first
    window_s: float  # wall seconds the rates and percentiles cover
    step_hz: float  # steps a second over it
    rates: dict[str, Rate]  # by key class (state, admm, cmd, ...)
    heard_ms: dict[int, float | None]  # age of each neighbour's last ADMM packet (None: never)
    solve_ms: tuple[float, float] | None  # p50, p99 over the period
    barrier_ms: tuple[float, float] | None
    cpu_ms: float | None  # the process's CPU time a step, median over the period
    rss_bytes: int
    dropped: int = 0  # packets dropped since the start, every reason
    fallbacks: int = 0  # solves that failed, their plan re-issued
    truncated: int = 0  # solves that stopped at max_iter
    missed: int = 0  # command deadlines missed (the plant)
    isolated: tuple[int, ...] = ()  # neighbours isolated for sending implausible packets
    # Each neighbour's last ADMM packet: this clock minus the stamp it was sent with, the
    # link's delay plus the two clocks' offset (net.clock); None: never heard.
    lag_ms: dict[int, float | None] = field(default_factory=dict)


def _rss_bytes() -> int:
    """Resident memory now; the peak where /proc is not there."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _percentiles(values: list[float]) -> tuple[float, float] | None:
    if not values:
        return None
    p50, p99 = np.percentile(values, [50, 99])
    return float(p50), float(p99)


class Health:
    """The reporter of one process. The control thread calls `step` once a step and the
    receive callbacks `heard`; the rest happens in the reporter's thread."""

    def __init__(
        self,
        bus: Bus,
        fleet: str,
        role: str,
        i: int,
        neighbours: list[int] | tuple[int, ...] = (),
        drops: DropCounter | None = None,
        period: float = PERIOD_S,
    ) -> None:
        self._bus, self._key, self.role, self.id = bus, keys.health(fleet, role, i), role, i
        self._drops = drops
        self._period = period
        self.last_step = -1
        self.fallbacks = self.truncated = self.missed = 0
        self.isolated: list[int] = []
        # Steps of the current period: (solve_ms, barrier_ms, cpu_ms), NaN where unknown.
        self._window: list[tuple[float, float, float]] = []
        self._heard: dict[int, float] = dict.fromkeys(neighbours, math.nan)
        self._lag: dict[int, float] = dict.fromkeys(neighbours, math.nan)
        self._stop = threading.Event()
        self._failed = False
        # The ends of the last periods: (time, last step, puts and bytes by key) and
        # their steps' values.
        self._marks: deque[tuple[float, int, dict[str, tuple[int, int]]]] = deque(
            [(time.monotonic(), -1, {})], maxlen=WINDOW_PERIODS + 1
        )
        self._windows: deque[list[tuple[float, float, float]]] = deque(maxlen=WINDOW_PERIODS)
        self._thread = threading.Thread(target=self._run, name=f"health-{role}-{i}", daemon=True)
        self._thread.start()

    # -- the hot path: an append, a store, a clock read; a snapshot once a period -------

    def step(
        self,
        k: int,
        solve_ms: float = math.nan,
        barrier_ms: float = math.nan,
        cpu_ms: float = math.nan,
    ) -> None:
        self.last_step = k
        self._window.append((solve_ms, barrier_ms, cpu_ms))
        # Rates are counted between marks taken at step boundaries, once a period: a
        # window then holds whole steps, and a rate is exact to the clock's jitter.
        now = time.monotonic()
        if now >= self._marks[-1][0] + self._period:
            self._marks.append((now, k, self._bus.sent()))

    def heard(self, j: int, lag: float = math.nan) -> None:
        """Neighbour j's packet is in, `lag` s after its stamp (net.clock.Clock.lag)."""
        if j in self._heard:
            self._heard[j] = time.monotonic()
            self._lag[j] = lag

    # -- once a period -------------------------------------------------------------------

    def report(self) -> HealthMsg:
        """The report of the last WINDOW_PERIODS periods (and start the next)."""
        now = time.monotonic()
        window, self._window = self._window, []  # one swap: the control thread goes on
        self._windows.append(window)
        step = self.last_step
        if now >= self._marks[-1][0] + 1.5 * self._period:
            # No steps (the logger) or none for a while: mark here, so rates fall to 0.
            self._marks.append((now, step, self._bus.sent()))
        # From the first mark taken at a step: a fleet that began stepping less than the
        # window ago has its rate from then on, not 0 until its start mark ages out.
        stepped = [m for m in self._marks if m[1] >= 0]
        first = stepped[0] if len(stepped) > 1 else self._marks[0]
        (t0, step0, sent0), (t1, step1, sent) = first, self._marks[-1]
        span = max(t1 - t0, 1e-9)
        classes: dict[str, list[int]] = {}
        for key, (puts, nbytes) in sent.items():
            kind = key.split("/")[2] if key.count("/") >= 3 else "?"
            before = sent0.get(key, (0, 0))
            c = classes.setdefault(kind, [0, 0, 0])
            c[0] += 1
            c[1] += puts - before[0]
            c[2] += nbytes - before[1]
        rates = {k: Rate(n, puts / span, b / span) for k, (n, puts, b) in classes.items()}
        steps = [v for w in self._windows for v in w]
        cols = list(zip(*steps, strict=True)) if steps else [[], [], []]
        solve, barrier, cpu = ([v for v in col if not math.isnan(v)] for col in cols)
        return HealthMsg(
            role=self.role,
            id=self.id,
            step=step,
            window_s=span,
            step_hz=max(step1 - step0, 0) / span if step0 >= 0 else 0.0,
            rates=rates,
            heard_ms={
                j: None if math.isnan(t) else (now - t) * 1e3 for j, t in self._heard.items()
            },
            solve_ms=_percentiles(solve),
            barrier_ms=_percentiles(barrier),
            cpu_ms=float(np.median(cpu)) if cpu else None,
            rss_bytes=_rss_bytes(),
            dropped=self._drops.total() if self._drops else 0,
            fallbacks=self.fallbacks,
            truncated=self.truncated,
            missed=self.missed,
            isolated=tuple(self.isolated),
            lag_ms={j: None if math.isnan(v) else v * 1e3 for j, v in self._lag.items()},
        )

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            try:
                self._bus.publish(self._key, encode(self.report()))
            except Exception:
                # A report is worth less than the process: say so once, go on.
                if not self._stop.is_set() and not self._failed:
                    _log.exception("health report on %s failed", self._key)
                    self._failed = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def encode(msg: HealthMsg) -> bytes:
    return msgpack.packb(
        {
            "v": SCHEMA_VERSION,
            "T": _TAG,
            "role": msg.role,
            "i": msg.id,
            "k": msg.step,
            "w": msg.window_s,
            "hz": msg.step_hz,
            # By key class: [keys, puts a second, bytes a second].
            "r": {k: [r.keys, r.puts_per_s, r.bytes_per_s] for k, r in msg.rates.items()},
            # Map keys must be strings on this wire: neighbours go as [j, age] pairs.
            "h": [x for j, age in sorted(msg.heard_ms.items()) for x in (j, age)],
            "sm": list(msg.solve_ms) if msg.solve_ms else None,
            "bm": list(msg.barrier_ms) if msg.barrier_ms else None,
            "cp": msg.cpu_ms,
            "rss": msg.rss_bytes,
            "iso": list(msg.isolated),
            "l": [x for j, lag in sorted(msg.lag_ms.items()) for x in (j, lag)],
            **{c: getattr(msg, c) for c in _COUNTS},
        },
        use_bin_type=True,
    )


_FIELDS = frozenset(
    {"v", "T", "role", "i", "k", "w", "hz", "r", "h", "sm", "bm", "cp", "rss", "iso", "l"}
)
_FIELDS |= frozenset(_COUNTS)


def _by_neighbour(v: object, name: str, signed: bool = False) -> dict[int, float | None]:
    """[j, value, ...] pairs (map keys must be strings on this wire)."""
    if type(v) is not list or len(v) % 2:
        raise Rejected("type", f"{name} must be [j, value, ...]")
    out = {}
    for j, x in zip(v[::2], v[1::2], strict=True):
        if type(j) is not int or j < 0:
            raise Rejected("type", f"neighbour {j!r} in {name}")
        out[j] = number(x, f"{name} of {j}", optional=True, signed=signed)
    return out


def _pair(v: object, name: str) -> tuple[float, float] | None:
    if v is None:
        return None
    if type(v) is not list or len(v) != 2:
        raise Rejected("type", f"{name} must be [p50, p99] or nil")
    return number(v[0], name), number(v[1], name)


def decode(key: str, payload: bytes) -> HealthMsg:
    """Validate a report that arrived on `key`; raises Rejected on anything else."""
    parsed = keys.parse(key)
    if parsed.kind is not keys.Kind.HEALTH:
        raise Rejected("key", f"{parsed.kind} keys carry no health reports")
    obj = unpack(payload, _TAG, _FIELDS, _LIMITS, _MAX_PACKET)
    if obj["role"] != parsed.role or integer(obj, "i") != parsed.ids[0]:
        raise Rejected("sender", f"{obj['role']!r}/{obj['i']!r} on key {key!r}")
    rates = obj["r"]
    if type(rates) is not dict:
        raise Rejected("type", "rates must be a map")
    out_rates = {}
    for kind, r in rates.items():
        if type(r) is not list or len(r) != 3 or type(r[0]) is not int or r[0] < 0:
            raise Rejected("type", f"rate of {kind!r} must be [keys, puts/s, bytes/s]")
        out_rates[kind] = Rate(r[0], number(r[1], kind), number(r[2], kind))
    heard_ms = _by_neighbour(obj["h"], "age")
    isolated = obj["iso"]
    if type(isolated) is not list or any(type(j) is not int or j < 0 for j in isolated):
        raise Rejected("type", "isolated must be a list of agent ids")
    return HealthMsg(
        role=parsed.role or "",
        id=parsed.ids[0],
        step=integer(obj, "k", low=-1),
        window_s=number(obj["w"], "w") or 0.0,
        step_hz=number(obj["hz"], "hz") or 0.0,
        rates=out_rates,
        heard_ms=heard_ms,
        solve_ms=_pair(obj["sm"], "sm"),
        barrier_ms=_pair(obj["bm"], "bm"),
        cpu_ms=number(obj["cp"], "cp", optional=True),
        rss_bytes=integer(obj, "rss"),
        **{c: integer(obj, c) for c in _COUNTS},
        isolated=tuple(isolated),
        lag_ms=_by_neighbour(obj["l"], "lag", signed=True),
    )
