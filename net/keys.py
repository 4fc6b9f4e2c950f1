"""Key expressions of one fleet, built and parsed in one place.

Every key lives under `flotilla/<fleet>/`, so that fleets sharing a Zenoh network never
see each other's traffic and a logger can take everything of one fleet with `/**`.
"""

import operator
import re
from dataclasses import dataclass
from enum import StrEnum

from net.rejected import Rejected

ROOT = "flotilla"
ROLES = ("agent", "plant", "logger", "nsb", "vehicle", "observer")

# Fleet names become key chunks: no slashes, no wildcards, nothing zenoh treats specially.
_FLEET = re.compile(r"[A-Za-z0-9_.\-]+")
# Canonical decimals only, so that one id has exactly one key (a sender check on "01" vs
# "1" would otherwise be ambiguous).
_ID = re.compile(r"0|[1-9][0-9]{0,8}")


class Kind(StrEnum):
    STATE = "state"  # plant → agent i
    ADMM = "admm"  # agent i → agent j
    CMD = "cmd"  # agent i → plant (and the logger)
    METRICS = "metrics"  # agent i → plant and logger
    ALIVE = "alive"  # liveliness token of a role's process i
    SPLINE = "spline"  # agent i's queryable: its last plan, for a neighbour that rejoins
    STATUS = "status"  # plant → logger: vehicle i holds (its agent is gone), or no longer
    HEALTH = "health"  # a role's process i, once a second: its own account, for `flotilla top`
    HELLO = "hello"  # a role's process i's queryable: who it is and what it runs (net.hello)
    MISSION = "mission"  # `flotilla mission` → every process: a formation change, ahead
    TRACE = "trace"  # vehicle process i → the observer: what it executed in a step
    EPOCH = "epoch"  # a role's process i's queryable and puts: the fleet's clock epoch
    ESTIMATE = "estimate"  # agent i → agent j, the distributed NSB: i's point and s_i


# How many ids follow the kind chunk in a key.
_ARITY = {
    Kind.STATE: 1,
    Kind.ADMM: 2,
    Kind.CMD: 1,
    Kind.METRICS: 1,
    Kind.ALIVE: 1,
    Kind.SPLINE: 1,
    Kind.STATUS: 1,
    Kind.HEALTH: 1,
    Kind.HELLO: 1,
    Kind.MISSION: 0,
    Kind.TRACE: 1,
    Kind.EPOCH: 1,
    Kind.ESTIMATE: 2,
}


@dataclass(frozen=True)
class ParsedKey:
    fleet: str
    kind: Kind
    ids: tuple[int, ...]
    role: str | None = None  # only for Kind.ALIVE, Kind.HEALTH, Kind.HELLO and Kind.EPOCH


def valid_fleet(fleet: str) -> bool:
    """Whether `fleet` can be a key chunk (the loader refuses a scenario whose cannot)."""
    return _FLEET.fullmatch(fleet) is not None


def prefix(fleet: str) -> str:
    if not valid_fleet(fleet):
        raise ValueError(f"fleet name {fleet!r} must match {_FLEET.pattern}")
    return f"{ROOT}/{fleet}"


def _id(i: int) -> str:
    # operator.index takes numpy integers (ids often come from graph arrays) but no floats.
    try:
        text = str(operator.index(i))
    except TypeError:
        text = ""
    if isinstance(i, bool) or not _ID.fullmatch(text):
        raise ValueError(f"id {i!r} must be a non-negative int below 10**9")
    return text


def _role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role {role!r} is not one of {ROLES}")
    return role


def state(fleet: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.STATE}/{_id(i)}"


def admm(fleet: str, i: int, j: int) -> str:
    return f"{prefix(fleet)}/{Kind.ADMM}/{_id(i)}/{_id(j)}"


def admm_inbox(fleet: str, j: int) -> str:
    """Everything any agent sends to agent j."""
    return f"{prefix(fleet)}/{Kind.ADMM}/*/{_id(j)}"


def estimate(fleet: str, i: int, j: int) -> str:
    """What agent i tells neighbour j each step in the distributed NSB variant."""
    return f"{prefix(fleet)}/{Kind.ESTIMATE}/{_id(i)}/{_id(j)}"


def estimate_inbox(fleet: str, j: int) -> str:
    """Everything any agent tells agent j in the distributed NSB variant."""
    return f"{prefix(fleet)}/{Kind.ESTIMATE}/*/{_id(j)}"


def cmd(fleet: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.CMD}/{_id(i)}"


def metrics(fleet: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.METRICS}/{_id(i)}"


def spline(fleet: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.SPLINE}/{_id(i)}"


def status(fleet: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.STATUS}/{_id(i)}"


def mission(fleet: str) -> str:
    """The one key of live mission changes (`flotilla mission`); one sender, everyone reads."""
    return f"{prefix(fleet)}/{Kind.MISSION}"


def trace(fleet: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.TRACE}/{_id(i)}"


def epoch(fleet: str, role: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.EPOCH}/{member(role, i)}"


def epoch_all(fleet: str) -> str:
    return f"{prefix(fleet)}/{Kind.EPOCH}/**"


def every(fleet: str, kind: Kind) -> str:
    """All keys of one kind in the fleet, e.g. every agent's command for the plant."""
    return f"{prefix(fleet)}/{Kind(kind)}/**"


def member(role: str, i: int) -> str:
    """The name a process goes by in membership: `<role>/<i>`."""
    return f"{_role(role)}/{_id(i)}"


def alive(fleet: str, role: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.ALIVE}/{member(role, i)}"


def health(fleet: str, role: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.HEALTH}/{member(role, i)}"


def hello(fleet: str, role: str, i: int) -> str:
    return f"{prefix(fleet)}/{Kind.HELLO}/{member(role, i)}"


def hello_all(fleet: str) -> str:
    return f"{prefix(fleet)}/{Kind.HELLO}/**"


def alive_all(fleet: str) -> str:
    return f"{prefix(fleet)}/{Kind.ALIVE}/**"


def parse(key: str) -> ParsedKey:
    """Split a received concrete key into fleet, kind and ids; raise Rejected("key")."""
    chunks = key.split("/")
    if len(chunks) < 4 or chunks[0] != ROOT or not _FLEET.fullmatch(chunks[1]):
        raise Rejected("key", f"{key!r} is not under {ROOT}/<fleet>/")
    fleet, kind_chunk, rest = chunks[1], chunks[2], chunks[3:]
    try:
        kind = Kind(kind_chunk)
    except ValueError:
        raise Rejected("key", f"{key!r} has unknown kind {kind_chunk!r}") from None
    role = None
    if kind in (Kind.ALIVE, Kind.HEALTH, Kind.HELLO, Kind.EPOCH):
        role, rest = rest[0], rest[1:]
        if role not in ROLES:
            raise Rejected("key", f"{key!r} has unknown role {role!r}")
    if len(rest) != _ARITY[kind] or not all(_ID.fullmatch(c) for c in rest):
        raise Rejected("key", f"{key!r} needs {_ARITY[kind]} canonical id(s) after {kind}")
    return ParsedKey(fleet, kind, tuple(int(c) for c in rest), role)
