"""The health report: what a process counts, its round trip, and hostile input."""

from __future__ import annotations

import contextlib
import time

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from net import keys
from net.bus import MemoryBus
from net.drops import DropCounter
from net.health import _FIELDS, Health, decode, encode
from net.rejected import Rejected
from tests.test_fuzz import wire_values

KEY = keys.health("f", "agent", 3)


def reporter(bus: MemoryBus, period: float = 3600) -> Health:
    return Health(bus, "f", "agent", 3, neighbours=[2, 4], drops=DropCounter(), period=period)


def test_a_report_counts_puts_bytes_and_steps_per_key_class() -> None:
    bus = MemoryBus()
    health = reporter(bus, period=0.01)  # a mark every step or so
    try:
        for k in range(10):
            time.sleep(0.012)
            bus.publish(keys.cmd("f", 3), b"x" * 100)
            for j in (2, 4):
                bus.publish(keys.admm("f", 3, j), b"y" * 50)
            health.step(k, solve_ms=float(k), barrier_ms=1.0, cpu_ms=2.0)
        health.heard(2)
        health.heard(7)  # not a neighbour: ignored
        health.truncated = 1
        msg = decode(KEY, encode(health.report()))
    finally:
        health.close()
    assert (msg.role, msg.id, msg.step, msg.truncated) == ("agent", 3, 9, 1)
    assert msg.rates["cmd"].keys == 1 and msg.rates["admm"].keys == 2
    # Both classes over the same span: twice the admm puts, at half the size.
    assert msg.rates["admm"].puts_per_s == pytest.approx(2 * msg.rates["cmd"].puts_per_s)
    assert msg.rates["admm"].bytes_per_s == pytest.approx(msg.rates["cmd"].bytes_per_s)
    assert msg.rates["admm"].hz == pytest.approx(msg.rates["cmd"].hz)
    # Over the last few periods: the newest steps, the last one (9) among them.
    assert 0 <= msg.solve_ms[0] <= msg.solve_ms[1] and 8.5 < msg.solve_ms[1] <= 9
    assert msg.cpu_ms == 2.0 and msg.barrier_ms == (1.0, 1.0)
    assert msg.heard_ms[2] is not None and msg.heard_ms[2] >= 0 and msg.heard_ms[4] is None
    assert 7 not in msg.heard_ms
    assert msg.rss_bytes > 1e6


def test_a_fleet_that_just_began_stepping_has_its_rate_at_once() -> None:
    # Stepping starts late (a process waits for its peers first); two marks of steps
    # give the rate, long before the mark taken at the start leaves the window.
    health = reporter(MemoryBus(), period=0.05)
    try:
        time.sleep(0.2)
        for k in range(12):
            health.step(k)
            time.sleep(0.01)
        msg = health.report()
    finally:
        health.close()
    assert msg.step == 11 and 10 < msg.step_hz < 110  # a step every 10 ms or more; 0 before


def test_a_report_on_another_processs_key_is_rejected() -> None:
    bus = MemoryBus()
    health = reporter(bus)
    try:
        payload = encode(health.report())
    finally:
        health.close()
    for key in (keys.health("f", "agent", 4), keys.health("f", "plant", 3)):
        with pytest.raises(Rejected) as e:
            decode(key, payload)
        assert e.value.reason == "sender"
    with pytest.raises(Rejected):
        decode(keys.state("f", 3), payload)


def _tampered(**changes: object) -> bytes:
    bus = MemoryBus()
    health = reporter(bus)
    try:
        obj = msgpack.unpackb(encode(health.report()), raw=False)
    finally:
        health.close()
    obj.update(changes)
    return msgpack.packb(obj, use_bin_type=True)


@pytest.mark.parametrize(
    "changes",
    [
        {"v": 2},
        {"T": "state"},
        {"k": -2},
        {"k": 1.5},
        {"rss": True},
        {"cp": float("nan")},
        {"w": -1.0},
        {"sm": [1.0]},
        {"r": {"cmd": [1, 2.0]}},
        {"r": {"cmd": [-1, 2.0, 3.0]}},
        {"r": []},
        {"h": [2]},
        {"h": [-1, 3.0]},
        {"extra": 1},
    ],
)
def test_malformed_reports_are_rejected(changes: dict) -> None:
    with pytest.raises(Rejected):
        decode(KEY, _tampered(**changes))


@given(st.dictionaries(st.sampled_from(sorted(_FIELDS)), wire_values, max_size=16))
def test_random_fields_only_ever_raise_rejected_or_decode_to_a_valid_report(fields) -> None:
    payload = _tampered(**fields)
    with contextlib.suppress(Rejected):
        msg = decode(KEY, payload)
        assert msg.step >= -1 and msg.rss_bytes >= 0 and msg.window_s >= 0
        assert all(r.keys >= 0 and r.puts_per_s >= 0 for r in msg.rates.values())
