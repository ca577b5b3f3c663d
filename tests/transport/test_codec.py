"""transport.codec: round trips, the compact observation bound, and hostile input."""

from __future__ import annotations

import math
import struct

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from transport.codec import (
    FORMAT_VERSION,
    MAX_BYTES,
    PLAN_COMPACT,
    TAGS,
    Codec,
    bytes_per_observation,
    decode,
    encode,
)
from transport.errors import DecodeError, DecodeErrorKind
from transport.faults import CAUSES
from transport.messages import (
    MAX_BATCH,
    MAX_DECISIONS,
    MAX_EVENTS,
    MAX_GRID,
    MAX_POINTS,
    MESSAGE_TYPES,
    FieldQuery,
    FieldReading,
    KnowledgeQuery,
    KnowledgeReply,
    Leg,
    Message,
    MessageEvent,
    MissionEnd,
    Plan,
    RobotReport,
    event_row,
)

EPS = np.finfo(np.float64).eps

# --- strategies ---------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
small = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
times = st.floats(min_value=0.0, max_value=1e9, allow_nan=False)
counts = st.integers(min_value=0, max_value=2**63 - 1)
pairs = st.tuples(finite, finite)
header = st.fixed_dictionaries(
    {
        "run": st.from_regex(r"\A[A-Za-z0-9_\-]{1,64}\Z"),
        "sender": st.integers(min_value=-1, max_value=2**63 - 1),
        "seq": counts,
        "t": times,
    }
)


def arrays(shape):
    return hnp.arrays(np.float64, shape, elements=finite)


@st.composite
def plans(draw, n_max=20, X_elems=finite, y_elems=finite):
    n = draw(st.integers(0, n_max))
    return Plan(
        **draw(header),
        position=draw(pairs),
        waypoint=draw(pairs),
        previous_waypoint=draw(pairs),
        obs_X=draw(hnp.arrays(np.float64, (n, 2), elements=X_elems)),
        obs_y=draw(hnp.arrays(np.float64, (n,), elements=y_elems)),
        decision_index=draw(counts),
    )


@st.composite
def legs(draw):
    t0, t1 = sorted((draw(times), draw(times)))
    return Leg(**draw(header), start=draw(pairs), end=draw(pairs), t_start=t0, t_end=t1)


@st.composite
def grids(draw):
    shape = (draw(st.integers(1, 6)), draw(st.integers(1, 6)))
    std = draw(hnp.arrays(np.float64, shape, elements=st.floats(0, 1e300)))
    return KnowledgeReply(
        **draw(header),
        mean=draw(arrays(shape)),
        std=std,
        n_obs=draw(counts),
        decisions=draw(counts),
    )


@st.composite
def knowledge_queries(draw):
    x0, y0 = draw(small), draw(small)
    w, h = draw(st.floats(1e-3, 1e3)), draw(st.floats(1e-3, 1e3))
    return KnowledgeQuery(
        **draw(header),
        bounds=[[x0, x0 + w], [y0, y0 + h]],
        nx=draw(st.integers(1, MAX_GRID)),
        ny=draw(st.integers(1, MAX_GRID)),
    )


@st.composite
def mission_ends(draw):
    reason = draw(st.sampled_from(["found", "timeout", "no_robots"]))
    robot = draw(counts) if reason == "found" else draw(st.none() | counts)
    return MissionEnd(
        **draw(header), reason=reason, t_end=draw(times), robot=robot, source=draw(pairs)
    )


@st.composite
def reports(draw) -> RobotReport:
    n = draw(st.integers(0, 6))
    rows = []
    for k in range(n):
        cause = draw(st.sampled_from(["", *CAUSES]))
        t = draw(times)
        rows.append(event_row(t, k % 3, 4, k, 130 + k, not cause, cause, t + 0.5))
    return RobotReport(
        run="r", sender=draw(st.integers(0, 50)), seq=0, t=draw(times),
        decisions=draw(counts), distance_m=draw(times), radio_sent=draw(counts),
        radio_bytes_sent=draw(counts), observations_sent=draw(counts), received=draw(counts),
        delivered=draw(counts), dropped=draw(st.dictionaries(st.sampled_from(CAUSES), counts)),
        malformed=draw(counts), aoi_sum_s=draw(times), aoi_max_s=draw(times),
        decision_ms=draw(st.integers(0, 5).flatmap(lambda m: arrays((m,)))), events=rows,
        crashed=draw(st.booleans()), field_errors=draw(counts),
        knowledge_gain_mean=draw(st.none() | st.floats(0, 1)), n_obs=draw(counts),
        n_own_obs=draw(counts), position=(1.0, 2.0), peer_plans=[[1, 0.0, 0.0, 1.0, 1.0]],
    )  # fmt: skip


