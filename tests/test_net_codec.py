import random

import msgpack
import numpy as np
import pytest

from net import keys
from net.codec import WIRE_DTYPES, Decoder, Rejected, encode
from net.messages import SCHEMA_VERSION, AdmmMsg, CmdMsg, MetricsMsg, StateMsg, TraceMsg

N_Q, N, N_X, N_SUB, N_U = 2, 13, 6, 5, 3
F = "fleet"
rng = np.random.default_rng(0)


def decoder() -> Decoder:
    return Decoder(n_q=N_Q, n=N, n_x=N_X, n_sub=N_SUB, n_u=N_U)


def admm_msg(**kw) -> AdmmMsg:
    fields = {"step": 12, "round": 0, "sender": 1, "receiver": 2, "w": rng.normal(size=N)}
    return AdmmMsg(**(fields | kw))


def cmd_msg(**kw) -> CmdMsg:
    fields = {
        "step": 4,
        "t0": 4.0,
        "sender": 3,
        "degree": 3,
        "horizon": 50.0,
        "y": rng.normal(size=(N_Q, N)),
        "s": rng.normal(size=N),
        "frame": rng.normal(size=3),
        "fallback": True,
    }
    return CmdMsg(**(fields | kw))


def trace_msg(**kw) -> TraceMsg:
    fields = {
        "step": 9,
        "vehicle": 2,
        "t": 9.0 + np.arange(N_SUB) / N_SUB,
        "q": rng.normal(size=(N_SUB, N_Q)),
        "u": rng.normal(size=(N_SUB, N_U)),
        "s": rng.normal(size=N_SUB),
        "s_dot": rng.normal(size=N_SUB),
        "x": rng.normal(size=N_X),
        "fallback": True,
        "late": False,
        "holding": True,
    }
    return TraceMsg(**(fields | kw))


def tamper(msg, **changes) -> bytes:
    """The encoding of `msg` with wire entries replaced (or removed, for None)."""
    obj = msgpack.unpackb(encode(msg), raw=False)
    for k, v in changes.items():
        if v is None:
            del obj[k]
        else:
            obj[k] = v
    return msgpack.packb(obj, use_bin_type=True)


def rejection(key: str, payload: bytes, current_step: int = 0) -> Rejected:
    with pytest.raises(Rejected) as e:
        decoder().decode(key, payload, current_step)
    return e.value


def test_state_round_trip():
    msg = StateMsg(step=7, t=7.0, vehicle=4, x=rng.normal(size=N_X))
    got = decoder().decode(keys.state(F, 4), encode(msg), current_step=7)
    assert isinstance(got, StateMsg)
    assert (got.step, got.t, got.vehicle) == (7, 7.0, 4)
    np.testing.assert_array_equal(got.x, msg.x)


def test_admm_round_trip_is_bit_exact_and_writable():
    msg = admm_msg(w=np.array([0.1, -0.0, 1e-310, 1e300, *range(9)]))
    got = decoder().decode(keys.admm(F, 1, 2), encode(msg), current_step=12)
    assert isinstance(got, AdmmMsg)
    assert (got.step, got.round, got.sender, got.receiver) == (12, 0, 1, 2)
    assert got.w.tobytes() == msg.w.astype("<f8").tobytes()
    got.w[0] = 5.0  # the receiver may update in place


def test_cmd_round_trip_on_cmd_and_spline_keys():
    msg = cmd_msg()
    for key in (keys.cmd(F, 3), keys.spline(F, 3)):
        got = decoder().decode(key, encode(msg), current_step=0)
        assert isinstance(got, CmdMsg)
        assert (got.step, got.t0, got.sender, got.degree, got.horizon, got.fallback) == (
            4,
            4.0,
            3,
            3,
            50.0,
            True,
        )
        assert got.y.shape == (N_Q, N)
        np.testing.assert_array_equal(got.y, msg.y)
        np.testing.assert_array_equal(got.s, msg.s)


