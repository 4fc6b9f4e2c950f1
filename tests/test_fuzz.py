"""Hostile input, property-based: no input crashes a decoder, and none gets through
unless it is valid.

The budget is the hypothesis profile's: `ci` by default; the long run is
`HYPOTHESIS_PROFILE=long pytest -q tests/test_fuzz.py` (docs/design.md has its figures).
"""

from __future__ import annotations

import math
import tomllib

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from net import keys
from net.codec import WIRE_DTYPES, Decoder, Rejected, encode
from net.messages import AdmmMsg, CmdMsg, MetricsMsg, StateMsg, StatusMsg, TraceMsg
from sim.cli import build_parser
from sim.scenario import SCENARIO_DIR, ScenarioError, load

N, N_Q, N_X, N_SUB, N_U = 13, 2, 6, 4, 2
DECODER = Decoder(N_Q, N, N_X, N_SUB, N_U)
FLEET = "fz"
KEYS = [
    keys.state(FLEET, 1),
    keys.admm(FLEET, 1, 2),
    keys.cmd(FLEET, 3),
    keys.spline(FLEET, 3),
    keys.metrics(FLEET, 0),
    keys.status(FLEET, 2),
    keys.trace(FLEET, 2),
    f"flotilla/{FLEET}/admm/x/2",
    f"flotilla/{FLEET}/bogus/1",
]

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
wire_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | floats
    | st.text(max_size=20)
    | st.binary(max_size=300),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=3), inner, max_size=6)
    ),
    max_leaves=20,
)


def _valid_messages():
    arr = lambda n: st.lists(floats, min_size=n, max_size=n).map(np.array)  # noqa: E731
    step = st.integers(0, 2**40)
    return st.one_of(
        st.builds(StateMsg, step, floats, st.just(1), arr(N_X)),
        st.builds(AdmmMsg, step, st.integers(0, 50), st.just(1), st.just(2), arr(N)),
        st.builds(
            CmdMsg,
            step,
            floats,
            st.just(3),
            st.just(3),
            floats,
            arr(N_Q * N).map(lambda a: a.reshape(N_Q, N)),
            arr(N),
            arr(3),
            st.booleans(),
        ),
        st.builds(
            MetricsMsg,
            step,
            st.just(0),
            floats,
            floats,
            floats,
            st.integers(0, 10**6),
            st.integers(0, 100),
            st.integers(0, 100),
            floats,
            floats,
            st.integers(0, 100),
        ),
        st.builds(StatusMsg, step, st.just(2), st.booleans()),
        st.builds(
            TraceMsg,
            step,
            st.just(2),
            arr(N_SUB),
            arr(N_SUB * N_Q).map(lambda a: a.reshape(N_SUB, N_Q)),
            arr(N_SUB * N_U).map(lambda a: a.reshape(N_SUB, N_U)),
            arr(N_SUB),
            arr(N_SUB),
            arr(N_X),
            st.booleans(),
            st.booleans(),
            st.booleans(),
        ),
    )


# Every float array a message may carry: whatever passes must be finite float64.
ARRAYS = ("x", "w", "y", "s", "frame", "t", "q", "u", "s_dot")


def _check(key: str, payload: bytes, current: int) -> None:
    try:
        msg = DECODER.decode(key, payload, current)
    except Rejected as e:
        assert e.reason
        return
    # Whatever passes is well-formed: finite arrays of the expected shapes, a fresh step.
    assert msg.step >= current
    for name in ARRAYS:
        a = getattr(msg, name, None)
        if isinstance(a, np.ndarray):
            assert a.dtype == np.float64 and np.isfinite(a).all()
    for name in ("t", "t0", "horizon", "solve_ms", "compute_ms", "barrier_ms"):
        v = getattr(msg, name, None)
        if v is not None and not isinstance(v, np.ndarray):
            assert math.isfinite(v)


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(KEYS), st.binary(max_size=600), st.integers(0, 10))
def test_random_bytes_never_crash_the_decoder(key: str, payload: bytes, current: int) -> None:
    _check(key, payload, current)


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(KEYS), wire_values, st.integers(0, 10))
def test_random_msgpack_never_crashes_the_decoder(key: str, obj, current: int) -> None:
    _check(key, msgpack.packb(obj, use_bin_type=True), current)


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(_valid_messages(), st.sampled_from(KEYS), st.sampled_from(sorted(WIRE_DTYPES)), st.data())
def test_mutated_valid_packets_never_crash_the_decoder(msg, key: str, wire: str, data) -> None:
    obj = msgpack.unpackb(encode(msg, WIRE_DTYPES[wire]), raw=False)
    for _ in range(data.draw(st.integers(0, 3))):
        field = data.draw(st.sampled_from(sorted(obj)))
        if data.draw(st.booleans()):
            obj[field] = data.draw(wire_values)
        else:
            del obj[field]
    _check(key, msgpack.packb(obj, use_bin_type=True), data.draw(st.integers(0, 2**41)))