messages = st.one_of(
    reports(),
    plans(),
    legs(),
    st.builds(
        FieldQuery,
        run=st.just("r"),
        sender=st.integers(0, 100),
        seq=counts,
        t=times,
        points=st.integers(0, 10).flatmap(lambda n: arrays((n, 2))),
        first_sample_index=counts,
    ),
    st.builds(
        FieldReading,
        run=st.just("r"),
        sender=st.just(-1),
        seq=counts,
        t=times,
        values=st.integers(0, 10).flatmap(lambda n: arrays((n,))),
        query_seq=counts,
    ),
    mission_ends(),
    knowledge_queries(),
    grids(),
)

ARENA = ((-24.0, 24.0), (-24.0, 24.0))
COMPACT = Codec(ARENA)
REPORT = RobotReport(
    run="r", sender=2, seq=0, t=10.0, decisions=3, distance_m=2.0, radio_sent=3,
    radio_bytes_sent=400, observations_sent=20, received=8, delivered=5, dropped={"loss": 2},
    malformed=1, aoi_sum_s=4.0, aoi_max_s=2.0, decision_ms=[1.0, 2.5, 3.0],
    events=[event_row(1.0, 0, 2, 0, 130, True, None, 1.0),
            event_row(1.0, 1, 2, 0, 131, False, "loss", None)],
    crashed=False, field_errors=0, knowledge_gain_mean=0.25, n_obs=30, n_own_obs=12,
    position=(0.5, 0.5), peer_plans=[[0, 0.0, 0.0, 1.0, 1.0], [1, 1.0, 0.0, 1.0, 2.0]],
)  # fmt: skip


def test_report_round_trips_and_reads_back_typed():
    out = decode(encode(REPORT), RobotReport)
    assert out == REPORT
    assert out.message_events() == [
        MessageEvent(1.0, 0, 2, 0, 130, True, "", 1.0),
        MessageEvent(1.0, 1, 2, 0, 131, False, "loss", None),
    ]
    assert out.peer_segments() == {0: ((0.0, 0.0), (1.0, 1.0)), 1: ((1.0, 0.0), (1.0, 2.0))}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"dropped": {"lsos": 1}}, "unknown drop cause"),
        ({"events": [[0.0] * 7]}, "shape"),
        ({"events": [[0.0, 0, 1, 0, 1, 1, 9, 0.0]]}, "cause codes"),
        ({"decisions": -1}, "greater than or equal"),
        ({"decision_log": [[0.0] * 10]}, "shape"),
        ({"decision_log": [[0.0] * 8 + [math.inf, 0.0, 0.0]]}, "infinities"),
        ({"decision_log": [[math.nan] + [0.0] * 10]}, "t_s, decision, position and waypoint"),
        ({"decision_log": np.zeros((20_001, 11))}, "at most 20000 rows"),
    ],
)
def test_report_schema_refuses_bad_values(change, match):
    with pytest.raises(ValueError, match=match):
        RobotReport(**(REPORT.model_dump() | change))


def test_report_decision_log_is_optional_and_keeps_nan_for_missing_values():
    assert REPORT.decision_log.shape == (0, 11)  # a robot that predates the field
    row = [4.0, 1.0, 0.1, 0.2, 0.5, 0.6, math.nan, math.nan, 0.3, 0.9, 0.4]
    rep = RobotReport(**(REPORT.model_dump() | {"decision_log": [row]}))
    back = decode(encode(rep), RobotReport)
    np.testing.assert_array_equal(back.decision_log, [row])  # NaN (no x̄*) survives


def sample_plan(n: int = 5, **kw) -> Plan:
    rng = np.random.default_rng(0)
    base = dict(
        run="r1",
        sender=1,
        seq=3,
        t=14.0,
        position=(1.0, 2.0),
        waypoint=(1.5, 2.5),
        previous_waypoint=(0.0, 0.0),
        obs_X=rng.uniform(-24, 24, (n, 2)),
        obs_y=rng.normal(size=n),
        decision_index=2,
    )
    base.update(kw)
    return Plan(**base)


def body_of(msg: Message) -> list:
    return msgpack.unpackb(encode(msg)[2:], ext_hook=msgpack.ExtType, raw=False)


