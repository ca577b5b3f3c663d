"""The shared geometry: one arena type, one timed leg, one track (closed forms and properties)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.geometry import Arena, Segment, Track, leg_samples


def test_arena_validates_and_exposes_read_only_arrays():
    a = Arena(((0, 2.4), (-1, 1)))
    assert a.bounds == ((0.0, 2.4), (-1.0, 1.0))
    assert a.lower.tolist() == [0.0, -1.0] and a.size.tolist() == [2.4, 2.0]
    assert a.diagonal == pytest.approx(math.hypot(2.4, 2.0))
    with pytest.raises(ValueError, match="read-only"):
        a.lower[0] = 5.0
    assert Arena(bounds=[[0, 2.4], [-1, 1]]) == a and hash(Arena(a.bounds)) == hash(a)
    assert pickle.loads(pickle.dumps(a)) == a


@pytest.mark.parametrize(
    ("bounds", "match"),
    [
        (((1, 0), (0, 1)), "xmin must be < xmax"),
        (((0, 1), (2, 2)), "ymin must be < ymax"),
        (((0, math.nan), (0, 1)), "finite"),
        (((0, 1),), "required"),
    ],
)
def test_arena_refuses_bad_bounds(bounds, match):
    with pytest.raises(ValueError, match=match):
        Arena(bounds)


def test_arena_contains_and_clip():
    a = Arena(((0, 1), (0, 1)))
    assert a.contains([1.0, 0.0]) and not a.contains([1.0 + 1e-12, 0.0])
    assert a.contains([1.0 + 1e-12, 0.0], tol=1e-9)
    assert a.contains(np.array([[0.5, 0.5], [2, 2]])).tolist() == [True, False]
    assert a.clip(np.array([[2.0, -1.0]])).tolist() == [[1.0, 0.0]]


def test_segment_position_truncate_and_length():
    s = Segment.of(2.0, 6.0, (0, 0), (4, 0))
    assert s.length == 4.0
    assert s.position_at(1.0).tolist() == [0.0, 0.0]  # before: the start
    assert s.position_at(3.0).tolist() == [1.0, 0.0]
    assert s.position_at(9.0).tolist() == [4.0, 0.0]  # after: the end
    cut = s.truncate(5.0)
    assert (cut.t0, cut.t1, cut.end.tolist()) == (2.0, 5.0, [3.0, 0.0])
    assert s.truncate(0.0).end.tolist() == [0.0, 0.0] and s.truncate(99.0).t1 == 6.0
    assert s.length_until(4.0) == 2.0 and s.length_until(1.0) == 0.0
    assert Segment.of(1, 1, (0, 0), (0, 0)).position_at(1.0).tolist() == [0.0, 0.0]


def test_track_position_holds_between_legs_and_before_the_first():
    tr = Track([(1, 2, (0, 0), (1, 0)), (3, 4, (1, 0), (1, 1))])
    assert tr.position_at(0.0).tolist() == [0.0, 0.0]
    assert tr.position_at(0.0, before=(9, 9)).tolist() == [9.0, 9.0]
    assert tr.position_at(2.5).tolist() == [1.0, 0.0]
    assert tr.position_at(3.5).tolist() == [1.0, 0.5]
    with pytest.raises(ValueError, match="at least one leg"):
        Track().position_at(0.0)
    with pytest.raises(ValueError, match="time order"):
        tr.append((2.0, 5.0, (0, 0), (1, 1)))


def test_track_until_keeps_finished_legs_and_cuts_the_current_one():
    tr = Track([(0, 2, (0, 0), (2, 0)), (2, 4, (2, 0), (2, 2)), (4, 6, (2, 2), (0, 2))])
    legs = tr.until(3.0)
    assert len(legs) == 2 and legs[0] is tr[0]
    assert legs[1].t1 == 3.0 and legs[1].end.tolist() == [2.0, 1.0]
    assert tr.until(math.inf) == tr.legs
    assert tr.length(3.0) == 3.0 and tr.length() == 6.0


def test_truncate_last_shortens_in_place():
    tr = Track([(0, 10, (0, 0), (10, 0))])
    leg = tr.truncate_last(4.0)
    assert tr.last is leg and leg.end.tolist() == [4.0, 0.0] and leg.t1 == 4.0


def test_leg_samples_match_the_papers_first_leg():
    ts, pts = leg_samples(np.zeros(2), np.array([0.4, 0.0]), 0.0, 4.0, 1.0)
    assert ts.tolist() == [1.0, 2.0, 3.0, 4.0]
    np.testing.assert_allclose(pts[:, 0], [0.1, 0.2, 0.3, 0.4])
    assert leg_samples(np.zeros(2), np.ones(2), 0.0, 0.5, 1.0)[1].shape == (0, 2)


legs_st = st.lists(
    st.tuples(
        st.floats(0, 10), st.floats(0, 10), st.floats(-5, 5), st.floats(-5, 5), st.floats(0, 3)
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=80, deadline=None)
@given(legs_st, st.floats(0, 60))
def test_length_until_equals_the_length_of_the_legs_driven(raw, t):
    # Contiguous legs with a pause between some: the two ways of measuring must agree.
    tr, now, here = Track(), 0.0, np.zeros(2)
    for dt, pause, dx, dy, _ in raw:
        end = here + np.array([dx, dy])
        tr.append(Segment(now, now + dt, here, end))
        now, here = now + dt + pause, end
    driven = sum(s.length for s in tr.until(t))
    assert tr.length(t) == pytest.approx(driven, rel=1e-9, abs=1e-9)
    started = [s for s in tr if s.t0 < t]
    if started and all(s.t0 != t for s in tr):  # not at the instant a (zero-length) leg starts
        assert np.allclose(tr.position_at(t), tr.until(t)[-1].end)


def test_positions_at_equals_position_at_one_by_one():
    from transport.geometry import Segment, Track

    tr = Track()
    tr.append(Segment(1.0, 3.0, np.array([0.0, 0.0]), np.array([2.0, 1.0])))
    tr.append(Segment(4.0, 4.0, np.array([2.0, 1.0]), np.array([2.0, 1.0])))  # zero duration
    tr.append(Segment(4.0, 9.5, np.array([2.0, 1.0]), np.array([-1.0, 3.3])))
    ts = np.array([-1.0, 0.0, 1.0, 1.7, 3.0, 3.5, 4.0, 4.2, 7.77, 9.5, 12.0, 2.9999])
    for before in (None, (5.0, 5.0)):
        ref = np.array([tr.position_at(float(t), before) for t in ts])
        np.testing.assert_array_equal(tr.positions_at(ts, before), ref)
    assert tr.positions_at(np.empty(0)).shape == (0, 2)
