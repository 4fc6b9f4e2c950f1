import logging
import statistics
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from net import keyexpr, keys
from net.bus import Bus, MemoryBus, MemoryHub, ZenohBus
from net.codec import Decoder, encode
from net.drops import LOGGER_NAME
from net.messages import AdmmMsg
from net.session import open_session
from tests.test_net_support import Collector, gate, peer_configs, zenoh_buses

EXPRS = ["a/b/c", "a/*/c", "a/*", "a/**", "**", "a/**/c", "**/c", "*/*/*", "a/b/**/c/**", "b/**"]
KEYS = ["a", "a/b", "a/b/c", "a/x/c", "a/b/c/d", "a/b/x/c", "a/b/c/c", "b", "c", "x/y/c"]


@pytest.mark.parametrize("expr", EXPRS)
def test_memory_matching_agrees_with_zenoh(expr):
    for key in KEYS:
        expected = zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key))
        assert keyexpr.matches(expr, key) == expected, (expr, key)


@pytest.mark.parametrize("expr", ["", "/a", "a/", "a//b", "a/b*", "a/$*", "a/?"])
def test_expressions_zenoh_refuses_are_refused(expr):
    with pytest.raises(ValueError):
        keyexpr.validate(expr, wildcards=True)


def test_publishing_on_a_wildcard_is_refused():
    with pytest.raises(ValueError):
        MemoryBus().publish("a/*", b"")


@pytest.fixture(params=["memory", "zenoh"])
def pair(request) -> Iterator[tuple[Bus, Bus]]:
    """Two buses that see each other: a receiver and a sender."""
    if request.param == "memory":
        hub = MemoryHub()
        a, b = MemoryBus(hub), MemoryBus(hub)
        yield a, b
        a.close()
        b.close()
    else:
        with zenoh_buses(2) as (a, b):
            yield a, b


def test_wildcard_subscriptions_get_exactly_their_keys(pair):
    receiver, sender = pair
    inbox, fleet = Collector(), Collector()
    receiver.subscribe(keys.admm_inbox("f", 2), inbox)
    receiver.subscribe("flotilla/f/**", fleet)
    gate(receiver, sender)
    sent = [
        keys.admm("f", 1, 3),
        keys.state("f", 2),
        "flotilla/g/admm/1/2",
        keys.admm("f", 1, 2),
        keys.admm("f", 3, 2),
    ]
    for n, key in enumerate(sent):
        sender.publish(key, bytes([n]))
    # The last publication is seen by both: everything before it has been delivered.
    assert inbox.wait_for(2) == [(keys.admm("f", 1, 2), b"\x03"), (keys.admm("f", 3, 2), b"\x04")]
    assert [k for k, _ in fleet.wait_for(4)] == [sent[0], sent[1], sent[3], sent[4]]


def test_undeclared_subscription_hears_nothing_more(pair):
    receiver, sender = pair
    gone, stays = Collector(), Collector()
    subscription = receiver.subscribe("t/x", gone)
    receiver.subscribe("t/**", stays)
    gate(receiver, sender)
    sender.publish("t/x", b"1")
    assert gone.wait_for(1) == [("t/x", b"1")]
    subscription.undeclare()
    subscription.undeclare()  # harmless twice
    gate(receiver, sender)
    sender.publish("t/x", b"2")
    assert len(stays.wait_for(2)) == 2
    assert gone.items == [("t/x", b"1")]


def test_payloads_arrive_byte_exact(pair):
    receiver, sender = pair
    got = Collector()
    receiver.subscribe("p/*", got)
    gate(receiver, sender)
    payloads = [b"", bytes(range(256)), b"\x00" * 5000]
    for n, p in enumerate(payloads):
        sender.publish(f"p/{n}", p)
    assert [p for _, p in got.wait_for(3)] == payloads


def test_liveliness_appears_and_disappears(pair):
    watcher, other = pair
    changes = Collector()
    before = other.declare_alive("flotilla/f/alive/plant/0")
    watcher.watch_alive("flotilla/f/alive/**", changes)
    assert changes.wait_for(1) == [("flotilla/f/alive/plant/0", True)]  # history
    token = other.declare_alive("flotilla/f/alive/agent/3")
    other.declare_alive("flotilla/g/alive/agent/3")  # another fleet: not watched
    assert changes.wait_for(2)[1] == ("flotilla/f/alive/agent/3", True)
    token.undeclare()
    assert changes.wait_for(3)[2] == ("flotilla/f/alive/agent/3", False)
    before.undeclare()
    assert changes.wait_for(4)[3] == ("flotilla/f/alive/plant/0", False)
    assert len(changes.items) == 4


def test_closing_a_bus_withdraws_its_tokens(pair):
    watcher, other = pair
    changes = Collector()
    watcher.watch_alive("alive/**", changes)
    other.declare_alive("alive/agent/1")
    other.declare_alive("alive/agent/2")
    assert len(changes.wait_for(2)) == 2
    other.close()
    assert sorted(changes.wait_for(4)[2:]) == [("alive/agent/1", False), ("alive/agent/2", False)]


