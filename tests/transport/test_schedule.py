"""The schedule's indexes against the plain definition of a safe release, on random worlds.

:class:`Plain` decides as the definition in ``docs/transport.md`` reads: every candidate in key
order, each checked against every other live participant, whose next-send bound looks at every
sender (O(participants²) per release). :class:`~transport.schedule.Schedule` keeps indexes to do
the same in O(changes); both must give the same releases, cuts and deaths in the same order.
"""

from __future__ import annotations

import bisect
import math
import random

import pytest

from transport.schedule import Key, Release, Schedule, _State


class Plain(Schedule):
    """The same decisions, computed from the definitions without any index."""

    def _first_undelivered(self, pid: int, s: _State, stream: str) -> Key | None:
        firsts = []
        got = s.delivered.get(stream, {})
        for q, qs in self.p.items():
            if q == pid or qs.sent.get(stream, 0) <= got.get(q, 0):
                continue
            ks, counts = qs.history[stream]
            firsts.append(ks[bisect.bisect_right(counts, got.get(q, 0))])
        return min(firsts, default=None)

    def _next_send(self, q: int, qs: _State, exclude: int) -> Key:
        if qs.running is not None or not qs.wake_on:
            return self._plain_next(q, qs)
        best: Key = self._wake_key(q, qs)
        others = [(u, us) for u, us in self.p.items() if u not in (q, exclude)]
        live = [(u, us) for u, us in others if not (us.dead or us.done)]
        for stream in qs.wake_on:
            lat = self._lat(stream)
            first = self._woken_key(q, qs, stream)
            if first is not None:
                best = min(best, first)
            for r, rs in live:
                if rs.pubs is None or stream in rs.pubs:
                    if rs.wake_on and rs.horizon is None:  # may be woken early: anyone's next
                        k = min(self._plain_next(u, us) for u, us in live)
                    else:
                        k = self._plain_next(r, rs)
                    best = min(best, (k[0] + lat, qs.priority, q) if lat else k)
        if qs.horizon is not None:
            best = max(best, (qs.horizon, qs.priority, q))
        return best

    def _safe(self, pid: int, s: _State, key: Key) -> bool:
        for q, qs in self.p.items():
            if q == pid or qs.dead or qs.done:
                continue
            nxt = self._next_send(q, qs, pid)
            if any(self._owes(stream, nxt, key) for stream in self._shared(s, qs)):
                return False
        return True

    def next(self):
        running = [p for p, s in self.p.items() if s.running is not None]
        if not self.ready() or (not self.parallel and running):
            return None
        cands = sorted(
            self._due(p, s)
            for p, s in self.p.items()
            if not (s.dead or s.done or s.running is not None)
        )
        if not cands:
            return None if running else "finished"
        if cands[0][0] == math.inf:
            return None if running else "idle"
        for key in cands:
            if key[0] == math.inf:
                break
            s = self.p[key[-1]]
            if self._safe(key[-1], s, key):
                return self._release(key[-1], s, key)
            if not self.parallel:
                break
        return None


def _world(seed: int):
    """Robots reading the radio (some woken by it, some reading and sending anything), an
    optional simulator woken by legs, latencies below and above a step, ties, horizons."""
    r = random.Random(seed)
    pids = list(range(r.randint(1, 12))) + ([-1] if r.random() < 0.6 else [])
    lookahead = r.choice([None, {"radio": 0.5}, {"radio": 1.0}, {"radio": 0.3, "leg": 0.2}])
    kinds = {}
    for p in pids:
        c = r.random()
        if p == -1:
            kinds[p] = (["leg"], ["sim"], ("leg",), r.random() < 0.5)
        elif c < 0.1:
            kinds[p] = (None, None, (), False)
        elif c < 0.2:
            kinds[p] = (["radio"], ["radio", "leg"], ("radio",), r.random() < 0.5)
        else:
            kinds[p] = (["radio", "sim"], ["radio", "leg"], (), r.random() < 0.3)
    return pids, lookahead, r.random() < 0.8, kinds