def test_metrics_round_trip():
    msg = MetricsMsg(
        step=9,
        sender=0,
        solve_ms=0.4,
        compute_ms=0.6,
        barrier_ms=1.25,
        bytes_sent=4096,
        fallbacks=1,
        dropped=2,
        cpu_ms=3.5,
        local_cpu_ms=0.5,
        truncated=4,
    )
    got = decoder().decode(keys.metrics(F, 0), encode(msg), current_step=9)
    assert isinstance(got, MetricsMsg)
    assert (
        got.step,
        got.sender,
        got.solve_ms,
        got.barrier_ms,
        got.bytes_sent,
        got.fallbacks,
        got.dropped,
        got.cpu_ms,
        got.local_cpu_ms,
        got.truncated,
    ) == (9, 0, 0.4, 1.25, 4096, 1, 2, 3.5, 0.5, 4)


def riding(**kw) -> MetricsMsg:
    fields = dict(step=3, sender=3, solve_ms=0.4, compute_ms=0.6, barrier_ms=1.0)
    fields |= dict(bytes_sent=274, fallbacks=0, dropped=1, cpu_ms=1.5, local_cpu_ms=0.5)
    fields |= dict(truncated=0)
    return MetricsMsg(**(fields | kw))


def test_a_command_carries_its_senders_metrics_of_the_previous_step():
    got = decoder().decode(keys.cmd(F, 3), encode(cmd_msg(metrics=riding())), current_step=4)
    assert isinstance(got.metrics, MetricsMsg)
    m = got.metrics
    assert (m.step, m.sender, m.solve_ms, m.bytes_sent, m.dropped, m.cpu_ms) == (
        3,
        3,
        0.4,
        274,
        1,
        1.5,
    )
    assert decoder().decode(keys.cmd(F, 3), encode(cmd_msg()), current_step=4).metrics is None


@pytest.mark.parametrize(
    ("metrics", "reason"),
    [
        (riding(sender=2), "sender"),  # another agent's metrics
        (riding(step=4), "value"),  # not of a step before the command's
        (riding(bytes_sent=-1), "value"),
    ],
)
def test_riding_metrics_are_checked_like_metrics_of_their_own(metrics, reason):
    assert rejection(keys.cmd(F, 3), encode(cmd_msg(metrics=metrics))).reason == reason


@pytest.mark.parametrize(
    ("m", "reason"),
    [
        (5, "type"),
        ([1, 2], "type"),
        ({"k": 3}, "field"),  # a map without the metrics' fields
        ({**msgpack.unpackb(encode(riding()), raw=False), "x": 1}, "field"),  # v, T, x extra
        ({**msgpack.unpackb(encode(riding()), raw=False), "sm": float("nan")}, "field"),
    ],
)
def test_malformed_riding_metrics_are_rejected(m, reason):
    assert rejection(keys.cmd(F, 3), tamper(cmd_msg(), m=m)).reason == reason


def test_nonfinite_riding_metrics_are_rejected():
    obj = msgpack.unpackb(encode(riding(solve_ms=float("inf"))), raw=False)
    del obj["v"], obj["T"]
    assert rejection(keys.cmd(F, 3), tamper(cmd_msg(), m=obj)).reason == "nonfinite"


def test_trace_round_trip_is_bit_exact():
    msg = trace_msg()
    got = decoder().decode(keys.trace(F, 2), encode(msg), current_step=9)
    assert isinstance(got, TraceMsg)
    assert (got.step, got.vehicle, got.fallback, got.late, got.holding) == (9, 2, True, False, True)
    for name in ("t", "q", "u", "s", "s_dot", "x"):
        assert getattr(got, name).tobytes() == getattr(msg, name).astype("<f8").tobytes(), name
    assert len(encode(msg)) <= decoder().max_packet


def test_a_receiver_without_substeps_takes_no_traces():
    # What every process but the observer builds: it must not guess a trace's shapes.
    with pytest.raises(Rejected) as e:
        Decoder(N_Q, N, N_X).decode(keys.trace(F, 2), encode(trace_msg()), 0)
    assert e.value.reason == "key"


