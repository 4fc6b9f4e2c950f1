"""A process's own clock, and the fleet's epoch agreed over the bus, for rounds on clocks
(`network.timing = "clock"`): step k starts at epoch + k·ΔT/speed on every process's
own clock, with no process that starts the rounds for the others.

Clocks are the processes' wall clocks (time.time(), NTP-disciplined on a real fleet);
`Clock.offset` shifts one on purpose, to show what offsets do. Packets carry their
sender's clock as microseconds modulo 2**32 (five bytes); the receiver's clock minus
that stamp is the link's delay plus the offset between the two clocks.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

import msgpack

from net import keys
from net.bus import Bus, Subscription
from net.drops import DropCounter

log = logging.getLogger("flotilla.clock")

_WRAP = 2**32  # µs: 71.6 minutes, far beyond any delay plus offset worth measuring


class Clock:
    """The wall clock of this process, plus `offset` seconds."""

    def __init__(self, offset: float = 0.0) -> None:
        if not math.isfinite(offset):
            raise ValueError(f"clock offset {offset!r} must be finite")
        self.offset = offset

    def now(self) -> float:
        return time.time() + self.offset

    def stamp(self) -> int:
        """Now, as a packet carries it."""
        return int(self.now() * 1e6) % _WRAP

    def lag(self, stamp: int) -> float:
        """Seconds from the sender's `stamp` to now on this clock: delay plus offset."""
        d = (self.stamp() - stamp) % _WRAP
        return (d - _WRAP if d >= _WRAP // 2 else d) * 1e-6

    def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            time.sleep(delay)


class FleetEpoch:
    """When step 0 begins, as every process of a fleet holds it.

    Every process answers `epoch/<role>/<i>` with the epoch it holds and puts it there
    once it has one. An agent whose neighbours are up asks all of them (`agree`): a
    fleet already under way, or about to start, answers, and it takes the earliest
    epoch. If nobody answers it proposes its own clock + `lead` and puts that. Two
    agents that propose at once (each before the other could answer) hear each other's
    put, and each takes the earlier one as long as its own has not come: the fleet
    settles on one epoch without a process that decides it for the others. A vehicle
    proposes nothing (`follow`): it takes the epoch of the first agent that has one,
    so that step 0 waits for a neighbourhood that is up, not for a vehicle alone."""

    def __init__(
        self, bus: Bus, fleet: str, role: str, i: int, clock: Clock, drops: DropCounter
    ) -> None:
        self.bus, self.clock, self.drops = bus, clock, drops
        self.key = keys.epoch(fleet, role, i)
        self._all = keys.epoch_all(fleet)
        self._epoch: float | None = None
        self._lock = threading.Lock()
        self._held = threading.Event()
        self._subs: list[Subscription] = [
            bus.subscribe(self._all, self._on_epoch),
            bus.declare_queryable(self.key, self._answer),
        ]

    def _decode(self, key: str, payload: bytes) -> float | None:
        try:
            value = msgpack.unpackb(payload, max_bin_len=0, max_str_len=0)
        except (ValueError, msgpack.UnpackException) as e:
            self.drops.count("epoch", f"{key}: not an epoch ({e})")
            return None
        # An epoch is a time on some clock of this fleet: within a day of ours.
        if type(value) is not float or not abs(value - self.clock.now()) < 86400.0:
            self.drops.count("epoch", f"{key}: {value!r} is not a time within a day of ours")
            return None
        return value

    def _on_epoch(self, key: str, payload: bytes) -> None:
        if key == self.key or (e := self._decode(key, payload)) is None:
            return
        with self._lock:
            mine = self._epoch
            if mine is None:
                self._epoch = e
                self._held.set()
            elif e < mine and self.clock.now() < mine:
                log.info("%s: the fleet's epoch is %.3f, not %.3f", self.key, e, mine)
                self._epoch = e

    def _answer(self, key: str) -> bytes | None:
        with self._lock:
            return None if self._epoch is None else msgpack.packb(self._epoch)

    def agree(self, lead: float, timeout: float = 1.0) -> float:
        """The epoch: the earliest one the fleet answers with, or now + `lead`."""
        heard = [
            e
            for key, payload in self.bus.get(self._all, timeout)
            if key != self.key and (e := self._decode(key, payload)) is not None
        ]
        with self._lock:
            held = [*heard, *([] if self._epoch is None else [self._epoch])]
            proposed = not held
            self._epoch = epoch = min(held) if held else self.clock.now() + lead
            self._held.set()
        if proposed:
            self.bus.publish(self.key, msgpack.packb(epoch))
        return epoch

    def follow(self, timeout: float) -> float | None:
        """The fleet's epoch, once a process that has one answers or puts it; None if
        none did within `timeout` s."""
        heard = [
            e
            for key, payload in self.bus.get(self._all, min(timeout, 1.0))
            if key != self.key and (e := self._decode(key, payload)) is not None
        ]
        with self._lock:
            if heard:
                self._epoch = min([*heard, *([] if self._epoch is None else [self._epoch])])
                self._held.set()
        if not self._held.wait(timeout):
            return None
        return self.epoch()

    def epoch(self) -> float:
        """The epoch held now: `agree` first. It may still move earlier until it comes."""
        with self._lock:
            if self._epoch is None:
                raise RuntimeError("no epoch yet: call agree() first")
            return self._epoch

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


@dataclass(frozen=True)
class ClockRounds:
    """Rounds on clocks (network.timing = "clock"): step k begins at epoch + k·period on
    each process's own clock, and its command and ADMM packets are due by `fraction` of
    the period later (docs/design.md, "Rounds on clocks", for the offsets this bears)."""

    period: float  # wall s a step: ΔT / speed
    fraction: float  # network.realtime_fraction
    lead: float  # wall s from a fleet's first agreement to its step 0
    clock: Clock

    def start(self, epoch: float, k: int) -> float:
        return epoch + k * self.period

    def deadline(self, epoch: float, k: int) -> float:
        return epoch + (k + self.fraction) * self.period

    def wait(self, epoch: float, k: int, since: float) -> float:
        """How long, from now, to wait for step k's packets or command: until the step's
        deadline, or a fraction f of a step after `since` (when this process had the
        step's state) if that came late; never past the next step's start."""
        now = self.clock.now()
        until = max(self.deadline(epoch, k), since + self.fraction * self.period)
        return max(0.0, min(until, self.start(epoch, k + 1)) - now)

    def step_at(self, epoch: float, t: float) -> int:
        """The step under way at time t on this clock (0 before the epoch)."""
        return max(0, math.floor((t - epoch) / self.period))

    def bound(self) -> float:
        """The largest delay plus clock offset from a sender whose packet is still in
        time, for a sender that sends as its step begins: the rest of the step is the
        solve's."""
        return self.fraction * self.period
