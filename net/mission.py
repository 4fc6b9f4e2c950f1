"""A live mission change on `mission` (`flotilla mission`): from step `step` on, the
formation with `shape` and `side` changed, U_d `speed` (0: unchanged) and the path
`path` ({}: unchanged; else the scenario's [path] table, {kind, params}).

The change names a step, not a time of arrival: every process that hears it applies it
at that same step, so the fleet never flies two formations or two paths at once,
whenever the packet reached each one. A msgpack map under the fleet's schema version;
`decode` raises `Rejected` on anything malformed, as for every other packet.
`MissionQueue` holds what a process heard until its loop reaches a step boundary.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import msgpack

from net.drops import DropCounter
from net.maps import integer, number, unpack
from net.messages import SCHEMA_VERSION
from net.rejected import Rejected

_TAG = "mission"
_FIELDS = frozenset({"v", "T", "k", "f", "u", "p"})
# A formation change names a shape and a side; the other FormationConfig fields stay.
_FORMATION = {"shape": str, "side": float}
# A path change is a [path] table: its kind and its parameters (agents.paths.make_path).
_PATH = frozenset({"kind", "params"})
_LIMITS = {
    "max_bin_len": 0,
    "max_str_len": 256,  # a path kind, a parameter's name, a `file` path's name
    "max_array_len": 1024,  # a route's waypoints
    "max_map_len": 16,
    "max_ext_len": 0,
}
_MAX_PACKET = 16 * 1024


@dataclass(frozen=True)
class MissionMsg:
    step: int  # the first step flown with the change
    formation: dict[str, str | float]  # changed FormationConfig values (shape, side)
    speed: float  # U_d from `step` on; 0: unchanged
    path: dict[str, object] = field(default_factory=dict)  # {kind, params}; {}: unchanged

    def describe(self) -> str:
        """What changes, for a log line: `formation shape line, side 8; speed 0.5`."""
        parts = []
        if self.formation:
            parts.append("formation " + ", ".join(f"{k} {v}" for k, v in self.formation.items()))
        if self.speed:
            parts.append(f"speed {self.speed:g}")
        if self.path:
            kind = self.path.get("kind", "(the same kind)")
            parts.append(f"path {kind} {self.path.get('params', {})}")
        return "; ".join(parts)


def encode(msg: MissionMsg) -> bytes:
    return msgpack.packb(
        {
            "v": SCHEMA_VERSION,
            "T": _TAG,
            "k": msg.step,
            "f": msg.formation,
            "u": msg.speed,
            "p": msg.path,
        }
    )


def _plain(value: object, where: str) -> None:
    """A path parameter is a TOML value: a string, a bool, a finite number, or a list or
    table of them."""
    if type(value) in (str, bool, int):
        return
    if type(value) is float:
        if not math.isfinite(value):
            raise Rejected("value", f"path {where} {value!r} must be finite")
        return
    if type(value) is list:
        for k, v in enumerate(value):
            _plain(v, f"{where}[{k}]")
        return
    if type(value) is dict:
        for k, v in value.items():
            _plain(v, f"{where}.{k}")
        return
    raise Rejected("type", f"path {where} {value!r} is no TOML value")


def _path(path: object) -> dict[str, object]:
    if type(path) is not dict or not path.keys() <= _PATH:
        raise Rejected("field", f"path {path!r} may give only {sorted(_PATH)}")
    if "kind" in path and type(path["kind"]) is not str:
        raise Rejected("type", f"path kind {path['kind']!r} must be a string")
    params = path.get("params", {})
    if type(params) is not dict:
        raise Rejected("type", f"path params {params!r} must be a map")
    _plain(params, "params")
    return dict(path)


def decode(payload: bytes) -> MissionMsg:
    """Validate a change that arrived on the mission key; raises Rejected on anything else."""
    obj = unpack(payload, _TAG, _FIELDS, _LIMITS, _MAX_PACKET)
    step = integer(obj, "k")
    speed = number(obj["u"], "speed") or 0.0
    formation = obj["f"]
    if type(formation) is not dict or not formation.keys() <= _FORMATION.keys():
        raise Rejected("field", f"formation {formation!r} may change only {sorted(_FORMATION)}")
    for name, value in formation.items():
        kind = _FORMATION[name]
        ok = type(value) is str if kind is str else type(value) in (int, float)
        if not ok or (kind is float and not math.isfinite(value)):
            raise Rejected("type", f"formation {name} {value!r} must be a {kind.__name__}")
    path = _path(obj["p"])
    if not formation and not speed and not path:
        raise Rejected("value", "a change must name a formation, a speed or a path")
    return MissionMsg(
        step,
        {k: float(v) if _FORMATION[k] is float else v for k, v in formation.items()},
        speed,
        path,
    )


class MissionQueue:
    """The changes a process heard on the mission key, from the bus's thread, until its
    loop applies them at a step boundary (`apply`): so that no step sees two formations."""

    def __init__(self, drops: DropCounter) -> None:
        self._drops = drops
        self._lock = threading.Lock()
        self._heard: list[MissionMsg] = []

    def offer(self, key: str, payload: bytes) -> None:
        """The bus's callback: a change is kept, anything malformed dropped and counted."""
        try:
            msg = decode(payload)
        except Rejected as e:
            self._drops.count(e.reason, f"{key}: {e.detail}")
            return
        with self._lock:
            self._heard.append(msg)

    def apply(
        self, install: Callable[[MissionMsg], None], who: str, log: logging.Logger
    ) -> list[MissionMsg]:
        """Hand each change heard since the last call to `install`, in the order heard;
        one it refuses (ValueError) is logged with the reason, every other as applied.
        Returns those applied."""
        with self._lock:
            pending, self._heard = self._heard, []
        applied = []
        for m in pending:
            try:
                install(m)
            except ValueError as e:
                log.warning("%s: mission for step %d refused: %s", who, m.step, e)
                continue
            log.info("%s: mission applied from step %d: %s", who, m.step, m.describe())
            applied.append(m)
        return applied