def test_big_endian_and_integer_input_arrays_are_encoded_as_little_endian_float64():
    w = np.arange(N, dtype=">i4")
    got = decoder().decode(keys.admm(F, 1, 2), encode(admm_msg(w=w)), current_step=0)
    assert got.w.dtype == np.float64
    np.testing.assert_array_equal(got.w, np.arange(N))


def test_admm_packet_fits_160_bytes():
    typical = encode(admm_msg(step=100_000, round=20, sender=5, receiver=4))
    # Every counter beyond 32 bits, three-digit agent ids: still within budget.
    extreme = encode(admm_msg(step=2**40, round=2**40, sender=999, receiver=998))
    print(f"ADMM packet, 13 coefficients: {len(typical)} bytes typical, {len(extreme)} extreme")
    assert len(typical) <= 160
    assert len(extreme) <= 160


def test_single_precision_packets_are_smaller_and_decode_to_the_rounded_values():
    msg = admm_msg(step=100_000)
    double, single = encode(msg), encode(msg, WIRE_DTYPES["f32"])
    assert len(single) == len(double) - 4 * N
    print(f"ADMM packet: {len(double)} bytes in f64, {len(single)} in f32")
    got = decoder().decode(keys.admm(F, 1, 2), single, current_step=0)
    assert got.w.dtype == np.float64
    assert np.array_equal(got.w, msg.w.astype(np.float32).astype(np.float64))
    odd = msgpack.unpackb(double)
    odd["w"] = odd["w"][: 6 * N]  # 6 bytes a number: neither precision
    with pytest.raises(Rejected, match="bytes for shape"):
        decoder().decode(keys.admm(F, 1, 2), msgpack.packb(odd), current_step=0)


def test_encode_refuses_a_fractional_step():
    with pytest.raises(TypeError):
        encode(admm_msg(step=1.5))


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",
        b"\x93\x01\x02",
        b"\xa2\xff\xfe",
        b"\x91" * 500,
        b"\x81\x01\x02",
        encode(admm_msg()) + b"\x00",
        encode(admm_msg())[:-1],
    ],
    ids=[
        "empty",
        "reserved-byte",
        "array",
        "bad-utf8",
        "nested-arrays",
        "int-map-key",
        "trailing-bytes",
        "truncated",
    ],
)
def test_malformed_bytes(payload):
    assert rejection(keys.admm(F, 1, 2), payload).reason == "malformed"


def test_not_a_map():
    assert rejection(keys.admm(F, 1, 2), msgpack.packb([1, 2])).reason == "malformed"


@pytest.mark.parametrize("version", [SCHEMA_VERSION + 1, 0, None, "1", 1.0, True])
def test_wrong_or_missing_version(version):
    payload = tamper(admm_msg(), v=version)  # None removes it
    assert rejection(keys.admm(F, 1, 2), payload).reason == "version"


def test_message_type_must_match_the_key():
    state = encode(StateMsg(step=1, t=1.0, vehicle=1, x=np.zeros(N_X)))
    assert rejection(keys.cmd(F, 1), state).reason == "type"
    assert rejection(keys.admm(F, 1, 2), tamper(admm_msg(), T=None)).reason == "type"


@pytest.mark.parametrize(
    "changes",
    [
        {"k": 1.0},
        {"k": True},
        {"k": "1"},
        {"r": 0.0},
        {"i": [1]},
        {"w": [1.0, 2.0]},
        {"w": "x" * 8},
        {"ws": "13"},
        {"ws": [13.0]},
    ],
    ids=[
        "float-step",
        "bool-step",
        "str-step",
        "float-round",
        "list-sender",
        "list-w",
        "str-w",
        "str-shape",
        "float-shape",
    ],
)
def test_wrong_field_types(changes):
    assert rejection(keys.admm(F, 1, 2), tamper(admm_msg(), **changes)).reason == "type"


def test_wrong_types_in_command():
    assert rejection(keys.cmd(F, 3), tamper(cmd_msg(), f=1)).reason == "type"
    assert rejection(keys.cmd(F, 3), tamper(cmd_msg(), h="50")).reason == "type"
    assert rejection(keys.cmd(F, 3), tamper(cmd_msg(), h=True)).reason == "type"


