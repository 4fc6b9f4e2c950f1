import itertools
import math
import os
import random
import subprocess
import sys
import threading
import time

import pytest

from net.drops import DropCounter
from net.link import Link, LinkConfig, LinkEmulator, link_seed, lockstep_fate

PACKET = bytes(140)


def fates(cfg: LinkConfig, seed: int, n: int) -> list[bool]:
    link = Link(cfg, seed, clock=lambda: 0.0)
    return [link.admit(PACKET) is not None for _ in range(n)]


def wait_until(condition, timeout: float = 2.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.002)


class Recorder:
    """A delivery callback that notes what arrived, when and on which thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.got: list[tuple[str, bytes, float, int]] = []

    def __call__(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.got.append((key, payload, time.monotonic(), threading.get_ident()))

    def __len__(self) -> int:
        with self.lock:
            return len(self.got)


# --- configuration


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"loss": -0.1}, "loss"),
        ({"loss": 1.5}, "loss"),
        ({"loss": math.nan}, "loss"),
        ({"delay": -1.0}, "delay"),
        ({"delay": math.inf}, "delay"),
        ({"delay": 0.1, "jitter": -0.01}, "jitter"),
        ({"delay": 0.1, "jitter": 0.2}, "jitter"),
        ({"rate": 0.0}, "rate"),
        ({"rate": math.nan}, "rate"),
        ({"queue": -1}, "queue"),
        ({"queue": 2.5}, "queue"),
    ],
)
def test_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        LinkConfig(**kwargs)


def test_time_scale_must_be_positive():
    with pytest.raises(ValueError, match="time_scale"):
        Link(LinkConfig(), 0, time_scale=0.0)
    with pytest.raises(ValueError, match="time_scale"):
        LinkEmulator({}, 0, math.inf, lambda k, p: None)


# --- loss and reproducibility


def test_loss_fraction_is_within_three_sigma():
    n, p = 10_000, 0.3
    drops = DropCounter()
    link = Link(LinkConfig(loss=p), seed=1, clock=lambda: 0.0, drops=drops)
    lost = sum(link.admit(PACKET) is None for _ in range(n))
    assert abs(lost - n * p) <= 3 * math.sqrt(n * p * (1 - p))
    assert drops.snapshot() == {"emulated-loss": lost}
    assert link.lost == lost and link.offered == n


def test_same_seed_same_fates_other_seed_other_fates():
    cfg = LinkConfig(loss=0.3)
    assert fates(cfg, 5, 1000) == fates(cfg, 5, 1000)
    assert fates(cfg, 5, 1000) != fates(cfg, 6, 1000)


def test_link_seeds_differ_per_link_and_direction():
    seeds = {link_seed(3, i, j) for i in range(4) for j in range(4)}
    assert len(seeds) == 16
    assert link_seed(3, 0, 1) != link_seed(4, 0, 1)


def test_link_seed_does_not_depend_on_the_process():
    script = (
        "from net.link import Link, LinkConfig, link_seed\n"
        "link = Link(LinkConfig(loss=0.5), link_seed(11, 2, 3), clock=lambda: 0.0)\n"
        "print(''.join('x' if link.admit(b'p') is None else '.' for _ in range(64)))\n"
    )
    runs = set()
    for hashseed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": hashseed}
        out = subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
        )
        runs.add(out.stdout)
    link = Link(LinkConfig(loss=0.5), link_seed(11, 2, 3), clock=lambda: 0.0)
    here = "".join("x" if link.admit(b"p") is None else "." for _ in range(64))
    assert runs == {here + "\n"}


def test_loss_pattern_does_not_depend_on_queue_drops():
    # Every packet draws the same, so timing that makes the queue drop some packets
    # leaves the loss of the others as it was.
    free = Link(LinkConfig(loss=0.3), 9)
    tight = Link(LinkConfig(loss=0.3, rate=100.0, queue=0), 9)  # 1.4 s per packet
    for i in range(300):
        free_fate = free.admit(PACKET, now=float(i))
        overflow = tight.overflow
        tight_fate = tight.admit(PACKET, now=float(i))
        if tight.overflow == overflow:
            assert (tight_fate is None) == (free_fate is None)
    assert 0 < tight.overflow < 300


# --- delay and jitter


def test_delivery_times_lie_in_the_jitter_window():
    d, j, scale, now = 0.2, 0.05, 0.5, 100.0
    for reorder in (False, True):
        link = Link(LinkConfig(delay=d, jitter=j, reorder=reorder), 2, time_scale=scale)
        dues = [link.admit(PACKET, now=now) for _ in range(2000)]
        assert all(now + (d - j) * scale <= t <= now + (d + j) * scale for t in dues)
        if reorder:
            assert max(dues) - min(dues) > 1.8 * j * scale
        else:
            # Sent together, each waits for the latest before it.
            assert dues == sorted(dues)


def test_order_is_kept_unless_reordering_is_asked_for():
    cfg = LinkConfig(delay=0.1, jitter=0.1)
    kept = Link(cfg, 4)
    free = Link(LinkConfig(delay=0.1, jitter=0.1, reorder=True), 4)
    sent = [i * 0.01 for i in range(500)]
    kept_dues = [kept.admit(PACKET, now=t) for t in sent]
    free_dues = [free.admit(PACKET, now=t) for t in sent]
    assert kept_dues == sorted(kept_dues)
    assert free_dues != sorted(free_dues)
    # Holding a packet back for its predecessor only ever delays it.
    assert all(k >= f for k, f in zip(kept_dues, free_dues, strict=True))


def test_constant_delay_is_exact():
    link = Link(LinkConfig(delay=0.25), 0, time_scale=2.0)
    assert link.admit(PACKET, now=10.0) == 10.5


def test_timer_thread_delivers_delayed_packets_when_due():
    d, j, scale = 0.2, 0.1, 0.1  # 10 to 30 ms of wall time
    got = Recorder()
    emu = LinkEmulator({(1, 2): LinkConfig(delay=d, jitter=j)}, 0, scale, got)
    sent = []
    for i in range(20):
        sent.append(time.monotonic())
        emu.offer(1, 2, "k", bytes([i]))
    wait_until(lambda: len(got) == 20)
    emu.close()
    main = threading.get_ident()
    for t0, (_, _, t, ident) in zip(sent, got.got, strict=True):
        assert ident != main
        assert t >= t0 + (d - j) * scale
        assert t <= t0 + (d + j) * scale + 0.1  # slack for the scheduler
    assert [p for _, p, _, _ in got.got] == [bytes([i]) for i in range(20)]
    assert emu.stats()[(1, 2)] == {
        "offered": 20,
        "lost": 0,
        "overflow": 0,
        "closed": 0,
        "delivered": 20,
        "pending": 0,
        "bytes": 20,
    }


def test_defaults_deliver_in_the_callers_thread_untouched():
    got = Recorder()
    threads_before = threading.active_count()
    emu = LinkEmulator({}, 0, 1.0, got)
    payload = bytes(range(200))
    emu.offer(0, 1, "a/b", payload)
    assert len(got) == 1  # before offer returned
    key, delivered, _, ident = got.got[0]
    assert (key, ident) == ("a/b", threading.get_ident())
    assert delivered is payload
    assert threading.active_count() == threads_before
    emu.close()


def test_callback_errors_reach_the_caller_on_the_direct_path():
    def fail(key: str, payload: bytes) -> None:
        raise RuntimeError("boom")

    emu = LinkEmulator({}, 0, 1.0, fail)
    with pytest.raises(RuntimeError, match="boom"):
        emu.offer(0, 1, "k", b"x")


def test_a_failing_callback_does_not_stop_the_timer(caplog):
    got = Recorder()

    def deliver(key: str, payload: bytes) -> None:
        if payload == b"bad":
            raise RuntimeError("boom")
        got(key, payload)

    emu = LinkEmulator(lambda i, j: LinkConfig(delay=0.001), 0, 1.0, deliver)
    emu.offer(0, 1, "k", b"bad")
    emu.offer(0, 1, "k", b"good")
    wait_until(lambda: len(got) == 1)
    emu.close()
    assert "delivery of an emulated packet" in caplog.text


# --- rate limit


def test_rate_limit_spaces_back_to_back_packets():
    rate, scale = 125.0, 0.5  # 1 kbit/s; 140 B take 1.12 s of simulated time
    link = Link(LinkConfig(rate=rate, delay=0.05), 0, time_scale=scale)
    dues = [link.admit(PACKET, now=0.0) for _ in range(5)]
    spacing = 140 / rate * scale
    assert dues[0] == pytest.approx(spacing + 0.05 * scale)
    assert [b - a for a, b in itertools.pairwise(dues)] == pytest.approx([spacing] * 4)


def test_an_idle_link_sends_at_once_and_a_busy_one_queues():
    link = Link(LinkConfig(rate=100.0), 0)
    assert link.admit(bytes(100), now=0.0) == pytest.approx(1.0)
    assert link.admit(bytes(100), now=5.0) == pytest.approx(6.0)  # idle again
    assert link.admit(bytes(100), now=5.5) == pytest.approx(7.0)  # waits for the first


def test_queue_overflow_drops_the_tail_and_counts():
    drops = DropCounter()
    link = Link(LinkConfig(rate=125.0, queue=3), 0, drops=drops)
    fates_now = [link.admit(PACKET, now=0.0) for _ in range(10)]
    # One on the wire, three waiting, the rest dropped.
    assert [f is not None for f in fates_now] == [True] * 4 + [False] * 6
    assert link.overflow == 6 and drops.snapshot() == {"emulated-queue": 6}
    # Once the first has gone, one place in the queue is free again.
    assert link.admit(PACKET, now=1.2) == pytest.approx(5 * 1.12)
    assert link.admit(PACKET, now=1.2) is None


def test_rate_limited_emulator_delivers_at_the_link_rate():
    scale = 0.01  # 11.2 ms per packet
    got = Recorder()
    drops = DropCounter()
    emu = LinkEmulator({(0, 1): LinkConfig(rate=125.0, queue=4)}, 0, scale, got, drops)
    for i in range(8):
        emu.offer(0, 1, "k", bytes([i]) * 140)
    wait_until(lambda: len(got) == 5)
    emu.close()
    times = [t for _, _, t, _ in got.got]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert sum(gaps) / len(gaps) == pytest.approx(140 / 125 * scale, rel=0.3)
    stats = emu.stats()[(0, 1)]
    assert (stats["delivered"], stats["overflow"], stats["bytes"]) == (5, 3, 5 * 140)
    assert drops.snapshot() == {"emulated-queue": 3}


# --- close and concurrency


def test_close_drops_pending_and_stops_the_thread():
    got = Recorder()
    drops = DropCounter()
    emu = LinkEmulator(lambda i, j: LinkConfig(delay=10.0), 0, 1.0, got, drops)
    for i in range(5):
        emu.offer(i, 9, "k", b"x")
    timer = next(t for t in threading.enumerate() if t.name == "link-emulator")
    start = time.monotonic()
    emu.close()
    assert time.monotonic() - start < 1.0
    assert not timer.is_alive()
    emu.offer(0, 9, "k", b"late")
    emu.close()
    assert len(got) == 0
    assert drops.snapshot() == {"emulated-close": 6}
    assert emu.stats()[(0, 9)]["closed"] == 2
    assert all(s["pending"] == 0 for s in emu.stats().values())


def test_close_from_a_delivery_callback():
    emu: LinkEmulator

    def deliver(key: str, payload: bytes) -> None:
        emu.close()

    emu = LinkEmulator({(0, 1): LinkConfig(delay=0.001)}, 0, 1.0, deliver)
    emu.offer(0, 1, "k", b"x")
    emu.offer(0, 1, "k", b"y")
    wait_until(lambda: not any(t.name == "link-emulator" for t in threading.enumerate()))
    assert emu.stats()[(0, 1)]["delivered"] >= 1


def test_concurrent_offers_lose_nothing_and_keep_each_links_order():
    n_threads, n = 4, 500
    got = Recorder()
    cfg = LinkConfig(loss=0.1, delay=0.002, jitter=0.001)
    emu = LinkEmulator(lambda i, j: cfg, 7, 1.0, got)
    start = threading.Barrier(n_threads)

    def hammer(sender: int) -> None:
        start.wait()
        for k in range(n):
            emu.offer(sender, 0, f"own/{sender}", k.to_bytes(2, "little"))
            emu.offer(99, 0, "shared", k.to_bytes(2, "little"))

    threads = [threading.Thread(target=hammer, args=(s,)) for s in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wait_until(lambda: all(s["pending"] == 0 for s in emu.stats().values()))
    emu.close()
    stats = emu.stats()
    for sender in range(n_threads):
        s = stats[(sender, 0)]
        assert s["offered"] == n
        assert s["lost"] + s["delivered"] == n
        seq = [int.from_bytes(p, "little") for k, p, _, _ in got.got if k == f"own/{sender}"]
        assert seq == sorted(seq) and len(seq) == s["delivered"]
    shared = stats[(99, 0)]
    assert shared["offered"] == n_threads * n
    assert shared["lost"] + shared["delivered"] == n_threads * n
    assert len(got) == sum(s["delivered"] for s in stats.values())


# --- lockstep


def test_lockstep_fate_is_the_deadline():
    rng = random.Random(0)
    assert lockstep_fate(LinkConfig(delay=0.05), rng, PACKET, deadline=0.05)
    assert not lockstep_fate(LinkConfig(delay=0.06), rng, PACKET, deadline=0.05)
    # 140 B at 1 kbit/s take 1.12 s to send.
    assert lockstep_fate(LinkConfig(rate=125.0), rng, PACKET, deadline=1.2)
    assert not lockstep_fate(LinkConfig(rate=125.0), rng, PACKET, deadline=1.0)
    assert not lockstep_fate(LinkConfig(loss=1.0), rng, PACKET, deadline=math.inf)


def test_lockstep_jitter_across_the_deadline_misses_some_rounds():
    cfg = LinkConfig(delay=0.1, jitter=0.05)
    rng = random.Random(3)
    made = sum(lockstep_fate(cfg, rng, PACKET, deadline=0.1) for _ in range(4000))
    assert 1800 < made < 2200


def test_lockstep_loses_what_the_live_link_loses():
    cfg = LinkConfig(loss=0.3, delay=0.1, jitter=0.05)
    seed = link_seed(1, 0, 1)
    rng = random.Random(seed)
    lockstep = [lockstep_fate(cfg, rng, PACKET, deadline=math.inf) for _ in range(500)]
    assert lockstep == fates(cfg, seed, 500)
