"""The small messages that travel as one msgpack map (health reports, net.health; mission
changes, net.mission): the checks every receiver makes before it reads a field.

A packet is refused (`Rejected`) when it is larger than its kind allows, is no msgpack
within the kind's limits, is not a map, is of another schema version or message type, or
does not have exactly the kind's fields.
"""

from __future__ import annotations

import math

import msgpack

from net.messages import SCHEMA_VERSION
from net.rejected import Rejected


def unpack(
    payload: bytes, tag: str, fields: frozenset[str], limits: dict[str, int], max_packet: int
) -> dict:
    """The map of a `tag` message with exactly `fields` (its version `v` and type `T`
    among them); raises Rejected on anything else."""
    if len(payload) > max_packet:
        raise Rejected("size", f"{len(payload)} bytes > {max_packet}")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, **limits)
    except ValueError as e:  # msgpack's errors, ExtraData included, are ValueErrors
        raise Rejected("malformed", f"{type(e).__name__}: {e}") from None
    if type(obj) is not dict:
        raise Rejected("malformed", f"not a map but {type(obj).__name__}")
    if type(obj.get("v")) is not int or obj["v"] != SCHEMA_VERSION:
        raise Rejected("version", f"{obj.get('v')!r} != {SCHEMA_VERSION}")
    if obj.get("T") != tag:
        raise Rejected("type", f"message type {obj.get('T')!r} where {tag!r} belongs")
    if obj.keys() != fields:
        missing, extra = sorted(fields - obj.keys()), sorted(obj.keys() - fields)
        raise Rejected("field", f"missing {missing}, unexpected {extra}")
    return obj


def integer(obj: dict, name: str, low: int = 0) -> int:
    """Field `name`, an int of at least `low`."""
    v = obj[name]
    if type(v) is not int or v < low:
        raise Rejected("type" if type(v) is not int else "value", f"{name}={v!r}")
    return v


def number(v: object, name: str, optional: bool = False, signed: bool = False) -> float | None:
    """`v` as a finite float, ≥ 0 unless `signed`; None where `optional` and v is nil."""
    if v is None and optional:
        return None
    if type(v) not in (int, float):
        raise Rejected("type", f"{name} must be a number, not {type(v).__name__}")
    x = float(v)
    if not math.isfinite(x) or (x < 0 and not signed):
        raise Rejected("value", f"{name}={x}")
    return x