def _start(cls: type[Schedule], seed: int, parallel: bool | None = None):
    """World ``seed``'s schedule (``parallel``: the world's own if None) with every participant
    joined and reported; returns it, the participants' kinds and states, the seeded answer
    order, and the ``report(pid, done=, gone=)`` that reports a participant's state."""
    pids, lookahead, own_parallel, kinds = _world(seed)
    s = cls(set(pids), lookahead=lookahead, parallel=own_parallel if parallel is None else parallel)
    rng = random.Random(seed * 7 + 1)
    state = {p: {"step": 0, "sent": {}, "wake": rng.choice([0.0, 0.5, 1.0])} for p in pids}

    def report(p: int, done: bool = False, gone: bool = False) -> None:
        subs, pubs, wake_on, horizon = kinds[p]
        x = state[p]
        if horizon:  # it sends nothing before its wake; a horizon never moves back
            x["horizon"] = max(x.get("horizon", x["wake"]), x["wake"])
        s.on_report("h", p, x["step"], x["wake"], wake_on, dict(x["sent"]), done, p % 3, gone,
                    subs, pubs, x.get("horizon"))  # fmt: skip

    for p in pids:
        s.on_alive(p, True)
        report(p)
    return s, kinds, state, rng, report


def _drive(cls: type[Schedule], seed: int, max_reports: int = 600) -> list:
    """Run a world to its end, answering released participants in a seeded random order
    (some die, leave or finish); return every release (pid, t, step, cut, dead) and event."""
    s, kinds, state, rng, report = _start(cls, seed)
    out: list = []
    pending = []
    for _ in range(max_reports):
        while True:
            rel = s.next()
            if rel is None or isinstance(rel, str):
                break
            out.append((rel.pid, rel.t, rel.step, rel.cut, rel.dead))
            pending.append(rel)
        if isinstance(rel, str) or not pending:
            out.append(rel or "stalled")
            break
        rel = pending.pop(rng.randrange(len(pending)))
        p, x = rel.pid, state[rel.pid]
        x["step"] = rel.step
        for stream in kinds[p][1] or ["radio", "leg"]:
            if rng.random() < 0.6:
                x["sent"][stream] = x["sent"].get(stream, 0) + rng.randint(1, 2)
        if p == -1:
            x["wake"] = 1e9 if kinds[p][2] else rel.t + 1.0
        else:
            x["wake"] = rel.t + rng.choice([0.0, 0.25, 0.5, 1.0, 1.5, 2.0])
            if kinds[p][2] and rng.random() < 0.5:
                x["wake"] = math.inf  # woken by the radio only
        u = rng.random()
        if u < 0.01:
            s.on_alive(p, False)  # its token went: dead
            out.append(("died", p))
            continue
        report(p, done=rel.t > 12 or u > 0.99, gone=0.01 <= u < 0.02)
    return out


@pytest.mark.parametrize("block", range(10))
def test_indexed_schedule_makes_the_plain_definitions_releases(block):
    ends = set()
    for seed in range(block * 60, block * 60 + 60):
        plain, fast = _drive(Plain, seed), _drive(Schedule, seed)
        assert fast == plain, f"world {seed}"
        ends.add(plain[-1])
        assert any(len(r) == 5 for r in plain)
    # every world ends (or is left with participants that wake on nothing): none stalls with
    # candidates left and nothing running
    assert "finished" in ends and ends <= {"finished", "idle"}, ends