SCENARIO = (SCENARIO_DIR / "marine.toml").read_text()
TABLES = tomllib.loads(SCENARIO)
DOTTED = [f"{t}.{k}" for t, v in TABLES.items() if isinstance(v, dict) for k in v]
toml_values = st.one_of(
    st.integers(-(10**6), 10**6).map(str),
    st.floats(allow_nan=False, width=32).map(repr),
    st.text(alphabet="abc[]{}=,.\"' 0123456789-", max_size=20),
    st.just("nan"),
    st.just("inf"),
    st.just("[]"),
    st.just("[[1.0, 2.0]]"),
    st.just("true"),
)


@settings(suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.lists(st.tuples(st.sampled_from(DOTTED), toml_values), min_size=1, max_size=3))
def test_random_overrides_fail_cleanly_or_load(overrides) -> None:
    try:
        load("marine", [f"{k}={v}" for k, v in overrides])
    except ScenarioError as e:
        assert str(e)


@settings(suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.binary(max_size=400), st.integers(0, len(SCENARIO)))
def test_corrupted_scenario_files_fail_cleanly(tmp_path_factory, junk: bytes, at: int) -> None:
    path = tmp_path_factory.mktemp("s") / "s.toml"
    path.write_bytes(SCENARIO.encode()[:at] + junk + SCENARIO.encode()[at:])
    try:
        load(str(path))
    except ScenarioError as e:
        assert str(e)


PARSER = build_parser()


@given(
    st.lists(
        st.sampled_from(
            [
                "simulate",
                "launch",
                "agent",
                "plant",
                "bench",
                "solve",
                "rounds",
                "marine",
                "--id",
                "-1",
                "x",
                "--speed",
                "0",
                "nan",
                "--duration",
                "--set",
                "a=b",
                "--out",
                "--realtime",
                "--lockstep",
                "--json",
                "--steps",
                "1e9",
                "compose",
                "--agents",
                "router",
                "--listen",
            ]
        ),
        max_size=8,
    )
)
def test_command_lines_parse_or_exit_with_usage(argv: list[str]) -> None:
    try:
        PARSER.parse_args(argv)
    except SystemExit as e:
        assert e.code == 2


# -- one bad field in an otherwise valid packet, on its own key --------------------------

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)
ids = st.integers(0, 20)


def _farr(shape: tuple[int, ...]):
    return st.lists(finite, min_size=math.prod(shape), max_size=math.prod(shape)).map(
        lambda v: np.array(v).reshape(shape)
    )


def _keyed_messages():
    """A valid message with the key it travels on: the ids in the key are the message's."""
    step = st.integers(0, 2**40)
    state = st.builds(StateMsg, step, finite, ids, _farr((N_X,)))
    admm = st.builds(AdmmMsg, step, st.integers(0, 50), ids, ids, _farr((N,)))
    cmd = st.builds(
        CmdMsg, step, finite, ids, st.integers(0, N - 1), st.floats(0.1, 1e3), _farr((N_Q, N)),
        _farr((N,)), _farr((3,)), st.booleans()
    )  # fmt: skip
    counts = st.integers(0, 10**6)
    metrics = st.builds(
        MetricsMsg,
        step,
        ids,
        finite,
        finite,
        finite,
        counts,
        counts,
        counts,
        finite,
        finite,
        counts,
    )
    status = st.builds(StatusMsg, step, ids, st.booleans())
    sub = _farr((N_SUB,))
    flag = st.booleans()
    trace = st.builds(
        TraceMsg, step, ids, sub, _farr((N_SUB, N_Q)), _farr((N_SUB, N_U)), sub, sub,
        _farr((N_X,)), flag, flag, flag
    )  # fmt: skip
    return st.one_of(
        state.map(lambda m: (keys.state(FLEET, m.vehicle), m)),
        admm.map(lambda m: (keys.admm(FLEET, m.sender, m.receiver), m)),
        cmd.flatmap(
            lambda m: st.sampled_from(
                [keys.cmd(FLEET, m.sender), keys.spline(FLEET, m.sender)]
            ).map(lambda k: (k, m))
        ),
        metrics.map(lambda m: (keys.metrics(FLEET, m.sender), m)),
        status.map(lambda m: (keys.status(FLEET, m.vehicle), m)),
        trace.map(lambda m: (keys.trace(FLEET, m.vehicle), m)),
    )


