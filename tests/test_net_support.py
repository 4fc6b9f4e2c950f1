"""Helpers for the networking tests: free loopback ports, real Zenoh buses, waiting."""

import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from net.bus import Bus, ZenohBus
from net.session import ZenohConfig


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def peer_configs(count: int) -> list[ZenohConfig]:
    """Loopback peers: the first listens on a known port and the others connect only to
    it, so that any traffic between the others relies on gossip."""
    hub = endpoint(free_port())
    return [ZenohConfig(listen=[hub])] + [ZenohConfig(connect=[hub]) for _ in range(count - 1)]


@contextmanager
def zenoh_buses(count: int = 2) -> Iterator[list[ZenohBus]]:
    buses: list[ZenohBus] = []
    try:
        for cfg in peer_configs(count):
            buses.append(ZenohBus.open(cfg))
        yield buses
    finally:
        for bus in buses:
            bus.close()


def wait_until(predicate: Callable[[], bool], timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


_gates = iter(range(1_000_000))


def gate(receiver: Bus, sender: Bus, timeout: float = 3.0) -> None:
    """Return once `sender` has seen a token that `receiver` declared after its
    subscriptions: declarations travel in order, so those subscriptions are known to
    `sender` too and its next puts reach them."""
    key = f"gate/{next(_gates)}"
    seen = threading.Event()

    def on_change(_key: str, alive: bool) -> None:
        if alive:
            seen.set()

    token = receiver.declare_alive(key)
    watch = sender.watch_alive(key, on_change)
    try:
        assert seen.wait(timeout), "peer never became visible"
    finally:
        watch.undeclare()
        token.undeclare()


class Collector:
    """Thread-safe record of callback invocations."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.items: list[tuple] = []

    def __call__(self, *item: object) -> None:
        with self._cond:
            self.items.append(item)
            self._cond.notify_all()

    def wait_for(self, count: int, timeout: float = 3.0) -> list[tuple]:
        with self._cond:
            self._cond.wait_for(lambda: len(self.items) >= count, timeout)
            return list(self.items)
