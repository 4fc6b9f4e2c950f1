import json
import time

import pytest
import zenoh

from net.bus import ZenohBus
from net.session import ZenohConfig, open_session
from tests.test_net_support import Collector, endpoint, free_port, gate


def test_default_is_a_loopback_peer_without_multicast():
    cfg = ZenohConfig()
    assert cfg.mode == "peer"
    assert cfg.listen == ["tcp/127.0.0.1:0"]
    assert cfg.to_json()["scouting"]["multicast"] == {"enabled": False}
    assert cfg.to_json()["scouting"]["gossip"] == {"enabled": True}


@pytest.mark.parametrize("mode", ["peer", "client", "router"])
@pytest.mark.parametrize("multicast", [False, True])
def test_every_config_is_accepted_by_zenoh(mode, multicast):
    cfg = ZenohConfig(mode=mode, connect=["tcp/127.0.0.1:7447"], multicast=multicast)
    zenoh.Config.from_json5(json.dumps(cfg.to_json()))  # raises on an unknown field


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mode": "broker"},
        {"listen": ["127.0.0.1:7447"]},
        {"connect": ["localhost"]},
        {"mode": "client"},
    ],
)
def test_invalid_configs_are_refused(kwargs):
    with pytest.raises(ValueError):
        ZenohConfig(**kwargs)


def test_router_opens_at_once_and_relays_between_clients():
    router_endpoint = endpoint(free_port())
    start = time.monotonic()
    router = open_session(ZenohConfig(mode="router", listen=[router_endpoint]))
    opened_in = time.monotonic() - start
    buses = [
        ZenohBus.open(ZenohConfig(mode="client", listen=[], connect=[router_endpoint]))
        for _ in range(2)
    ]
    try:
        assert opened_in < 0.3  # not the 0.5 s scouting delay
        receiver, sender = buses
        got = Collector()
        receiver.subscribe("r/*", got)
        gate(receiver, sender)
        sender.publish("r/1", b"through the router")
        assert got.wait_for(1) == [("r/1", b"through the router")]
    finally:
        for bus in buses:
            bus.close()
        router.close()


def test_a_client_without_its_router_fails_to_open():
    with pytest.raises(zenoh.ZError):
        open_session(ZenohConfig(mode="client", listen=[], connect=[endpoint(free_port())]))