def test_memory_delivery_is_synchronous_and_reentrant():
    """A plant that answers a command inside the callback, as the in-process run does."""
    hub = MemoryHub()
    agent, plant = MemoryBus(hub), MemoryBus(hub)
    states = Collector()
    thread_ids = []
    agent.subscribe("state/1", states)

    def on_cmd(key: str, payload: bytes) -> None:
        thread_ids.append(threading.get_ident())
        plant.publish("state/1", payload + b"!")

    plant.subscribe("cmd/*", on_cmd)
    agent.publish("cmd/1", b"go")
    # Already delivered when publish returns, in the publishing thread.
    assert states.items == [("state/1", b"go!")]
    assert thread_ids == [threading.get_ident()]


def test_memory_tokens_on_one_key_count_like_zenoh():
    hub = MemoryHub()
    a, b, watcher = MemoryBus(hub), MemoryBus(hub), MemoryBus(hub)
    changes = Collector()
    watcher.watch_alive("**", changes)
    first, second = a.declare_alive("k"), b.declare_alive("k")
    first.undeclare()
    assert changes.items == [("k", True)]
    second.undeclare()
    assert changes.items == [("k", True), ("k", False)]


def test_memory_bus_refuses_work_after_close():
    bus = MemoryBus()
    bus.close()
    with pytest.raises(RuntimeError):
        bus.publish("a", b"")
    with pytest.raises(RuntimeError):
        bus.subscribe("a", Collector())


class CountingSession:
    """A real zenoh session that counts publisher declarations."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self.declared: list[str] = []

    def declare_publisher(self, key: str, **options):
        self.declared.append(key)
        return self._session.declare_publisher(key, **options)

    def __getattr__(self, name: str):
        return getattr(self._session, name)


def test_zenoh_publishers_are_declared_once_per_key():
    receiver_cfg, sender_cfg = peer_configs(2)
    receiver = ZenohBus.open(receiver_cfg)
    counting = CountingSession(open_session(sender_cfg))
    sender = ZenohBus(counting)
    try:
        got = Collector()
        receiver.subscribe("c/*", got)
        gate(receiver, sender)
        for n in range(50):
            sender.publish(f"c/{n % 2}", bytes([n]))
        assert len(got.wait_for(50)) == 50
        assert sorted(counting.declared) == ["c/0", "c/1"]
    finally:
        sender.close()
        receiver.close()


def test_zenoh_callback_errors_are_logged_and_delivery_goes_on(caplog):
    with zenoh_buses(2) as (receiver, sender):
        got = Collector()

        def fragile(key: str, payload: bytes) -> None:
            if payload == b"bad":
                raise RuntimeError("boom")
            got(key, payload)

        receiver.subscribe("e/*", fragile)
        gate(receiver, sender)
        with caplog.at_level(logging.ERROR, logger=LOGGER_NAME):
            sender.publish("e/1", b"bad")
            sender.publish("e/1", b"good")
            assert got.wait_for(1) == [("e/1", b"good")]
        assert any("boom" in r.exc_text for r in caplog.records if r.exc_text)


def test_zenoh_peers_meet_through_gossip():
    """Two peers that only connect to a third still exchange data directly."""
    with zenoh_buses(3) as (_, b, c):
        got = Collector()
        c.subscribe("g/**", got)
        gate(c, b)
        b.publish("g/1", b"via gossip")
        assert got.wait_for(1) == [("g/1", b"via gossip")]


def test_zenoh_admm_packet_end_to_end():
    decoder = Decoder(n_q=2, n=13, n_x=6)
    with zenoh_buses(2) as (agent2, agent1):
        received = Collector()
        agent2.subscribe(
            keys.admm_inbox("f", 2), lambda key, payload: received(decoder.decode(key, payload, 0))
        )
        gate(agent2, agent1)
        w = np.linspace(-1, 1, 13)
        agent1.publish(keys.admm("f", 1, 2), encode(AdmmMsg(3, 1, 1, 2, w)))
        ((msg,),) = received.wait_for(1)
        assert (msg.step, msg.round, msg.sender, msg.receiver) == (3, 1, 1, 2)
        np.testing.assert_array_equal(msg.w, w)


def test_zenoh_one_way_latency(capsys):
    """About 200 packets of ADMM size, one at a time, between two sessions of this
    process; the figure is printed, and only asserted loosely."""
    payload = encode(AdmmMsg(100, 0, 1, 2, np.zeros(13)))
    with zenoh_buses(2) as (receiver, sender):
        arrived = threading.Event()
        stamps: list[float] = []

        def on_packet(_key: str, _payload: bytes) -> None:
            stamps.append(time.perf_counter())
            arrived.set()

        receiver.subscribe("lat/x", on_packet)
        gate(receiver, sender)
        latencies = []
        for _ in range(220):
            arrived.clear()
            sent = time.perf_counter()
            sender.publish("lat/x", payload)
            assert arrived.wait(2.0)
            latencies.append(stamps[-1] - sent)
        latencies = sorted(latencies[20:])  # the first few warm up the path
    median = statistics.median(latencies) * 1e6
    p99 = latencies[int(0.99 * len(latencies))] * 1e6
    with capsys.disabled():
        print(
            f"\nzenoh one way, {len(payload)} B, {len(latencies)} packets: "
            f"median {median:.0f} µs, p99 {p99:.0f} µs"
        )
    assert median < 20_000