def payload(tag: int, body: list) -> bytes:
    return bytes((FORMAT_VERSION, tag)) + msgpack.packb(body, use_bin_type=True)


def f64_ext(arr) -> msgpack.ExtType:
    arr = np.asarray(arr, dtype="<f8")
    return msgpack.ExtType(1, struct.pack(f"<B{arr.ndim}I", arr.ndim, *arr.shape) + arr.tobytes())


def assert_error(result, kind: DecodeErrorKind, match: str = "") -> DecodeError:
    assert isinstance(result, DecodeError), result
    assert result.kind is kind, result
    assert match in result.reason, result
    return result


# --- round trips --------------------------------------------------------------------------------


@given(messages)
@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
def test_plain_round_trip_is_exact(msg):
    out = decode(encode(msg))
    assert out == msg
    assert type(out) is type(msg)
    assert decode(encode(msg), type(msg)) == msg
    assert Codec(compact=False).decode(Codec(ARENA, compact=False).encode(msg)) == msg


@given(messages)
def test_compact_codec_is_plain_for_everything_but_plans(msg):
    if not isinstance(msg, Plan):
        assert COMPACT.encode(msg) == encode(msg)


def test_decoded_arrays_are_read_only():
    out = decode(encode(sample_plan()))
    assert isinstance(out, Plan)
    assert not out.obs_X.flags.writeable and not out.obs_y.flags.writeable


@st.composite
def arena_and_plan(draw):
    x0 = draw(st.floats(-1e4, 1e4))
    y0 = draw(st.floats(-1e4, 1e4))
    w = draw(st.floats(1e-3, 1e4))
    h = draw(st.floats(1e-3, 1e4))
    arena = ((x0, x0 + w), (y0, y0 + h))
    n = draw(st.integers(1, 50))
    ux = draw(hnp.arrays(np.float64, (n, 2), elements=st.floats(0.0, 1.0)))
    X = np.column_stack((x0 + ux[:, 0] * w, y0 + ux[:, 1] * h))
    X = np.clip(X, [arena[0][0], arena[1][0]], [arena[0][1], arena[1][1]])
    y = draw(hnp.arrays(np.float64, (n,), elements=st.floats(-1e30, 1e30)))
    return arena, sample_plan(obs_X=X, obs_y=y)


def _value_range(data: bytes) -> tuple[float, float]:
    """Read the float32 value range from the compact block (layout in codec's docstring)."""
    block = msgpack.unpackb(data[2:], raw=False, ext_hook=msgpack.ExtType)[7]
    return struct.unpack_from("<4d2f", block)[4:]


@given(arena_and_plan())
@settings(max_examples=300)
def test_compact_round_trip_error_bound(case):
    """|x' - x| <= (arena span / 65535) / 2 and |y' - y| <= ((hi - lo) / 65535) / 2.

    The only slack is float64 rounding in (de)quantisation: a few ulps of the span and of the
    largest coordinate magnitude (4 eps is 2x what the operation count needs).
    """
    arena, msg = case
    data = Codec(arena).encode(msg)
    assert data[1] == PLAN_COMPACT
    out = decode(data, Plan)
    assert isinstance(out, Plan)
    # everything but the observations is exact
    assert (out.run, out.seq, out.position, out.waypoint, out.decision_index) == (
        msg.run, msg.seq, msg.position, msg.waypoint, msg.decision_index,
    )  # fmt: skip
    for axis in (0, 1):
        lo, hi = arena[axis]
        span = hi - lo
        slack = 4 * EPS * (span + max(abs(lo), abs(hi)))
        err = np.abs(out.obs_X[:, axis] - msg.obs_X[:, axis]).max()
        assert err <= span / 65535 / 2 + slack
    vlo, vhi = _value_range(data)
    ymin, ymax = float(msg.obs_y.min()), float(msg.obs_y.max())
    # float32 range rounded outwards: contains [min, max], at most one float32 ulp wider each side
    assert vlo <= ymin and vhi >= ymax
    ulp32 = float(np.spacing(np.float32(abs(vlo)))) + float(np.spacing(np.float32(abs(vhi))))
    assert vhi - vlo <= (ymax - ymin) + ulp32 + 4 * EPS * max(abs(vlo), abs(vhi))
    vslack = 4 * EPS * ((vhi - vlo) + max(abs(vlo), abs(vhi)))
    assert np.abs(out.obs_y - msg.obs_y).max() <= (vhi - vlo) / 65535 / 2 + vslack


