"""msgpack encoding of the messages, and validation of everything received.

A packet is a msgpack map with one-or-two-letter keys. Float arrays travel as raw
little-endian float64 bytes (`bin`) next to their explicit shape (`<key>s`), so 13
coefficients cost 104 bytes plus a few of framing. Nothing from the wire reaches the
caller unless it passed every check below; everything else raises `Rejected`.
"""

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass

import msgpack
import numpy as np

from net import keys
from net.drops import DropCounter
from net.messages import (
    SCHEMA_VERSION,
    AdmmMsg,
    CmdMsg,
    EstimateMsg,
    Message,
    MetricsMsg,
    StateMsg,
    StatusMsg,
    TraceMsg,
)
from net.rejected import Rejected

__all__ = ["WIRE_DTYPES", "Decoder", "Rejected", "encode", "receive"]

_ARRAY = np.ndarray
_WIRE_DTYPE = np.dtype("<f8")
# A sender may put float arrays on the wire in single precision (network.encoding) where
# bytes are dear; the receiver tells them apart by size, as it knows every shape.
WIRE_DTYPES = {"f64": _WIRE_DTYPE, "f32": np.dtype("<f4")}
# Slack above the largest array payload for header, keys and shapes; a real command
# packet has about 80 bytes of them.
_HEADER_ALLOWANCE = 256


@dataclass(frozen=True)
class _Field:
    attr: str
    wire: str
    kind: type  # int, float, bool or np.ndarray


@dataclass(frozen=True)
class _Schema:
    cls: type
    tag: str
    fields: tuple[_Field, ...]
    key_ids: tuple[str, ...]  # the attributes that must equal the ids in the key
    header: bool = True  # a packet of its own ("v", "T"), or nested in another message

    def wire_keys(self) -> frozenset[str]:
        names = {"v", "T"} if self.header else set()
        for f in self.fields:
            names.add(f.wire)
            if f.kind is _ARRAY:
                names.add(f.wire + "s")
        return frozenset(names)


_STATE = _Schema(
    StateMsg,
    "state",
    (
        _Field("step", "k", int),
        _Field("t", "t", float),
        _Field("vehicle", "i", int),
        _Field("x", "x", _ARRAY),
    ),
    ("vehicle",),
)
_ADMM = _Schema(
    AdmmMsg,
    "a",  # one letter: the packet that goes out most keeps within 160 bytes with its time
    (
        _Field("step", "k", int),
        _Field("round", "r", int),
        _Field("sender", "i", int),
        _Field("receiver", "j", int),
        _Field("w", "w", _ARRAY),
        _Field("sent", "c", int),
    ),
    ("sender", "receiver"),
)
_ESTIMATE = _Schema(
    EstimateMsg,
    "estimate",
    (
        _Field("step", "k", int),
        _Field("sender", "i", int),
        _Field("receiver", "j", int),
        _Field("q", "pt", _ARRAY),
        _Field("s", "s", float),
    ),
    ("sender", "receiver"),
)
_METRICS = _Schema(
    MetricsMsg,
    "metrics",
    (
        _Field("step", "k", int),
        _Field("sender", "i", int),
        _Field("solve_ms", "sm", float),
        _Field("compute_ms", "cm", float),
        _Field("barrier_ms", "bm", float),
        _Field("bytes_sent", "bs", int),
        _Field("fallbacks", "fb", int),
        _Field("dropped", "dr", int),
        _Field("cpu_ms", "cp", float),
        _Field("local_cpu_ms", "lc", float),
        _Field("truncated", "tr", int),
    ),
    ("sender",),
)
# An agent's metrics of its previous step ride on its next command (None on its first):
# one put a step fewer, to the same receivers. Only the last step's go out on their own.
_RIDING_METRICS = _Schema(MetricsMsg, "metrics", _METRICS.fields, ("sender",), header=False)
_CMD = _Schema(
    CmdMsg,
    "cmd",
    (
        _Field("step", "k", int),
        _Field("t0", "t", float),
        _Field("sender", "i", int),
        _Field("degree", "d", int),
        _Field("horizon", "h", float),
        _Field("y", "y", _ARRAY),
        _Field("s", "s", _ARRAY),
        _Field("frame", "fr", _ARRAY),
        _Field("fallback", "f", bool),
        _Field("metrics", "m", MetricsMsg),
    ),
    ("sender",),
)
_STATUS = _Schema(
    StatusMsg,
    "status",
    (_Field("step", "k", int), _Field("vehicle", "i", int), _Field("holding", "h", bool)),
    ("vehicle",),
)
_TRACE = _Schema(
    TraceMsg,
    "trace",
    (
        _Field("step", "k", int),
        _Field("vehicle", "i", int),
        _Field("t", "t", _ARRAY),
        _Field("q", "q", _ARRAY),
        _Field("u", "u", _ARRAY),
        _Field("s", "p", _ARRAY),
        _Field("s_dot", "sd", _ARRAY),
        _Field("x", "x", _ARRAY),
        _Field("fallback", "f", bool),
        _Field("late", "l", bool),
        _Field("holding", "h", bool),
    ),
    ("vehicle",),
)
_BY_CLASS = {s.cls: s for s in (_STATE, _ADMM, _ESTIMATE, _CMD, _METRICS, _STATUS, _TRACE)}
# The last plan an agent hands to a neighbour that rejoins is the command it sent.
_BY_KIND = {
    keys.Kind.STATE: _STATE,
    keys.Kind.ADMM: _ADMM,
    keys.Kind.ESTIMATE: _ESTIMATE,
    keys.Kind.CMD: _CMD,
    keys.Kind.METRICS: _METRICS,
    keys.Kind.SPLINE: _CMD,
    keys.Kind.STATUS: _STATUS,
    keys.Kind.TRACE: _TRACE,
}
_TO_WIRE: dict[type, Callable[[object], object]] = {
    int: operator.index,  # refuses floats instead of truncating them
    float: float,
    bool: bool,
}