class FullCut(Schedule):
    """Checks every release's cut against the full cut computed from the definition: per
    stream the participant reads (and its own), every sender's frames sent by a release before
    this one in the order (latency 0) or at a time ``<= t - L``, counted from the sender's
    history."""

    def _give(self, pid: int, s: _State, key: Key) -> dict[str, dict[int, int]]:
        given = {st: dict(per) for st, per in s.delivered.items()}
        delta = super()._give(pid, s, key)
        full: dict[str, dict[int, int]] = {}
        for q, qs in self.p.items():
            for stream, (ks, counts) in qs.history.items():
                if s.subs is not None and stream not in s.subs and q != pid:
                    continue
                lat = self._lat(stream)
                if q == pid:
                    n = qs.sent.get(stream, 0)
                else:  # sent by a release before this one (no latency), or by t - L
                    n = max((c for k, c in zip(ks, counts, strict=True)
                             if (k < key if lat == 0 else k[0] <= key[0] - lat)),
                            default=0)  # fmt: skip
                if n:
                    full.setdefault(stream, {})[q] = n
        for stream, per in full.items():
            for q, n in per.items():
                before = given.get(stream, {}).get(q, 0)
                assert n >= before, (pid, stream, q, n, before)  # never takes back a frame
                # listed exactly when it grew, with the full count
                assert delta.get(stream, {}).get(q) == (n if n > before else None)
        assert all(q in full.get(st, {}) for st, per in delta.items() for q in per)
        # recorded as given, and the arrays mirror the dicts
        for stream, per in delta.items():
            given.setdefault(stream, {}).update(per)
        assert s.delivered == given
        for stream, got in s.got.items():
            per = s.delivered.get(stream, {})
            assert got.tolist() == [per.get(q, 0) for q in self._ids.tolist()], (pid, stream)
        type(self).checked += 1
        return delta


@pytest.mark.parametrize("block", range(3))
def test_a_release_lists_exactly_the_senders_whose_owed_count_grew(block):
    checked = 0
    for seed in range(block * 60, block * 60 + 60):
        FullCut.checked = 0
        assert _drive(FullCut, seed) == _drive(Schedule, seed)
        checked += FullCut.checked
    assert checked > 500


# -- grants ---------------------------------------------------------------------------------


def _joined(hosts: dict[int, str], wakes: dict[int, float], wake_on=None, sent=None) -> Schedule:
    s = Schedule(set(hosts))
    for pid, host in hosts.items():
        s.on_alive(pid, True)
        on = (wake_on or {}).get(pid, ())
        s.on_report(host, pid, 0, wakes[pid], on, (sent or {}).get(pid, {}), False, 0)
    return s


def test_a_grant_is_bounded_by_the_next_key_of_another_host():
    s = _joined({0: "a", 1: "a", 2: "b", 3: "a"}, {0: 1.0, 1: 2.0, 2: 3.0, 3: 4.0})
    rel = s.next()
    assert (rel.pid, rel.host) == (0, "a")
    assert s.grant(rel) == ((3.0, 0, 2), ())
    # the host runs 0, then 1 (below the bound); then 2 (another host's) comes first
    s.on_report("a", 0, 1, 9.0, (), {"radio": 1}, False, 0)
    assert s.replay(2, 3.0, 1) is None  # not next: 1 is
    rel1 = s.replay(1, 2.0, 1)
    assert (rel1.pid, rel1.cut) == (1, {"radio": {0: 1}})
    s.on_report("a", 1, 1, 9.0, (), {}, False, 0)
    assert s.next().pid == 2


def test_no_grant_where_the_host_cannot_know_the_order():
    # a participant of the host woken by a stream, or latency (several run at once): no grant
    woken = _joined({-1: "a", 0: "a", 1: "b"}, {-1: 50.0, 0: 1.0, 1: 2.0}, {-1: ("leg",)})
    assert woken.grant(woken.next()) is None
    free = _joined({-1: "s", 0: "a", 1: "b"}, {-1: 50.0, 0: 1.0, 1: 2.0}, {-1: ("leg",)})
    rel = free.next()
    assert rel.pid == 0 and free.grant(rel) == ((2.0, 0, 1), ("leg",))  # legs end the batch
    la = Schedule({0, 1}, lookahead={"radio": 1.0}, parallel=False)
    for pid in (0, 1):
        la.on_alive(pid, True)
        la.on_report("a", pid, 0, 1.0 + pid, (), {}, False, 0)
    assert not la.batchable and la.grant(la.next()) is None