def test_compact_bound_is_attained_halfway_between_codes():
    """A position halfway between two codes has error = half a step (the bound is tight)."""
    step = 48.0 / 65535
    x = -24.0 + 1000.5 * step
    msg = sample_plan(n=2, obs_X=[[x, 0.0], [-24.0, 24.0]], obs_y=[0.0, 1.0])
    out = decode(COMPACT.encode(msg))
    assert isinstance(out, Plan)
    assert abs(abs(out.obs_X[0, 0] - x) - step / 2) < 1e-12
    assert out.obs_X[1].tolist() == [-24.0, 24.0]  # the walls are codes 0 and 65535: exact
    assert out.obs_y.tolist() == [0.0, 1.0]  # min and max of the batch are exact too
    odd = decode(COMPACT.encode(sample_plan(n=2, obs_y=[0.1, 0.7])))  # not float32 values
    lo, hi = _value_range(COMPACT.encode(sample_plan(n=2, obs_y=[0.1, 0.7])))
    assert odd.obs_y.tolist() == [lo, hi] and lo < 0.1 and hi > 0.7


def test_compact_edge_cases():
    empty = sample_plan(n=0)
    assert decode(COMPACT.encode(empty)) == empty
    flat = sample_plan(n=3, obs_y=[0.5, 0.5, 0.5])  # zero range; 0.5 is a float32
    assert decode(COMPACT.encode(flat)).obs_y.tolist() == [0.5, 0.5, 0.5]
    tiny = 1e-12  # float noise at the wall is tolerated and clipped
    ok = decode(COMPACT.encode(sample_plan(n=1, obs_X=[[24.0 + tiny, -24.0 - tiny]])))
    assert ok.obs_X.tolist() == [[24.0, -24.0]]
    with pytest.raises(ValueError, match="inside the arena"):
        COMPACT.encode(sample_plan(n=1, obs_X=[[24.1, 0.0]]))
    with pytest.raises(ValueError, match="float32 range"):
        COMPACT.encode(sample_plan(n=2, obs_y=[0.0, 1e39]))
    with pytest.raises(ValueError, match="needs arena_bounds"):
        Codec()
    with pytest.raises(TypeError, match="transport messages"):
        encode("hello")  # type: ignore[arg-type]