def test_wrong_types_in_trace():
    # Its flags are booleans, its t an array (a state's t is a number).
    for changes in ({"l": 0}, {"h": "true"}, {"f": 1.0}, {"t": 9.0}):
        assert rejection(keys.trace(F, 2), tamper(trace_msg(), **changes)).reason == "type"
    assert rejection(keys.trace(F, 2), tamper(trace_msg(), sd=None)).reason == "field"


def test_integral_float_fields_are_accepted_from_other_encoders():
    got = decoder().decode(keys.cmd(F, 3), tamper(cmd_msg(), t=4, h=50), current_step=0)
    assert (got.t0, got.horizon) == (4.0, 50.0)
    assert type(got.t0) is float


def test_missing_and_unexpected_fields():
    assert rejection(keys.admm(F, 1, 2), tamper(admm_msg(), r=None)).reason == "field"
    assert rejection(keys.admm(F, 1, 2), tamper(admm_msg(), ws=None)).reason == "field"
    assert rejection(keys.admm(F, 1, 2), tamper(admm_msg(), zz=1)).reason == "field"


def test_sender_must_match_the_key():
    payload = encode(admm_msg(sender=1, receiver=2))
    assert rejection(keys.admm(F, 3, 2), payload).reason == "sender"
    assert rejection(keys.admm(F, 1, 4), payload).reason == "sender"
    state = encode(StateMsg(step=1, t=1.0, vehicle=1, x=np.zeros(N_X)))
    assert rejection(keys.state(F, 2), state).reason == "sender"
    assert rejection(keys.cmd(F, 4), encode(cmd_msg(sender=3))).reason == "sender"
    assert rejection(keys.trace(F, 1), encode(trace_msg(vehicle=2))).reason == "sender"


def test_keys_that_carry_no_messages_or_are_malformed():
    payload = encode(admm_msg())
    assert rejection(keys.alive(F, "agent", 1), payload).reason == "key"
    assert rejection("flotilla/fleet/admm/1/02", payload).reason == "key"


@pytest.mark.parametrize(
    ("key", "payload"),
    [
        (keys.admm(F, 1, 2), encode(admm_msg(w=np.zeros(N + 1)))),
        (keys.admm(F, 1, 2), encode(admm_msg(w=np.zeros((1, N))))),
        (keys.admm(F, 1, 2), tamper(admm_msg(), ws=[12])),  # shape and data disagree
        (keys.cmd(F, 3), encode(cmd_msg(y=np.zeros((N, N_Q))))),
        (keys.cmd(F, 3), encode(cmd_msg(s=np.zeros(N - 1)))),
        (keys.state(F, 1), encode(StateMsg(step=1, t=1.0, vehicle=1, x=np.zeros(N_X + 1)))),
        (keys.trace(F, 2), encode(trace_msg(t=np.zeros(N_SUB + 1)))),
        (keys.trace(F, 2), encode(trace_msg(q=np.zeros((N_SUB, N_Q + 1))))),
        (keys.trace(F, 2), encode(trace_msg(u=np.zeros((N_U, N_SUB))))),
        # A command's s is per coefficient, a trace's per substep.
        (keys.trace(F, 2), encode(trace_msg(s=np.zeros(N)))),
        (keys.trace(F, 2), encode(trace_msg(s_dot=np.zeros((N_SUB, 1))))),
        (keys.trace(F, 2), encode(trace_msg(x=np.zeros(N_X - 1)))),
    ],
    ids=[
        "long-w",
        "2d-w",
        "shape-lies",
        "transposed-y",
        "short-s",
        "long-x",
        "trace-long-t",
        "trace-wide-q",
        "trace-transposed-u",
        "trace-s-of-a-spline",
        "trace-2d-s_dot",
        "trace-short-x",
    ],
)
def test_wrong_shapes(key, payload):
    assert rejection(key, payload).reason == "shape"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_values(bad):
    w = np.zeros(N)
    w[5] = bad
    assert rejection(keys.admm(F, 1, 2), encode(admm_msg(w=w))).reason == "nonfinite"
    x = np.zeros(N_X)
    x[0] = bad
    state = encode(StateMsg(step=1, t=1.0, vehicle=1, x=x))
    assert rejection(keys.state(F, 1), state).reason == "nonfinite"
    assert rejection(keys.cmd(F, 3), encode(cmd_msg(t0=bad))).reason == "nonfinite"
    metrics = encode(
        MetricsMsg(
            step=1,
            sender=0,
            solve_ms=bad,
            compute_ms=0.0,
            barrier_ms=0.0,
            bytes_sent=0,
            fallbacks=0,
            dropped=0,
            cpu_ms=0.0,
            local_cpu_ms=0.0,
            truncated=0,
        )
    )
    assert rejection(keys.metrics(F, 0), metrics).reason == "nonfinite"
    for name in ("t", "q", "u", "s", "s_dot", "x"):
        a = getattr(trace_msg(), name).copy()
        a.flat[-1] = bad
        assert rejection(keys.trace(F, 2), encode(trace_msg(**{name: a}))).reason == "nonfinite"


