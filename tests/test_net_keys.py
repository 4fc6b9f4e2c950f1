import numpy as np
import pytest

from net import keys
from net.keys import Kind, ParsedKey
from net.rejected import Rejected


def test_builders_follow_the_layout():
    assert keys.state("f1", 3) == "flotilla/f1/state/3"
    assert keys.admm("f1", 0, 5) == "flotilla/f1/admm/0/5"
    assert keys.admm_inbox("f1", 5) == "flotilla/f1/admm/*/5"
    assert keys.cmd("f1", 2) == "flotilla/f1/cmd/2"
    assert keys.metrics("f1", 2) == "flotilla/f1/metrics/2"
    assert keys.alive("f1", "plant", 0) == "flotilla/f1/alive/plant/0"
    assert keys.alive_all("f1") == "flotilla/f1/alive/**"
    assert keys.every("f1", Kind.CMD) == "flotilla/f1/cmd/**"
    assert keys.member("agent", 4) == "agent/4"
    assert keys.state("f1", np.int64(3)) == "flotilla/f1/state/3"


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        (keys.state("a", 7), ParsedKey("a", Kind.STATE, (7,))),
        (keys.admm("a", 1, 2), ParsedKey("a", Kind.ADMM, (1, 2))),
        (keys.cmd("a-b.c_d", 0), ParsedKey("a-b.c_d", Kind.CMD, (0,))),
        (keys.spline("a", 10), ParsedKey("a", Kind.SPLINE, (10,))),
        (keys.metrics("a", 5), ParsedKey("a", Kind.METRICS, (5,))),
        (keys.alive("a", "logger", 0), ParsedKey("a", Kind.ALIVE, (0,), "logger")),
    ],
)
def test_parse_inverts_the_builders(key, expected):
    assert keys.parse(key) == expected


@pytest.mark.parametrize(
    "key",
    [
        "",
        "flotilla",
        "flotilla/a",
        "flotilla/a/state",
        "other/a/state/1",
        "flotilla/a/steer/1",
        "flotilla/a/state/1/2",
        "flotilla/a/admm/1",
        "flotilla/a/state/-1",
        "flotilla/a/state/01",
        "flotilla/a/state/x",
        "flotilla/a/state/*",
        "flotilla/a/state/1 ",
        "flotilla/a/state/١",  # a non-ASCII digit that int() would accept
        "flotilla/a/state/12345678901",
        "flotilla/a/alive/robot/1",
        "flotilla/a/alive/agent",
        "flotilla/*/state/1",
        "flotilla/a b/state/1",
    ],
)
def test_parse_rejects_malformed_keys(key):
    with pytest.raises(Rejected) as e:
        keys.parse(key)
    assert e.value.reason == "key"


@pytest.mark.parametrize(
    "build",
    [
        lambda: keys.state("a/b", 1),
        lambda: keys.state("*", 1),
        lambda: keys.state("", 1),
        lambda: keys.state("a", -1),
        lambda: keys.state("a", True),
        lambda: keys.state("a", 1.0),
        lambda: keys.alive("a", "robot", 1),
    ],
)
def test_builders_refuse_what_parse_would_reject(build):
    with pytest.raises(ValueError):
        build()