@pytest.mark.parametrize("n", [1, 10, 400, MAX_BATCH // 2])
def test_compact_costs_six_bytes_per_observation(n):
    assert bytes_per_observation(COMPACT, n) == 6.0


def test_plain_costs_24_bytes_per_observation():
    assert bytes_per_observation(Codec(compact=False), 400) == 24.0
    assert bytes_per_observation(None, 400) == 24.0
    with pytest.raises(ValueError, match=r"n must be in \[1, 2048\]"):
        bytes_per_observation(COMPACT, 0)


def test_largest_messages_fit_their_limits():
    run = "r" * 64
    big = 2**63 - 1
    head = {"run": run, "sender": big, "seq": big, "t": 1e308}
    full = np.full((MAX_BATCH, 2), -1.2345678901234e300)
    largest = [
        Plan(**head, position=(1e308, 1e308), waypoint=(1e308, 1e308),
             previous_waypoint=(1e308, 1e308), obs_X=full, obs_y=full[:, 0], decision_index=big),
        Leg(**head, start=(1e308, 1e308), end=(1e308, 1e308), t_start=1e308, t_end=1e308),
        FieldQuery(**head, points=np.full((MAX_POINTS, 2), 1e300), first_sample_index=big),
        FieldReading(**head, values=np.full(MAX_POINTS, 1e300), query_seq=big),
        MissionEnd(**head, reason="no_robots", t_end=1e308, robot=big, source=(1e308, 1e308)),
        KnowledgeQuery(**head, bounds=[[-1e308, 1e308]] * 2, nx=MAX_GRID, ny=MAX_GRID),
        KnowledgeReply(**head, mean=np.full((MAX_GRID,) * 2, 1e300),
                       std=np.full((MAX_GRID,) * 2, 1e300), n_obs=big, decisions=big),
        RobotReport(**head, decisions=big, distance_m=1e308, radio_sent=big,
                    radio_bytes_sent=big, observations_sent=big, received=big, delivered=big,
                    dropped=dict.fromkeys(CAUSES, big), malformed=big, aoi_sum_s=1e308,
                    aoi_max_s=1e308, decision_ms=np.full(MAX_DECISIONS, 1e300),
                    events=np.tile([1e300, 1e9, 1e9, 1e15, 1e9, 0.0, 5.0, -1.0], (MAX_EVENTS, 1)),
                    crashed=True, field_errors=big, knowledge_gain_mean=1e308, n_obs=big,
                    n_own_obs=big, position=(1e308, 1e308),
                    peer_plans=np.full((MAX_BATCH, 5), 1e300)),
    ]  # fmt: skip
    assert {type(m) for m in largest} == set(MESSAGE_TYPES)
    for msg in largest:
        data = encode(msg)
        assert len(data) <= MAX_BYTES[type(msg)], type(msg).__name__
        assert decode(data) == msg


# --- hostile input ------------------------------------------------------------------------------


@given(st.binary(max_size=512))
@settings(max_examples=500)
def test_random_bytes_never_raise(data):
    out = decode(data)
    assert isinstance(out, Message | DecodeError)


@given(st.binary(max_size=200))
def test_random_bodies_behind_valid_headers_never_raise(body):
    for tag in [*TAGS.values(), PLAN_COMPACT]:
        out = decode(bytes((FORMAT_VERSION, tag)) + body)
        assert isinstance(out, Message | DecodeError)


@given(messages)
@settings(max_examples=60, suppress_health_check=[HealthCheck.too_slow])
def test_every_truncation_is_refused(msg):
    for data in (encode(msg), COMPACT.encode(sample_plan(n=3))):
        for cut in range(len(data)):
            out = decode(data[:cut])
            assert isinstance(out, DecodeError), cut
            assert out.kind in (DecodeErrorKind.HEADER, DecodeErrorKind.MSGPACK)


hostile_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.floats(),
    st.text(max_size=20),
    st.binary(max_size=40),
    st.lists(st.floats() | st.integers(-5, 5), max_size=5),
)


@given(messages, st.data())
@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
def test_wrong_field_values_never_raise(msg, data):
    body = body_of(msg)
    i = data.draw(st.integers(0, len(body) - 1))
    body[i] = data.draw(hostile_values)
    out = decode(payload(TAGS[type(msg)], body))
    assert isinstance(out, Message | DecodeError)
    if isinstance(out, DecodeError):
        assert out.kind in (DecodeErrorKind.SCHEMA, DecodeErrorKind.MSGPACK)


@pytest.mark.parametrize("cls", MESSAGE_TYPES)
def test_schema_errors_name_the_field(cls):
    example = {
        Plan: sample_plan(),
        Leg: Leg(run="r", sender=0, seq=0, t=0, start=(0, 0), end=(1, 1), t_start=0, t_end=1),
        FieldQuery: FieldQuery(
            run="r", sender=0, seq=0, t=0, points=[[0, 0]], first_sample_index=0
        ),
        FieldReading: FieldReading(run="r", sender=-1, seq=0, t=0, values=[1.0], query_seq=0),
        MissionEnd: MissionEnd(
            run="r", sender=-1, seq=0, t=0, reason="timeout", t_end=1, robot=None, source=(0, 0)
        ),
        KnowledgeQuery: KnowledgeQuery(
            run="r", sender=-1, seq=0, t=0, bounds=[[0, 1]] * 2, nx=2, ny=2
        ),
        KnowledgeReply: KnowledgeReply(
            run="r", sender=0, seq=0, t=0, mean=[[0.0]], std=[[1.0]], n_obs=0, decisions=0
        ),
        RobotReport: REPORT,
    }[cls]
    for i, name in enumerate(cls.model_fields):
        body = body_of(example)
        body[i] = "a/b"  # invalid for every field, including the run id and the literal
        err = assert_error(decode(payload(TAGS[cls], body)), DecodeErrorKind.SCHEMA)
        assert f"{cls.__name__}.{name}:" in err.reason


def test_nan_and_inf_are_refused():
    body = body_of(sample_plan())
    body[3] = math.nan
    assert_error(decode(payload(1, body)), DecodeErrorKind.SCHEMA, "Plan.t:")
    body = body_of(sample_plan(n=2))
    body[7] = f64_ext([[0.0, 0.0], [math.inf, 0.0]])
    assert_error(
        decode(payload(1, body)), DecodeErrorKind.SCHEMA, "Plan.obs_X: Value error, must be finite"
    )


def test_huge_arrays_are_refused():
    n = MAX_BATCH + 1
    body = body_of(sample_plan())
    body[7], body[8] = f64_ext(np.zeros((n, 2))), f64_ext(np.zeros(n))
    assert_error(decode(payload(1, body)), DecodeErrorKind.SCHEMA, f"at most {MAX_BATCH}")
    # more than the type's byte limit is refused from the length alone, before any parsing
    big = bytes((FORMAT_VERSION, 1)) + b"\xff" * MAX_BYTES[Plan]
    assert_error(decode(big), DecodeErrorKind.OVERSIZE, "Plan payload")
    assert_error(decode(b"\x01\x07" + bytes(4 << 20)), DecodeErrorKind.OVERSIZE)
    # a length prefix claiming 4 GiB in a tiny payload
    lie = bytes((FORMAT_VERSION, 1)) + b"\x9a" + b"\xc6\xff\xff\xff\xff"
    assert_error(decode(lie), DecodeErrorKind.MSGPACK)


def test_bad_array_extensions_are_refused():
    body = body_of(sample_plan(n=1))
    for ext in (
        msgpack.ExtType(1, b""),
        msgpack.ExtType(1, b"\x03" + bytes(12)),  # ndim 3
        msgpack.ExtType(1, b"\x01\x02\x00\x00\x00" + bytes(8)),  # shape (2,) but one value
        msgpack.ExtType(2, bytes(8)),  # unknown extension
    ):
        body[8] = ext
        assert_error(decode(payload(1, body)), DecodeErrorKind.MSGPACK, "Plan body")


def test_bad_compact_blocks_are_refused():
    body = msgpack.unpackb(COMPACT.encode(sample_plan(n=2))[2:], raw=False)
    block = body[7]
    cases = {
        block[:-1]: "not 40 + 6 n",
        struct.pack("<4d2f", 0, math.nan, 0, 1, 0, 1) + bytes(6): "bounds",
        struct.pack("<4d2f", 0, 1, 0, 1, 1, 0) + bytes(6): "lo <= hi",
        struct.pack("<4d2f", 0, 1, 0, 1, 0, 1) + bytes(6 * (MAX_BATCH + 1)): "at most",
        "text": "must be bytes",
    }
    for bad, match in cases.items():
        body[7] = bad
        assert_error(decode(payload(PLAN_COMPACT, body)), DecodeErrorKind.SCHEMA, match)


def test_header_type_and_framing_errors():
    good = encode(sample_plan())
    assert_error(decode("text"), DecodeErrorKind.TYPE, "must be bytes")  # type: ignore[arg-type]
    assert_error(decode(None), DecodeErrorKind.TYPE)  # type: ignore[arg-type]
    assert_error(decode(good, Leg), DecodeErrorKind.TYPE, "expected Leg (got Plan)")
    assert_error(decode(b""), DecodeErrorKind.HEADER, "too short")
    assert_error(decode(b"\x02" + good[1:]), DecodeErrorKind.HEADER, "format version")
    assert_error(decode(b"\x01\x63" + good[2:]), DecodeErrorKind.HEADER, "unknown type tag 99")
    assert_error(decode(good + b"\x00"), DecodeErrorKind.MSGPACK, "Plan body")
    assert_error(decode(payload(1, [1, 2])), DecodeErrorKind.SCHEMA, "list of 10 field values")
    assert_error(decode(b"\x01\x01\x81\x01\x02"), DecodeErrorKind.MSGPACK)  # maps are refused
    assert_error(decode(b"\x01\x01" + b"\x91" * 2000), DecodeErrorKind.MSGPACK)  # deep nesting
    assert isinstance(decode(bytearray(good)), Plan)
    assert isinstance(decode(memoryview(good)), Plan)


def test_decode_error_value():
    err = DecodeError("schema", "Plan.t: bad")
    assert err.kind is DecodeErrorKind.SCHEMA and str(err) == "schema: Plan.t: bad"
    assert repr(err) == "DecodeError(kind='schema', reason='Plan.t: bad')"


@given(arena_and_plan())
def test_range_ends_decode_exactly(case):
    """Codes 0 and 65535 decode to the exact range ends (walls of the arena, lo and hi)."""
    arena, msg = case
    (x0, x1), (y0, y1) = arena
    X = np.vstack(([x0, y1], msg.obs_X, [x1, y0]))
    y = np.concatenate(([0.0], msg.obs_y, [0.0]))
    data = Codec(arena).encode(sample_plan(n=len(X), obs_X=X, obs_y=y))
    out = decode(data)
    assert out.obs_X[0].tolist() == [x0, y1] and out.obs_X[-1].tolist() == [x1, y0]
    lo, hi = _value_range(data)
    assert lo <= out.obs_y.min() and out.obs_y.max() <= hi