def test_changes_since_gives_other_hosts_rises_and_everything_once_trimmed(monkeypatch):
    import transport.schedule as schedule

    monkeypatch.setattr(schedule, "CHANGES_KEPT", 2)
    s = _joined({0: "a", 1: "b", 2: "b"}, {0: 1.0, 1: 2.0, 2: 3.0})
    start = len(s.changes)
    s.on_report("a", 0, 0, 1.0, (), {"radio": 1}, False, 0)
    s.on_report("b", 1, 0, 2.0, (), {"radio": 2}, False, 0)
    assert s.changes_since(start, "a") == ({"radio": {1: 2}}, start + 2)
    assert s.changes_since(start, "b") == ({"radio": {0: 1}}, start + 2)
    for n in range(3, 8):  # the log keeps 2-4 entries: older asks get every count
        s.on_report("b", 2, 0, 3.0, (), {"radio": n}, False, 0)
    assert s.changes_base > start
    assert s.changes_since(start, "a") == ({"radio": {1: 2, 2: 7}}, s.changes_base + 3)


def test_a_participant_woken_by_a_frame_does_not_block_one_due_before_it():
    # 5 is woken by 3's frame at t = 1; 4, due at t = 1 too, comes before 5 in the order: it
    # runs (without 5's frames, which come after), then 5. The bound once put 5's possible send
    # before everyone at t = 1, so 4 waited for 5 and 5 for 4: the clock stalled.
    for make in (Schedule, Plain):
        s = make({3, 4, 5})
        for pid, wake, on in ((3, 1.0, ()), (4, 1.0, ()), (5, 9.0, ("radio",))):
            s.on_alive(pid, True)
            s.on_report("h", pid, 0, wake, on, {}, False, 1, False, ["radio"], ["radio"], None)
        assert s.next().pid == 3
        s.on_report("h", 3, 1, 5.0, (), {"radio": 1}, False, 1, False, ["radio"], ["radio"], None)
        rel = s.next()
        assert (rel.pid, rel.t, rel.cut) == (4, 1.0, {"radio": {3: 1}})
        assert s.next() is None  # one at a time
        s.on_report("h", 4, 1, 5.0, (), {"radio": 1}, False, 1, False, ["radio"], ["radio"], None)
        rel = s.next()
        assert (rel.pid, rel.t, rel.cut) == (5, 1.0, {"radio": {3: 1, 4: 1}})


def _drive_answers(seed: int, parallel: bool, max_reports: int = 600):
    """Like :func:`_drive`, but what a participant does at a step depends only on (world,
    participant, step, release time), not on the order it is answered in: the releases of the
    parallel schedule and of the one-at-a-time one can be compared as sets."""
    s, kinds, state, order, report = _start(Schedule, seed, parallel)
    out, pending = [], []
    for _ in range(max_reports):
        while True:
            rel = s.next()
            if rel is None or isinstance(rel, str):
                break
            cut = sorted((st, sorted(per.items())) for st, per in rel.cut.items())
            out.append((rel.pid, rel.t, rel.step, cut))
            pending.append(rel)
        if isinstance(rel, str) or not pending:
            return sorted(out), rel or "stalled"
        rel = pending.pop(order.randrange(len(pending)))
        p, x = rel.pid, state[rel.pid]
        r = random.Random(f"{seed}/{p}/{rel.step}/{rel.t}")
        x["step"] = rel.step
        # a participant that reported a horizon (its wake) keeps it: woken before, it sends
        # nothing (the simulator's horizon is the earliest time the mission could end)
        quiet = kinds[p][3] and rel.t < x["horizon"]
        for stream in kinds[p][1] or ["radio", "leg"]:
            if r.random() < 0.6 and not quiet:
                x["sent"][stream] = x["sent"].get(stream, 0) + r.randint(1, 2)
        x["wake"] = rel.t + r.choice([0.0, 0.25, 0.5, 1.0, 1.5, 2.0])
        report(p, done=rel.t > 12)
    return sorted(out), "too long"


