"""Emulated network links: loss, delay, jitter and a rate limit, on the receiving end.

The kernel here has no netem, so what a bad network does to packets is done in the
transport layer instead: every directed link i→j gets a `Link` at its receiver, which
decides each packet's fate as it arrives from the bus. A packet goes through, in order:

1. the rate limiter: it occupies the link for `size / rate` simulated seconds, after the
   packets before it; a packet that would have to wait while `queue` others already
   wait is dropped (tail drop);
2. loss: a packet is lost with probability `loss` after it has occupied the link, as on
   a radio link that carries a packet and then fails to decode it;
3. propagation: `delay` plus a jitter drawn uniformly in [-jitter, +jitter].

Durations are simulated seconds; `time_scale` (wall seconds per simulated second) turns
them into wall-clock due times.

Every packet draws from the link's random generator in the same pattern (a loss draw if
`loss` > 0, a jitter draw if `jitter` > 0), whether it is dropped or not, so that the
same seed and the same sequence of offers give the same loss and jitter per packet even
where wall-clock timing changes which packets the queue drops.

Ordering: by default a link never reorders its packets. Zenoh carries a link's packets
over one TCP connection, which delivers in order, so jitter shows up as head-of-line
blocking: a packet whose own delay would let it overtake waits for its predecessor.
`reorder=True` lets each packet keep its own delay, as datagrams over several paths
would (netem's behaviour). Constant delay never reorders either way.

Lockstep runs do not wait in wall time; `lockstep_fate` decides instead whether a packet
makes its round's deadline at all.
"""

import hashlib
import heapq
import itertools
import logging
import math
import random
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from net.drops import LOGGER_NAME, DropCounter

_log = logging.getLogger(LOGGER_NAME)

Clock = Callable[[], float]
Deliver = Callable[[str, bytes], None]
Pair = tuple[int, int]  # (sender, receiver)


