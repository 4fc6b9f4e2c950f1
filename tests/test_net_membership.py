import threading
import time

from net import keys
from net.bus import MemoryBus, MemoryHub
from net.membership import Membership
from tests.test_net_support import wait_until, zenoh_buses

FLEET = "f"
PREFIX = keys.prefix(FLEET)


def test_tracks_tokens_declared_before_and_after():
    hub = MemoryHub()
    plant, agent, me = MemoryBus(hub), MemoryBus(hub), MemoryBus(hub)
    plant.declare_alive(keys.alive(FLEET, "plant", 0))
    members = Membership(me, PREFIX)
    assert members.alive() == {"plant/0"}
    token = agent.declare_alive(keys.alive(FLEET, "agent", 2))
    assert members.alive() == {"plant/0", "agent/2"}
    token.undeclare()
    assert members.alive() == {"plant/0"}
    plant.close()
    assert members.alive() == set()


def test_other_fleets_and_malformed_tokens_are_ignored():
    hub = MemoryHub()
    other, me = MemoryBus(hub), MemoryBus(hub)
    other.declare_alive(keys.alive("g", "agent", 1))
    other.declare_alive(f"{PREFIX}/alive/robot/1")
    members = Membership(me, PREFIX)
    assert members.alive() == set()
    assert members.drops.snapshot() == {"key": 1}


def test_wait_for_times_out_when_a_peer_is_missing():
    hub = MemoryHub()
    MemoryBus(hub).declare_alive(keys.alive(FLEET, "agent", 1))
    members = Membership(MemoryBus(hub), PREFIX)
    start = time.monotonic()
    assert not members.wait_for({"agent/1", "agent/2"}, timeout=0.1)
    assert time.monotonic() - start >= 0.09


def test_wait_for_returns_when_the_last_peer_comes_up():
    hub = MemoryHub()
    members = Membership(MemoryBus(hub), PREFIX)
    late = MemoryBus(hub)
    timer = threading.Timer(0.05, late.declare_alive, args=(keys.alive(FLEET, "plant", 0),))
    timer.start()
    start = time.monotonic()
    assert members.wait_for({"plant/0"}, timeout=5.0)
    assert time.monotonic() - start < 1.0
    timer.join()


def test_closed_membership_stops_tracking():
    hub = MemoryHub()
    members = Membership(MemoryBus(hub), PREFIX)
    members.close()
    MemoryBus(hub).declare_alive(keys.alive(FLEET, "agent", 1))
    assert members.alive() == set()


def test_over_zenoh_peers_are_seen_coming_and_going():
    with zenoh_buses(3) as (logger, agent, plant):
        agent.declare_alive(keys.alive(FLEET, "agent", 0))
        members = Membership(logger, PREFIX)
        plant_token = plant.declare_alive(keys.alive(FLEET, "plant", 0))
        assert members.wait_for({"agent/0", "plant/0"}, timeout=3.0)
        plant_token.undeclare()
        assert wait_until(lambda: members.alive() == {"agent/0"})
        agent.close()  # the process going away takes its token with it
        assert wait_until(lambda: members.alive() == set())
        members.close()