@pytest.mark.slow
@pytest.mark.parametrize("block", range(4))
def test_parallel_releases_are_the_one_at_a_time_releases(block):
    # With latency, every participant no one can still owe a frame runs at once; the releases
    # (who, when, which step, what cut) are those of the one-at-a-time schedule with the same
    # latency, answered in any order: random worlds with ties, priorities, horizons, streams
    # with and without latency, participants reading or sending anything, robots woken by the
    # radio and a simulator woken by legs (whose releases once came late, or with the legs of
    # participants due after them that had already run: 176 of 264 such worlds differed).
    compared = woken = 0
    for seed in range(block * 150, block * 150 + 150):
        pids, lookahead, _parallel, kinds = _world(seed)
        if not lookahead:
            continue
        par, par_end = _drive_answers(seed, True)
        seq, seq_end = _drive_answers(seed, False)
        if "too long" in (par_end, seq_end):
            continue  # cut short at a different point
        assert par_end == seq_end == "finished" and par == seq, f"world {seed}"
        compared += 1
        woken += any(kinds[p][2] for p in pids)
    assert compared >= 75 and woken >= 50, (compared, woken)


def _joined_full(make, rows, **kw) -> Schedule:
    """A schedule with every ``pid: (wake, wake_on, prio, subs, pubs, horizon)`` joined."""
    s = make(set(rows), **kw)
    for pid, (wake, on, prio, subs, pubs, horizon) in rows.items():
        s.on_alive(pid, True)
        s.on_report("h", pid, 0, wake, on, {}, False, prio, False, subs, pubs, horizon)
    return s


@pytest.mark.parametrize("make", [Schedule, Plain])
def test_a_participant_woken_without_latency_runs_right_after_its_sender(make):
    # 3 and 4 are due at t = 1 (priorities 5, 6); 7 (priority 1) is woken by legs. 3 sends a leg
    # and is due again at once (a step of no duration): 7 runs next, keyed after 3's release,
    # then 3 again (after what its release woke), then 4.
    rows = {
        3: (1.0, (), 5, ["radio"], ["leg"], None),
        4: (1.0, (), 6, ["radio"], ["leg"], None),
        7: (50.0, ("leg",), 1, ["leg"], ["radio"], None),
    }
    s = _joined_full(make, rows)
    assert s.next().pid == 3
    s.on_report("h", 3, 1, 1.0, (), {"leg": 1}, False, 5, False, ["radio"], ["leg"], None)
    rel = s.next()
    assert (rel.pid, rel.t, rel.cut) == (7, 1.0, {"leg": {3: 1}})
    assert s.p[7].order == (1.0, 5, 3, 1.0, 1, 7)
    s.on_report("h", 7, 1, 50.0, ("leg",), {"radio": 1}, False, 1, False, ["leg"], ["radio"], None)
    rel = s.next()
    assert (rel.pid, rel.t, rel.cut) == (3, 1.0, {"leg": {3: 1}, "radio": {7: 1}})  # and its own
    s.on_report("h", 3, 2, 9.0, (), {"leg": 1}, False, 5, False, ["radio"], ["leg"], None)
    assert (s.next().pid, s.p[4].order) == (4, (1.0, 6, 4))