@dataclass(frozen=True)
class LinkConfig:
    loss: float = 0.0  # probability that a packet is lost, in [0, 1]
    delay: float = 0.0  # simulated seconds of propagation delay
    jitter: float = 0.0  # simulated seconds, uniform in [-jitter, +jitter]; at most delay
    rate: float = math.inf  # bytes per simulated second
    queue: int = 64  # packets that may wait for the rate limiter; more are dropped
    reorder: bool = False  # whether jitter may let a packet overtake an earlier one
    # The window of simulated time [after, until) in which these conditions hold; outside
    # it the link is perfect (an outage of 30 s, say).
    after: float = 0.0
    until: float = math.inf

    def active_at(self, t: float) -> bool:
        return self.after <= t < self.until

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be in [0, 1], got {self.loss!r}")
        for name in ("delay", "jitter"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and non-negative, got {value!r}")
        if self.jitter > self.delay:
            raise ValueError(f"jitter {self.jitter!r} must not exceed delay {self.delay!r}")
        if not self.rate > 0:
            raise ValueError(f"rate must be positive (inf: unlimited), got {self.rate!r}")
        if isinstance(self.queue, bool) or not isinstance(self.queue, int) or self.queue < 0:
            raise ValueError(f"queue must be a non-negative int, got {self.queue!r}")
        if not (math.isfinite(self.after) and self.after >= 0 and self.until > self.after):
            raise ValueError(
                f"window [{self.after!r}, {self.until!r}) must be non-empty, from 0 on"
            )


def link_seed(seed: int, sender: int, receiver: int) -> int:
    """The seed of link sender→receiver's generator under a run's `seed`.

    A digest rather than `hash()`, which is salted per process, so that every process
    (and a lockstep replay) derives the same generator for the same link.
    """
    digest = hashlib.sha256(f"flotilla-link:{seed}:{sender}:{receiver}".encode()).digest()
    return int.from_bytes(digest[:8], "little")


def _draw(cfg: LinkConfig, rng: random.Random) -> tuple[bool, float]:
    """One packet's loss and propagation time (simulated seconds)."""
    lost = cfg.loss > 0 and rng.random() < cfg.loss
    propagation = cfg.delay + rng.uniform(-cfg.jitter, cfg.jitter) if cfg.jitter > 0 else cfg.delay
    # Rounding in uniform() must not make a packet arrive before it was sent.
    return lost, max(propagation, 0.0)


def lockstep_fate(
    cfg: LinkConfig, rng: random.Random, payload: bytes, deadline: float, t: float = 0.0
) -> bool:
    """Whether a packet sent at the start of a lockstep round arrives within `deadline`
    simulated seconds, the round's budget; a packet that would arrive later misses its
    round and counts as lost.

    The packet is taken to find the link idle: in lockstep each link carries one packet
    per round and nothing outlives its round, so there is no queue to wait in. Its
    latency is `size / rate` plus propagation (delay and jitter); an arrival exactly at
    the deadline makes it. Draws from `rng` as `Link.admit` does, so that a run replayed
    in lockstep with the same generator (see `link_seed`) loses the same packets.
    Outside the link's window (at simulated time `t`) the packet arrives, with no draw.
    """
    if not cfg.active_at(t):
        return True
    lost, propagation = _draw(cfg, rng)
    return not lost and len(payload) / cfg.rate + propagation <= deadline


class Link:
    """One directed link i→j as its receiver sees it."""

    def __init__(
        self,
        cfg: LinkConfig,
        seed: int,
        time_scale: float = 1.0,
        clock: Clock = time.monotonic,
        drops: DropCounter | None = None,
    ) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be finite and positive, got {time_scale!r}")
        self.cfg = cfg
        self.time_scale = time_scale
        self.drops = drops or DropCounter()
        self.offered = 0
        self.lost = 0
        self.overflow = 0
        self._clock = clock
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._free_at = -math.inf  # wall time at which the link has sent all it holds
        self._waiting: deque[float] = deque()  # wall start times of packets not yet sent
        self._last_due = -math.inf

    def admit(self, payload: bytes, now: float | None = None, t: float = 0.0) -> float | None:
        """Decide this packet's fate: None if it is dropped (counted as 'emulated-loss' or
        'emulated-queue'), else the wall-clock time at which it is to be delivered. At
        simulated time `t` outside the link's window it is delivered at once, no draw."""
        now = self._clock() if now is None else now
        cfg = self.cfg
        if not cfg.active_at(t):
            with self._lock:
                self.offered += 1
                return max(now, self._last_due) if not cfg.reorder else now
        with self._lock:
            self.offered += 1
            lost, propagation = _draw(cfg, self._rng)
            while self._waiting and self._waiting[0] <= now:
                self._waiting.popleft()
            start = max(now, self._free_at)
            if start > now and len(self._waiting) >= cfg.queue:
                self.overflow += 1
                reason, detail = "emulated-queue", f"{len(self._waiting)} packets waiting"
            else:
                if start > now:
                    self._waiting.append(start)
                self._free_at = start + len(payload) / cfg.rate * self.time_scale
                if not lost:
                    due = self._free_at + propagation * self.time_scale
                    if not cfg.reorder:
                        due = max(due, self._last_due)
                        self._last_due = due
                    return due
                self.lost += 1
                reason, detail = "emulated-loss", f"loss probability {cfg.loss}"
        self.drops.count(reason, detail)
        return None


@dataclass
class _Entry:
    link: Link
    delivered: int = 0
    bytes: int = 0
    closed: int = 0
    pending: int = 0  # in the heap
    in_flight: int = 0  # taken from the heap, being delivered


class LinkEmulator:
    """Wraps a delivery callback: packets go through `Link`s keyed by (sender, receiver)
    and are delivered when due, from one timer thread (a heap of due times), never
    blocking the caller.

    A packet that is due at once, on a link with nothing pending, is delivered in the
    caller's thread before `offer` returns: with default configurations the emulator
    hands every payload on untouched, without a thread hop. Links missing from a dict
    of configurations get the defaults; a callable is asked once per link.
    """

    def __init__(
        self,
        links: dict[Pair, LinkConfig] | Callable[[int, int], LinkConfig],
        seed: int,
        time_scale: float,
        deliver: Deliver,
        drops: DropCounter | None = None,
        clock: Clock = time.monotonic,
    ) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be finite and positive, got {time_scale!r}")
        self._links = dict(links) if isinstance(links, dict) else links
        self.seed = seed
        self.time_scale = time_scale
        self.drops = drops or DropCounter()
        self._deliver = deliver
        self._clock = clock
        self._cond = threading.Condition()
        self._entries: dict[Pair, _Entry] = {}
        # Entries are (due, seq, pair, key, payload): seq keeps equal due times in offer
        # order and spares comparing the rest.
        self._heap: list[tuple[float, int, Pair, str, bytes]] = []
        self._seq = itertools.count()
        self._thread: threading.Thread | None = None
        self._closed = False

    def _entry(self, pair: Pair) -> _Entry:
        entry = self._entries.get(pair)
        if entry is None:
            links = self._links
            cfg = links.get(pair, LinkConfig()) if isinstance(links, dict) else links(*pair)
            link = Link(cfg, link_seed(self.seed, *pair), self.time_scale, self._clock, self.drops)
            entry = self._entries[pair] = _Entry(link)
        return entry

    def offer(self, sender: int, receiver: int, key: str, payload: bytes, t: float = 0.0) -> None:
        """Hand in a packet that arrived at simulated time `t` (for the links' windows)."""
        pair = (sender, receiver)
        with self._cond:
            entry = self._entry(pair)
            closed = self._closed
            if closed:
                entry.link.offered += 1
                entry.closed += 1
            else:
                now = self._clock()
                due = entry.link.admit(payload, now, t)
                if due is None:
                    return
                if due > now or entry.pending or entry.in_flight:
                    heapq.heappush(self._heap, (due, next(self._seq), pair, key, payload))
                    entry.pending += 1
                    self._start_timer()
                    self._cond.notify()
                    return
                entry.delivered += 1
                entry.bytes += len(payload)
        if closed:
            self.drops.count("emulated-close", f"{key} offered after close")
            return
        self._deliver(key, payload)

    def _start_timer(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="link-emulator", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._closed and (not self._heap or self._heap[0][0] > self._clock()):
                    self._cond.wait(self._heap[0][0] - self._clock() if self._heap else None)
                if self._closed:
                    return
                now = self._clock()
                batch: list[tuple[_Entry, str, bytes]] = []
                while self._heap and self._heap[0][0] <= now:
                    _, _, pair, key, payload = heapq.heappop(self._heap)
                    entry = self._entries[pair]
                    entry.pending -= 1
                    entry.in_flight += 1
                    entry.delivered += 1
                    entry.bytes += len(payload)
                    batch.append((entry, key, payload))
            for _, key, payload in batch:
                try:
                    self._deliver(key, payload)
                except Exception:
                    _log.exception("delivery of an emulated packet on %s failed", key)
            with self._cond:
                for entry, _, _ in batch:
                    entry.in_flight -= 1

    def close(self) -> None:
        """Stop the timer thread; what is still pending is dropped ('emulated-close'), as
        is whatever is offered later."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            dropped, self._heap = self._heap, []
            for _, _, pair, _, _ in dropped:
                entry = self._entries[pair]
                entry.pending -= 1
                entry.closed += 1
            self._cond.notify_all()
            thread = self._thread
        # A delivery callback may close the emulator from the timer thread itself.
        if thread is not None and thread is not threading.current_thread():
            thread.join()
        for _, _, _, key, _ in dropped:
            self.drops.count("emulated-close", f"{key} pending at close")

    def stats(self) -> dict[Pair, dict[str, int]]:
        """Per link: packets offered, lost, dropped by the queue ('overflow') or by close
        ('closed'), delivered (handed to the callback) and still pending, and the bytes
        delivered."""
        with self._cond:
            return {
                pair: {
                    "offered": e.link.offered,
                    "lost": e.link.lost,
                    "overflow": e.link.overflow,
                    "closed": e.closed,
                    "delivered": e.delivered,
                    "pending": e.pending,
                    "bytes": e.bytes,
                }
                for pair, e in self._entries.items()
            }