def _inject(obj: dict, name: str, data) -> str:
    """Make field `name` of the unpacked packet invalid; returns the reason the decoder
    must give. What is invalid follows from the value's wire type alone."""
    value = obj[name]
    if type(value) is bytes:
        shape = obj[name + "s"]
        size = math.prod(shape)
        dtype = np.dtype("<f8") if len(value) == 8 * size else np.dtype("<f4")
        how = data.draw(st.sampled_from(["nan", "inf", "-inf", "shape", "bytes", "type"]))
        if how in ("nan", "inf", "-inf"):
            a = np.frombuffer(value, dtype=dtype).copy()
            a[data.draw(st.integers(0, size - 1))] = float(how)
            obj[name] = a.tobytes()
            return "nonfinite"
        if how == "shape":
            obj[name + "s"] = [*shape[:-1], shape[-1] + data.draw(st.sampled_from([-1, 1]))]
        elif how == "bytes":
            obj[name] = value[: -data.draw(st.integers(1, len(value) - 1))]
        else:
            obj[name] = data.draw(st.sampled_from([0, 1.5, "x", None]))
            return "type"
        return "shape"
    if type(value) is float:
        bad = data.draw(st.sampled_from([math.nan, math.inf, -math.inf, "1.0", None]))
        obj[name] = bad
        return "nonfinite" if isinstance(bad, float) else "type"
    if type(value) is bool:
        obj[name] = data.draw(st.sampled_from([0, 1, 1.0, "true"]))
        return "type"
    if value is None or type(value) is dict:  # a command's metrics: a map or nil
        obj[name] = data.draw(st.sampled_from([-1, 1.5, "x", [1]]))
        return "type"
    bad = data.draw(st.sampled_from([-1, -(2**40), 1.5, True, "3"]))
    obj[name] = bad
    return "value" if type(bad) is int else "type"


class CountingDecoder(Decoder):
    """A decoder that notes whether a packet got past the header to the field checks."""

    reached = False

    def _field(self, obj, f):
        self.reached = True
        return super()._field(obj, f)


def test_one_bad_field_at_a_time_is_rejected_by_the_field_checks() -> None:
    decoder = CountingDecoder(N_Q, N, N_X, N_SUB, N_U)
    reasons: dict[str, int] = {}
    reached = [0, 0]  # [reached the field checks, examples]

    @settings(suppress_health_check=[HealthCheck.too_slow])
    @given(_keyed_messages(), st.sampled_from(sorted(WIRE_DTYPES)), st.data())
    def inject_one(keyed, wire: str, data) -> None:
        key, msg = keyed
        obj = msgpack.unpackb(encode(msg, WIRE_DTYPES[wire]), raw=False)
        # Every field but the header and the shapes that go with an array.
        names = sorted(n for n in obj if n not in ("v", "T") and not n.endswith("s"))
        names += [n for n in ("bs",) if n in obj]  # metrics' bytes_sent ends in "s" too
        arrays = [n for n in names if type(obj[n]) is bytes]
        # Half the time an array, or the many integer fields would crowd them out.
        pool = arrays if arrays and data.draw(st.booleans()) else names
        name = data.draw(st.sampled_from(sorted(set(pool))))
        expected = _inject(obj, name, data)
        current = data.draw(st.integers(0, msg.step))
        decoder.reached = False
        try:
            decoder.decode(key, msgpack.packb(obj, use_bin_type=True), current)
        except Rejected as e:
            got = e.reason
        else:
            got = "accepted"
        reached[0] += decoder.reached
        reached[1] += 1
        reasons[got] = reasons.get(got, 0) + 1
        assert got == expected, (key, name, obj[name], got, expected)

    inject_one()
    share = reached[0] / reached[1]
    print(f"\n{share:.0%} of {reached[1]} examples reached the field checks; reasons {reasons}")
    assert share >= 0.5


def test_mutated_packets_on_their_own_keys_reach_the_field_checks() -> None:
    """The property above with the key and the current step drawn to fit the message,
    so that most packets get past the header to the checks of their fields."""
    decoder = CountingDecoder(N_Q, N, N_X, N_SUB, N_U)
    reached = [0, 0]

    @settings(suppress_health_check=[HealthCheck.too_slow])
    @given(_keyed_messages(), st.sampled_from(sorted(WIRE_DTYPES)), st.data())
    def mutate(keyed, wire: str, data) -> None:
        key, msg = keyed
        obj = msgpack.unpackb(encode(msg, WIRE_DTYPES[wire]), raw=False)
        for _ in range(data.draw(st.integers(0, 2))):
            field = data.draw(st.sampled_from(sorted(obj)))
            if data.draw(st.integers(0, 3)):  # mostly replaced, now and then removed
                obj[field] = data.draw(wire_values)
            else:
                del obj[field]
        current = data.draw(st.integers(0, msg.step))
        decoder.reached = False
        try:
            got = decoder.decode(key, msgpack.packb(obj, use_bin_type=True), current)
        except Rejected as e:
            assert e.reason
        else:
            assert got.step >= current
            for name in ARRAYS:
                a = getattr(got, name, None)
                if isinstance(a, np.ndarray):
                    assert a.dtype == np.float64 and np.isfinite(a).all()
        reached[0] += decoder.reached
        reached[1] += 1

    mutate()
    share = reached[0] / reached[1]
    print(f"\n{share:.0%} of {reached[1]} mutated packets reached the field checks")
    assert share >= 0.5