def encode(msg: Message, wire: np.dtype = _WIRE_DTYPE) -> bytes:
    """The packet of `msg`, its float arrays as `wire` (one of WIRE_DTYPES)."""
    return msgpack.packb(_wire_map(msg, _BY_CLASS[type(msg)], wire), use_bin_type=True)


def _wire_map(msg: Message, schema: _Schema, wire: np.dtype) -> dict[str, object]:
    out: dict[str, object] = {"v": SCHEMA_VERSION, "T": schema.tag} if schema.header else {}
    for f in schema.fields:
        value = getattr(msg, f.attr)
        if f.kind is MetricsMsg:
            out[f.wire] = None if value is None else _wire_map(value, _RIDING_METRICS, wire)
        elif f.kind is _ARRAY:
            if wire is _WIRE_DTYPE:
                a = np.ascontiguousarray(value, dtype=wire)
            else:
                # Beyond float32's range a value becomes inf, which every receiver
                # rejects and counts: nothing to warn about at the sender.
                with np.errstate(over="ignore"):
                    a = np.ascontiguousarray(value, dtype=wire)
            out[f.wire] = a.tobytes()
            out[f.wire + "s"] = list(a.shape)
        else:
            out[f.wire] = _TO_WIRE[f.kind](value)
    return out


class Decoder:
    """Decodes packets for a receiver that expects n_q outputs, n spline coefficients and
    n_x state entries, and for traces n_sub substeps of n_u inputs; anything else is
    rejected. A receiver that gives no n_sub takes no traces (their shape is unknown).

    Everything that does not depend on the packet is worked out here, once: the bounds,
    each kind's expected wire keys, and the keys already seen (a process hears the same
    few keys every step)."""

    # A hostile sender could use a new key per packet: the cache then starts afresh.
    _MAX_KEYS = 4096

    def __init__(self, n_q: int, n: int, n_x: int, n_sub: int = 0, n_u: int = 1) -> None:
        if min(n_q, n, n_x) < 1:
            raise ValueError("n_q, n and n_x must be positive")
        if n_sub < 0 or n_u < 1:
            raise ValueError("n_sub must be non-negative and n_u positive")
        self.n = n
        shapes = {
            "x": (n_x,),
            "w": (n,),
            "pt": (n_q,),  # an estimate's point (a trace's `q` is per substep)
            "y": (n_q, n),
            "s": (n,),
            "fr": (n_q + 1,),
            # A trace's arrays are per substep (its `s` goes as "p": not a spline's).
            "t": (n_sub,),
            "q": (n_sub, n_q),
            "u": (n_sub, n_u),
            "p": (n_sub,),
            "sd": (n_sub,),
        }
        # By field, not by name: a trace's `s` is not a command's.
        self._shapes = {
            f: shapes[f.wire] for s in _BY_CLASS.values() for f in s.fields if f.kind is _ARRAY
        }
        self._takes_traces = n_sub > 0
        self._by_size = {float(d.itemsize): d for d in WIRE_DTYPES.values()}
        trace_floats = n_sub * (3 + n_q + n_u) + n_x
        biggest_array = _WIRE_DTYPE.itemsize * max(n_q * n, n_x, n_sub * max(n_q, n_u))
        self.max_packet = _HEADER_ALLOWANCE + _WIRE_DTYPE.itemsize * max(
            n_q * n + n + n_q + 1, n_x, trace_floats
        )
        # Bounds that msgpack enforces while parsing, before it allocates anything.
        self._limits = {
            "max_bin_len": biggest_array,
            "max_str_len": 16,  # the longest type tag is 7 characters
            "max_array_len": 2,  # only shapes are arrays, at most 2-D
            "max_map_len": 19,  # a command has 15 entries, a trace 19
            "max_ext_len": 0,
        }
        self._wire_keys = {
            schema: schema.wire_keys() for schema in (*_BY_CLASS.values(), _RIDING_METRICS)
        }
        self._keys: dict[str, tuple[_Schema, tuple[int, ...]]] = {}

    def decode(self, key: str, payload: bytes, current_step: int) -> Message:
        """Validate a packet that arrived on `key`; packets for steps before
        `current_step` are stale. Raises Rejected on anything but a valid message."""
        if len(payload) > self.max_packet:
            raise Rejected("size", f"{len(payload)} bytes > {self.max_packet}")
        schema, ids = self._keys.get(key) or self._key(key)
        obj = self._unpack(payload)
        self._check_header(obj, schema)
        msg = self._message(obj, schema)
        for attr, expected in zip(schema.key_ids, ids, strict=True):
            if getattr(msg, attr) != expected:
                raise Rejected("sender", f"{attr}={getattr(msg, attr)} on key {key!r}", msg)
        if msg.step < current_step:
            raise Rejected("stale", f"step {msg.step} < current {current_step}")
        return msg

    def _key(self, key: str) -> tuple[_Schema, tuple[int, ...]]:
        parsed = keys.parse(key)
        schema = _BY_KIND.get(parsed.kind)
        if schema is None:
            raise Rejected("key", f"{parsed.kind} keys carry no messages")
        if schema is _TRACE and not self._takes_traces:
            raise Rejected("key", f"{key!r}: this receiver takes no traces")
        if len(self._keys) >= self._MAX_KEYS:
            self._keys.clear()
        self._keys[key] = (schema, parsed.ids)
        return schema, parsed.ids

    def _unpack(self, payload: bytes) -> dict:
        try:
            obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, **self._limits)
        except ValueError as e:  # msgpack's own errors and UnicodeDecodeError derive from it
            raise Rejected("malformed", f"{type(e).__name__}: {e}") from None
        if not isinstance(obj, dict):
            raise Rejected("malformed", f"not a map but {type(obj).__name__}")
        return obj

    def _check_header(self, obj: dict, schema: _Schema) -> None:
        # The version goes first: another version may legitimately have other fields.
        version = obj.get("v")
        if type(version) is not int or version != SCHEMA_VERSION:
            raise Rejected("version", f"{version!r} != {SCHEMA_VERSION}")
        tag = obj.get("T")
        if tag != schema.tag:
            raise Rejected("type", f"message type {tag!r} on a {schema.tag} key")
        self._check_keys(obj, schema)

    def _check_keys(self, obj: dict, schema: _Schema) -> None:
        expected = self._wire_keys[schema]
        if obj.keys() == expected:
            return
        if missing := expected - obj.keys():
            raise Rejected("field", f"missing {sorted(missing)}")
        raise Rejected("field", f"unexpected {sorted(obj.keys() - expected)}")

    def _message(self, obj: dict, schema: _Schema) -> Message:
        values = {f.attr: self._field(obj, f) for f in schema.fields}
        self._check_values(schema, values)
        return schema.cls(**values)

    def _field(self, obj: dict, f: _Field) -> object:
        if f.kind is _ARRAY:
            return self._array(obj, f)
        raw = obj[f.wire]
        # bool is an int subclass in Python: exact type checks keep True out of a step.
        if f.kind is float and type(raw) in (float, int):
            value = float(raw)
            if not math.isfinite(value):
                raise Rejected("nonfinite", f"{f.attr}={value}")
            return value
        if f.kind is MetricsMsg:
            return self._riding_metrics(raw)
        if type(raw) is not f.kind:
            raise Rejected("type", f"{f.attr} must be {f.kind.__name__}, not {type(raw).__name__}")
        return raw

    def _riding_metrics(self, raw: object) -> MetricsMsg | None:
        if raw is None:
            return None
        if type(raw) is not dict:
            raise Rejected("type", f"metrics must be a map or nil, not {type(raw).__name__}")
        self._check_keys(raw, _RIDING_METRICS)
        return self._message(raw, _RIDING_METRICS)

    def _array(self, obj: dict, f: _Field) -> np.ndarray:
        data, shape = obj[f.wire], obj[f.wire + "s"]
        if type(data) is not bytes:
            raise Rejected("type", f"{f.attr} must be bin, not {type(data).__name__}")
        if type(shape) is not list or not all(type(d) is int for d in shape):
            raise Rejected("type", f"shape of {f.attr} must be a list of int")
        expected = self._shapes[f]
        if tuple(shape) != expected:
            raise Rejected("shape", f"{f.attr} is {tuple(shape)}, expected {expected}")
        wire = self._by_size.get(len(data) / math.prod(expected))
        if wire is None:
            raise Rejected("shape", f"{f.attr} has {len(data)} bytes for shape {expected}")
        # A native-order copy: writable, and independent of the received buffer.
        a = np.frombuffer(data, dtype=wire).reshape(expected).astype(np.float64)
        if not np.isfinite(a).all():
            raise Rejected("nonfinite", f"{f.attr} has NaN or inf")
        return a

    def _check_values(self, schema: _Schema, values: dict[str, object]) -> None:
        for f in schema.fields:
            if f.kind is int and values[f.attr] < 0:
                raise Rejected("value", f"{f.attr}={values[f.attr]} < 0")
        if schema is _CMD:
            if values["horizon"] <= 0:
                raise Rejected("value", f"horizon={values['horizon']} <= 0")
            if values["degree"] >= self.n:
                raise Rejected(
                    "value", f"degree {values['degree']} needs more than {self.n} coefficients"
                )
            riding = values["metrics"]
            # Its own sender's, and of a step before the command's (the one before it,
            # unless the agent skipped steps).
            if riding is not None and riding.sender != values["sender"]:
                raise Rejected("sender", f"metrics of {riding.sender} on {values['sender']}'s cmd")
            if riding is not None and riding.step >= values["step"]:
                raise Rejected("value", f"metrics of step {riding.step} on cmd {values['step']}")


def receive(
    decoder: Decoder, drops: DropCounter, key: str, payload: bytes, current_step: int
) -> Message | None:
    """Decode a received packet, or count (and log once) why it was dropped."""
    try:
        return decoder.decode(key, payload, current_step)
    except Rejected as e:
        drops.count(e.reason, f"{key}: {e.detail}")
        return None
