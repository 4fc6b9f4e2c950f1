"""The cost of the wire: what a message costs over the fleet's Zenoh bus when nothing
else is done with it.

Two processes on this machine take turns, as a fleet's shells do: each receives on
zenoh's callback thread, wakes its main thread, which publishes the answer (`ZenohBus`,
express puts with congestion control on block, a packet of an ADMM packet's size). The
CPU time of both processes over the rounds, every thread included, divided by the
messages, is the least that `flotilla bench rounds`' CPU per message can be on this
machine and this binding: a fleet adds decoding, checks, barriers, the plant's physics
and its journal to it.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass

import numpy as np

from net.bus import ZenohBus
from net.session import ZenohConfig

PING, PONG = "flotilla/wire/ping", "flotilla/wire/pong"
# An ADMM packet of the marine fleet on the wire (140 B).
PACKET = 140
_START_TIMEOUT = 10.0  # s for the other process to answer at all
_ROUND_TIMEOUT = 2.0  # s for one answer, once it does


@dataclass(frozen=True)
class WireCost:
    rounds: int
    size: int  # bytes a message
    cpu_per_message_us: float  # both ends and every thread, per message
    ping_cpu_per_round_us: float  # one put, one delivery, one wake-up of the main thread
    pong_cpu_per_round_us: float
    one_way_us_median: float  # half a round trip
    one_way_us_p99: float


# A message's first byte: a round, the first measured round, the end.
ROUND, START, END = 0, 1, 2


class _Side:
    """One end: a bus, a publisher, and a main thread woken by every delivery."""

    def __init__(self, cfg: ZenohConfig, listen_to: str) -> None:
        self.bus = ZenohBus.open(cfg)
        self._got = threading.Event()
        self.last = ROUND  # the first byte of the last message
        self.bus.subscribe(listen_to, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        self.last = payload[0]
        self._got.set()

    def wait(self, timeout: float) -> bool:
        got = self._got.wait(timeout)
        self._got.clear()
        return got


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(rounds: int = 2000, size: int = PACKET) -> WireCost:
    """Ping-pong `rounds` messages each way with a process of its own; raises
    RuntimeError when the other process does not answer."""
    if rounds < 10:
        raise ValueError(f"rounds: at least 10, got {rounds}")
    port = _free_port()
    ping = _Side(ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"]), PONG)
    pong = subprocess.Popen(
        [sys.executable, "-m", "sim.experiments.wire", str(port), str(size)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        payload, start = bytes(size), bytes([START]) + bytes(size - 1)
        deadline = time.monotonic() + _START_TIMEOUT
        while True:  # until the other end is there and answers
            ping.bus.publish(PING, payload)
            if ping.wait(0.05):
                break
            if time.monotonic() > deadline or pong.poll() is not None:
                raise RuntimeError("the other process of the wire benchmark never answered")
        time.sleep(0.2)  # the answers to pings sent before the link was up
        ping.wait(0)
        warm = max(rounds // 10, 10)
        rtt = np.empty(rounds)
        for r in range(-warm, rounds):
            if r == 0:
                cpu = time.process_time()
            t0 = time.perf_counter()
            ping.bus.publish(PING, start if r == 0 else payload)
            if not ping.wait(_ROUND_TIMEOUT):
                raise RuntimeError(f"no answer within {_ROUND_TIMEOUT:g} s in round {r}")
            if r >= 0:
                rtt[r] = time.perf_counter() - t0
        ping_cpu = time.process_time() - cpu
        ping.bus.publish(PING, bytes([END]))
        out, _ = pong.communicate(timeout=_START_TIMEOUT)
        if not out.strip():
            raise RuntimeError("the other process of the wire benchmark said nothing")
        pong_cpu = json.loads(out.strip().splitlines()[-1])["cpu_s"]
    finally:
        if pong.poll() is None:
            pong.kill()
            pong.wait()
        ping.bus.close()
    return WireCost(
        rounds,
        size,
        (ping_cpu + pong_cpu) / (2 * rounds) * 1e6,
        ping_cpu / rounds * 1e6,
        pong_cpu / rounds * 1e6,
        float(np.median(rtt)) / 2 * 1e6,
        float(np.percentile(rtt, 99)) / 2 * 1e6,
    )


def _pong(port: int, size: int) -> None:
    """The answering end: every ping, once its main thread is woken, gets a pong; the
    CPU time of the measured rounds goes to stdout."""
    side = _Side(ZenohConfig(listen=[], connect=[f"tcp/127.0.0.1:{port}"]), PING)
    payload = bytes(size)
    cpu = None
    while side.wait(_START_TIMEOUT) and side.last != END:
        if side.last == START:
            cpu = time.process_time()
        side.bus.publish(PONG, payload)
    if cpu is not None:
        print(json.dumps({"cpu_s": time.process_time() - cpu}))
    side.bus.close()


def describe(cost: WireCost) -> str:
    return (
        f"wire: {cost.rounds} round trips of {cost.size} B between two processes over Zenoh\n"
        f"  CPU per message {cost.cpu_per_message_us:.1f} us (both ends, every thread); per "
        f"round {cost.ping_cpu_per_round_us:.1f} us at one end, {cost.pong_cpu_per_round_us:.1f}"
        f" us at the other\n"
        f"  one way {cost.one_way_us_median:.0f} us median, {cost.one_way_us_p99:.0f} us p99"
    )


def as_json(cost: WireCost) -> dict:
    return asdict(cost)


if __name__ == "__main__":
    _pong(int(sys.argv[1]), int(sys.argv[2]))