def test_stale_step():
    payload = encode(admm_msg(step=11))
    assert rejection(keys.admm(F, 1, 2), payload, current_step=12).reason == "stale"
    assert decoder().decode(keys.admm(F, 1, 2), payload, current_step=11).step == 11
    assert decoder().decode(keys.admm(F, 1, 2), payload, current_step=3).step == 11


@pytest.mark.parametrize(
    ("key", "payload"),
    [
        (keys.admm(F, 1, 2), tamper(admm_msg(), k=-1)),
        (keys.admm(F, 1, 2), tamper(admm_msg(), r=-3)),
        (keys.cmd(F, 3), encode(cmd_msg(degree=N))),
        (keys.cmd(F, 3), encode(cmd_msg(horizon=0.0))),
        (keys.metrics(F, 0), encode(MetricsMsg(1, 0, 0.1, 0.2, 0.1, -5, 0, 0, 0.5, 0.1, 0))),
        (keys.trace(F, 2), tamper(trace_msg(), k=-1)),
    ],
    ids=[
        "negative-step",
        "negative-round",
        "degree-too-high",
        "zero-horizon",
        "negative-bytes",
        "trace-negative-step",
    ],
)
def test_out_of_range_values(key, payload):
    assert rejection(key, payload).reason == "value"


def test_huge_arrays_are_refused_before_anything_is_allocated():
    huge = encode(admm_msg(w=np.zeros(1_000_000)))
    assert rejection(keys.admm(F, 1, 2), huge).reason == "size"
    # Small enough as a packet, but one bin longer than any array the receiver expects.
    oversized_bin = tamper(admm_msg(), w=b"\x00" * 300, ws=[300 // 8])
    assert rejection(keys.admm(F, 1, 2), oversized_bin).reason == "malformed"
    # A header that claims 4 GiB of bin with nothing behind it.
    lying = b"\x81\xa1w\xc6\xff\xff\xff\xff"
    assert rejection(keys.admm(F, 1, 2), lying).reason == "malformed"
    # Arrays and maps beyond the limits, in the few hundred bytes a packet may have.
    assert rejection(keys.admm(F, 1, 2), msgpack.packb({"a": [0] * 100})).reason == "malformed"
    many = msgpack.packb({str(i): 0 for i in range(40)})
    assert rejection(keys.admm(F, 1, 2), many).reason == "malformed"


def test_random_corruption_only_ever_raises_rejected():
    """Whatever the bytes, the decoder returns a valid message or raises Rejected."""
    prng = random.Random(1)
    good = encode(cmd_msg())
    reasons = set()
    for _ in range(3000):
        data = bytearray(good)
        for _ in range(prng.randint(1, 4)):
            data[prng.randrange(len(data))] = prng.randrange(256)
        try:
            msg = decoder().decode(keys.cmd(F, 3), bytes(data), current_step=0)
        except Rejected as e:
            reasons.add(e.reason)
        else:
            assert np.isfinite(msg.y).all() and msg.y.shape == (N_Q, N)
    assert {"malformed", "field", "shape"} <= reasons