@pytest.mark.parametrize("parallel", [True, False])
def test_a_woken_participant_is_not_given_frames_of_releases_after_it_that_ran_in_parallel(
    parallel,
):
    # Robots 1 and 2 (due at 1.0 and 1.5) read only the radio (latency 1 s), so both run at
    # once; the referee -1 (a horizon of 10 s) is woken by their legs (no latency). Answered 2
    # first, it is still released at 1.0 with 1's leg alone, then at 1.5 with 2's: the
    # one-at-a-time releases. (It was once released at 1.5, the clock's time, with both.)
    rows = {
        1: (1.0, (), 1, ["radio"], ["radio", "leg"], None),
        2: (1.5, (), 1, ["radio"], ["radio", "leg"], None),
        -1: (50.0, ("leg",), 0, ["leg"], ["sim"], 10.0),
    }
    s = _joined_full(Schedule, rows, lookahead={"radio": 1.0}, parallel=parallel)
    robot = (1, False, ["radio"], ["radio", "leg"], None)
    referee: list = []
    pending = []
    while True:
        while isinstance(rel := s.next(), Release):
            pending.append(rel)
        if not pending:
            break
        pending.sort(key=lambda r: -r.pid)  # robot 2 answers first when both run
        rel = pending.pop(0)
        if rel.pid == -1:
            referee.append((rel.t, rel.cut))
            s.on_report("h", -1, rel.step, 50.0, ("leg",), {}, rel.t > 1.2, 0, False, ["leg"],
                        ["sim"], 10.0)  # fmt: skip
        else:
            s.on_report("h", rel.pid, rel.step, 9.0, (), {"radio": 1, "leg": 1}, True, *robot)
    assert s.max_running == (2 if parallel else 1)
    assert referee == [(1.0, {"leg": {1: 1}}), (1.5, {"leg": {2: 1}})]


@pytest.mark.parametrize("parallel", [True, False])
def test_a_horizon_does_not_hide_the_next_release(parallel):
    # 5 is woken by the radio and says it sends nothing before 1.5; released at 1.5 it sends a
    # leg that wakes -1 and is due again at once. -1 runs next (keyed right after 5's release),
    # then 5: with 5's bound its horizon alone, (1.5, 2, 5), -1 waited for 5 and 5 for -1.
    rows = {
        5: (1.5, ("radio",), 2, ["radio"], ["radio", "leg"], 1.5),
        -1: (50.0, ("leg",), 2, ["leg"], ["sim"], None),
    }
    s = _joined_full(Schedule, rows, lookahead={"radio": 1.0}, parallel=parallel)
    assert s.next().pid == 5
    s.on_report("h", 5, 1, 1.5, ("radio",), {"leg": 1}, False, 2, False, ["radio"],
                ["radio", "leg"], 1.5)  # fmt: skip
    rel = s.next()
    assert (rel.pid, rel.t, rel.cut) == (-1, 1.5, {"leg": {5: 1}})
    s.on_report("h", -1, 1, 50.0, ("leg",), {}, False, 2, False, ["leg"], ["sim"], None)
    rel = s.next()
    assert (rel.pid, rel.t, s.p[5].order) == (5, 1.5, (1.5, 2, 5, math.inf, 1, 5))


def test_steps_of_no_duration_in_a_row_keep_a_key_of_fixed_length():
    # A participant that sleeps 0 in a loop: each step is keyed after the one before, by a
    # count (a key one (inf, priority, pid) longer a step grew without bound: quadratic memory
    # in its sends' history).
    s = _joined_full(Schedule, {0: (1.0, (), 0, ["radio"], ["radio"], None),
                                1: (2.0, (), 0, ["radio"], ["radio"], None)})  # fmt: skip
    keys = []
    for step in range(1, 2001):
        rel = s.next()
        assert (rel.pid, rel.t, rel.step) == (0, 1.0, step)
        keys.append(s.p[0].order)
        s.on_report("h", 0, step, 1.0 if step < 2000 else 5.0, (), {"radio": step}, False, 0,
                    False, ["radio"], ["radio"], None)  # fmt: skip
    assert keys == sorted(keys) and len(set(keys)) == len(keys)
    assert max(len(k) for k in keys) == 6 and keys[-1] == (1.0, 0, 0, math.inf, 1999, 0)
    rel = s.next()
    assert (rel.pid, rel.t, rel.cut) == (1, 2.0, {"radio": {0: 2000}})
