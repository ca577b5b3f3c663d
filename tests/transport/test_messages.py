"""Schemas of transport.messages: bounds, finiteness, shapes, immutability, error locations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from transport.messages import (
    MAX_BATCH,
    MAX_GRID,
    MAX_POINTS,
    MESSAGE_TYPES,
    FieldQuery,
    FieldReading,
    KnowledgeQuery,
    KnowledgeReply,
    Leg,
    Message,
    MissionEnd,
    Plan,
    as_bounds,
)

HEAD = {"run": "run-1", "sender": 2, "seq": 7, "t": 10.0}


def plan(**kw):
    base = dict(
        HEAD,
        position=(1.0, 1.0),
        waypoint=(2.0, 1.5),
        previous_waypoint=(0.0, 0.0),
        obs_X=np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 1.0]]),
        obs_y=np.array([0.1, 0.2, 0.3]),
        decision_index=1,
    )
    base.update(kw)
    return Plan(**base)


def error_locs(exc: pytest.ExceptionInfo[ValidationError]) -> list[tuple]:
    return [e["loc"] for e in exc.value.errors()]


def test_every_type_is_a_frozen_strict_message():
    for cls in MESSAGE_TYPES:
        assert issubclass(cls, Message)
        assert cls.model_config["frozen"] and cls.model_config["extra"] == "forbid"
        assert list(cls.model_fields)[:4] == ["run", "sender", "seq", "t"]


def test_plan_holds_read_only_copies():
    X = np.array([[0.0, 0.0], [1.0, 1.0]])
    y = np.array([1.0, 2.0])
    p = plan(obs_X=X, obs_y=y)
    assert p.obs_X.dtype == np.float64 and not p.obs_X.flags.writeable
    assert not p.obs_y.flags.writeable
    assert X.flags.writeable  # the caller's array is not frozen ...
    X[0, 0] = 99.0  # ... and changing it does not change the message
    assert p.obs_X[0, 0] == 0.0
    with pytest.raises(ValueError, match="read-only"):
        p.obs_y[0] = 5.0
    with pytest.raises(ValidationError, match="frozen"):
        p.seq = 8  # type: ignore[misc]


def test_numpy_scalars_and_lists_are_accepted():
    p = plan(sender=np.int64(3), seq=np.int32(4), t=np.float32(1.5), position=np.array([1, 2]))
    assert (p.sender, p.seq, p.t, p.position) == (3, 4, 1.5, (1.0, 2.0))
    assert type(p.sender) is int
    q = plan(obs_X=[[0, 1]], obs_y=[2])  # ints coerce to float64
    assert q.obs_X.dtype == np.float64 and q.obs_y.tolist() == [2.0]


@pytest.mark.parametrize("empty", [[], np.empty(0), np.empty((0, 2))])
def test_empty_observations(empty):
    p = plan(obs_X=empty, obs_y=[])
    assert p.obs_X.shape == (0, 2) and p.obs_y.shape == (0,)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("t", math.nan),
        ("t", math.inf),
        ("position", (0.0, math.nan)),
        ("waypoint", (math.inf, 0.0)),
        ("obs_y", [0.0, math.nan, 1.0]),
        ("obs_X", [[0.0, 0.0], [math.inf, 1.0], [2.0, 2.0]]),
    ],
)
def test_non_finite_values_are_refused_naming_the_field(field, value):
    with pytest.raises(ValidationError) as exc:
        plan(**{field: value})
    assert (field,) in error_locs(exc) or any(loc[0] == field for loc in error_locs(exc))


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("run", "a/b", "run id"),
        ("run", "", "run id"),
        ("run", "x" * 65, "run id"),
        ("sender", -2, "greater than or equal to -1"),
        ("sender", True, "valid integer"),
        ("sender", "3", "valid integer"),
        ("seq", -1, "greater than or equal to 0"),
        ("seq", 2**63, "less than or equal"),
        ("seq", 1.0, "valid integer"),
        ("t", -0.5, "greater than or equal to 0"),
        ("t", "1.0", "valid number"),
        ("decision_index", -1, "greater than or equal to 0"),
        ("position", (1.0, 2.0, 3.0), "at most 2"),
        ("position", np.zeros(3), "pair"),
        ("obs_y", ["1", "2", "3"], "real numbers"),
        ("obs_y", np.ones(3, dtype=complex), "real numbers"),
        ("obs_y", np.ones((3, 1)), "1-D"),
        ("obs_X", np.ones((3, 3)), r"shape \(n, 2\)"),
        ("obs_X", "abc", "array or a list"),
    ],
)
def test_bad_header_and_fields(field, value, match):
    with pytest.raises(ValidationError, match=match) as exc:
        plan(**{field: value})
    assert error_locs(exc)[0][0] == field


def test_batch_bounds():
    n = MAX_BATCH
    assert plan(obs_X=np.zeros((n, 2)), obs_y=np.zeros(n)).obs_y.shape == (n,)
    with pytest.raises(ValidationError, match=f"at most {MAX_BATCH}"):
        plan(obs_X=np.zeros((n + 1, 2)), obs_y=np.zeros(n + 1))
    with pytest.raises(ValidationError, match=f"at most {MAX_BATCH}"):
        plan(obs_y=[0.0] * (n + 1))
    with pytest.raises(ValidationError, match=f"at most {MAX_POINTS}"):
        FieldQuery(**HEAD, points=np.zeros((MAX_POINTS + 1, 2)), first_sample_index=0)
    with pytest.raises(ValidationError, match=f"at most {MAX_POINTS}"):
        FieldReading(**HEAD, values=np.zeros(MAX_POINTS + 1), query_seq=0)


def test_obs_lengths_must_match():
    with pytest.raises(ValidationError, match="obs_X has 3 rows but obs_y has 2 values"):
        plan(obs_y=[1.0, 2.0])


def test_extra_fields_are_forbidden():
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        plan(robot=3)


def test_leg_times_ordered():
    leg = Leg(**HEAD, start=(0, 0), end=(1, 0), t_start=4.0, t_end=4.0)
    assert leg.t_end == leg.t_start
    with pytest.raises(ValidationError, match="t_end must be >= t_start"):
        Leg(**HEAD, start=(0, 0), end=(1, 0), t_start=4.0, t_end=3.0)


def test_mission_end():
    end = MissionEnd(**HEAD, reason="found", t_end=42.5, robot=3, source=(1.9, 2.3))
    assert end.robot == 3
    assert MissionEnd(**HEAD, reason="timeout", t_end=1, robot=None, source=(0, 0)).robot is None
    with pytest.raises(ValidationError, match="robot must name the finder"):
        MissionEnd(**HEAD, reason="found", t_end=1, robot=None, source=(0, 0))
    with pytest.raises(ValidationError, match="'found', 'timeout' or 'no_robots'") as exc:
        MissionEnd(**HEAD, reason="lost", t_end=1, robot=None, source=(0, 0))
    assert error_locs(exc) == [("reason",)]


def test_field_query_and_reading():
    q = FieldQuery(**HEAD, points=[[0, 0], [1, 1]], first_sample_index=17)
    assert q.points.shape == (2, 2) and q.first_sample_index == 17
    r = FieldReading(**dict(HEAD, sender=-1), values=[0.5, 0.7], query_seq=7)
    assert r.sender == -1 and r.values.tolist() == [0.5, 0.7]


def test_knowledge_query_bounds_and_grid_limits():
    q = KnowledgeQuery(**HEAD, bounds=np.array([[0, 2.4], [0, 2.4]]), nx=MAX_GRID, ny=1)
    assert q.bounds == ((0.0, 2.4), (0.0, 2.4))
    with pytest.raises(ValidationError, match="min < max"):
        KnowledgeQuery(**HEAD, bounds=[[1, 0], [0, 1]], nx=4, ny=4)
    with pytest.raises(ValidationError, match="less than or equal to 256") as exc:
        KnowledgeQuery(**HEAD, bounds=[[0, 1], [0, 1]], nx=MAX_GRID + 1, ny=4)
    assert error_locs(exc) == [("nx",)]
    with pytest.raises(ValidationError, match="greater than or equal to 1"):
        KnowledgeQuery(**HEAD, bounds=[[0, 1], [0, 1]], nx=4, ny=0)


def test_knowledge_reply():
    r = KnowledgeReply(**HEAD, mean=np.zeros((3, 4)), std=np.ones((3, 4)), n_obs=10, decisions=2)
    assert r.mean.shape == (3, 4) and not r.std.flags.writeable
    with pytest.raises(ValidationError, match="must have one shape"):
        KnowledgeReply(**HEAD, mean=np.zeros((3, 4)), std=np.ones((4, 3)), n_obs=1, decisions=0)
    with pytest.raises(ValidationError, match="std must be >= 0"):
        KnowledgeReply(**HEAD, mean=np.zeros((1, 2)), std=[[1.0, -1e-9]], n_obs=1, decisions=0)
    with pytest.raises(ValidationError, match=r"\(ny, nx\)") as exc:
        KnowledgeReply(
            **HEAD, mean=np.zeros((1, 257)), std=np.zeros((1, 257)), n_obs=0, decisions=0
        )
    assert {loc[0] for loc in error_locs(exc)} == {"mean", "std"}


def test_equality_and_hash_compare_arrays_by_value():
    a, b = plan(), plan()
    assert a == b and hash(a) == hash(b)
    assert a != plan(obs_y=[0.1, 0.2, 0.31])
    assert a != plan(seq=8)
    empty_1d, empty_2d = plan(obs_X=[], obs_y=[]), plan(obs_X=np.empty((0, 2)), obs_y=np.empty(0))
    assert empty_1d == empty_2d
    assert len({a, b, plan(seq=9)}) == 2


def test_as_bounds():
    assert as_bounds([[-24, 24], [-24, 24]]) == ((-24.0, 24.0), (-24.0, 24.0))
    for bad in ([[0, 1]], [[0, 1], [1, 1]], [[0, math.nan], [0, 1]], "x", [[0, 1], [0, "a"]]):
        with pytest.raises(ValueError, match="bounds"):
            as_bounds(bad)
