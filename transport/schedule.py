"""The virtual clock's decisions, without I/O: :class:`Schedule`.

Feed it the participants' reports and deaths, ask :meth:`Schedule.next` for the next release.
:class:`transport.vclock.VirtualCoordinator` wires it to the bus; the protocol is in
``docs/transport.md``. Pure: no asyncio, no Zenoh; tested against a reference heap.
"""

from __future__ import annotations

import bisect
import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from transport import keys

__all__ = ["Key", "Release", "Schedule"]

Key = tuple
"""``(time, priority, pid)``: the order of events (SimPy's ``(time, priority, counter)``). A
participant woken by a frame without latency whose own key is below its sender's release is
keyed right after that release: the release's key followed by its own (``(t, 5, 3, t, 1, 7)``
sorts after ``(t, 5, 3)`` and before anything after it); a participant's ``n``-th step of no
duration in a row after a release is keyed by that release followed by ``(inf, n, pid)``. So
keys give the order releases are made in, however many run at once."""
_START = -(2**62)  # priority of what was sent before any release (at start)
CHANGES_KEPT = 1 << 16
"""Sent-count rises :attr:`Schedule.changes` keeps at least (it holds at most twice as many)."""


@dataclass(slots=True)
class _State:
    host: str | None = None
    priority: int = 0
    step: int = -1  # last reported step (-1: no report yet)
    released: int = 0  # step of the last release sent
    wake: float = math.inf
    wake_on: tuple[str, ...] = ()
    sent: dict[str, int] = field(default_factory=dict)
    done: bool = False
    alive: bool = False
    dead: bool = False
    subs: frozenset[str] | None = None  # streams it reads (None: unknown, any)
    pubs: frozenset[str] | None = None  # streams it sends on (None: unknown, any)
    horizon: float | None = None  # reported: it sends nothing before this time
    running: float | None = None  # release time of its outstanding step, if any
    order: Key | None = None  # key of its last release (its sends' place in the order)
    death: Key | None = None
    # Per stream and sender: how many of the sender's frames it has been given.
    delivered: dict[str, dict[int, int]] = field(default_factory=dict)
    # Per stream: (key of the release, count after it) of its own sends, in order.
    history: dict[str, tuple[list[Key], list[int]]] = field(default_factory=dict)
    # Per stream: ``delivered`` as an array by sender column (:attr:`Schedule.col`).
    got: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Release:
    """Run ``pid`` (on ``host``) from virtual time ``t`` as its step ``step``.

    ``cut``: per stream and sender, how many of the sender's frames the participant is owed in
    all, for the senders with frames it was not given by an earlier release (the others are
    left out); ``dead``: the participants it knows dead by then.
    """

    pid: int
    host: str
    t: float
    step: int
    cut: dict[str, dict[int, int]]
    dead: tuple[int, ...] = ()


class Schedule:
    """The coordinator's decisions, without I/O (feed it reports and deaths, ask ``next``).

    Semantics (the same however many participants run at once): releases are ordered by key
    (:data:`Key`: participants due at the same time run in ``(priority, pid)`` order; one woken
    by a frame without latency runs right after the release that sent it; one due again at its
    own last key after what that release woke); a participant released at key ``k`` receives,
    on a stream of latency 0, every frame sent by a release before ``k``, and on a stream of
    latency ``L > 0`` (``lookahead``), every frame sent at a time ``<= t - L``. With no latency
    this is the one-at-a-time schedule of a reference heap; with ``L > 0`` participants whose
    events lie within ``L`` of each other do not depend on each other, so :meth:`next` releases
    every participant that is *safe*: no other participant can still send it a frame it is owed
    (conservative lookahead).

    Args:
        roster: the participant ids to wait for.
        record: keep the release trace ``[(t, pid), ...]`` in :attr:`log`.
        lookahead: latency per stream, s (missing streams: 0). Deaths travel like frames of
            ``death_stream``.
        parallel: release every safe participant at once (False: the same semantics one at a
            time, the reference the parallel schedule is tested against).
    """

    def __init__(
        self,
        roster: set[int],
        record: bool = False,
        lookahead: dict[str, float] | None = None,
        death_stream: str = keys.RADIO_STREAM,
        parallel: bool = True,
    ) -> None:
        self.log: list[tuple[float, int]] | None = [] if record else None
        self.roster = frozenset(int(p) for p in roster)
        self.p: dict[int, _State] = {pid: _State() for pid in self.roster}
        # Per stream, by sender column: the sender's sent count and the time of the release
        # that sent its last frame (what a cut needs of every sender, as arrays: a cut
        # compares every sender, and with a broadcast radio nearly every sender is new at
        # every release).
        self.col = {pid: i for i, pid in enumerate(sorted(self.roster))}
        self._ids = np.array(sorted(self.roster), dtype=np.int64)
        self._last_n: dict[str, np.ndarray] = {}
        self._last_t: dict[str, np.ndarray] = {}
        self.t = 0.0
        self.started = False
        self.totals: dict[str, int] = {}
        self.events = 0
        self.max_running = 0  # most participants released at once (with lookahead)
        self.sum_running = 0
        self.lookahead = {k: float(v) for k, v in (lookahead or {}).items() if v > 0}
        self.death_lag = self.lookahead.get(death_stream, 0.0)
        self.parallel = parallel and bool(self.lookahead)
        # Every rise of a sent count, in order: (stream, sender, count). A coordinator tells a
        # host the counts of other hosts' senders from it (:meth:`changes_since`).
        self.changes: list[tuple[str, int, int]] = []
        self.changes_base = 0  # the index of changes[0] (the log is trimmed from the front)
        # Indexes kept up to date at every change of a participant (:meth:`_index`), so that
        # :meth:`next` costs O(changes) instead of O(participants) (1000 robots: a report cost
        # the coordinator ~25 ms of sorting and scanning).
        self._running: set[int] = set()
        self._dead: list[tuple[Key, int]] = []  # (death key, pid), in the order they died
        # Candidates (live, not running): those woken by no stream, sorted by their due key;
        # those woken by streams (the simulator) have a due key that moves with others' sends.
        self._static: list[Key] = []
        self._woken: set[int] = set()
        # Live participants by next-send key (:meth:`_plain_next`): all of them, those sending
        # on each stream, those sending on any (``pubs`` None); and the same for the "fixed"
        # ones (whose bound is the same whoever asks, :meth:`_fixed`); the others by stream.
        self._live: list[tuple[Key, int]] = []
        self._pub: dict[str, list[tuple[Key, int]]] = {}
        self._pub_any: list[tuple[Key, int]] = []
        self._fix: dict[str, list[tuple[Key, int]]] = {}
        self._fix_any: list[tuple[Key, int]] = []
        self._unfixed: set[int] = set()
        self._wpub: dict[str, set[int]] = {}  # live, woken by a stream, no horizon: by pub
        self._wpub_any: set[int] = set()
        self._subs_live: dict[frozenset[str] | None, int] = {}  # live participants per subs
        self._entry: dict[int, tuple] = {}  # pid -> what :meth:`_index` filed it under
        # For participants woken by a stream, per (pid, stream): a heap of (send time of the
        # first frame not given to pid, sender) and the senders in it.
        self._pend: dict[tuple[int, str], tuple[list[tuple[float, int]], set[int]]] = {}
        self._pend_by: dict[str, list[tuple[int, tuple[list[tuple[float, int]], set[int]]]]] = {}
        for pid in sorted(self.roster):
            self._index(pid)

    # -- reports ----------------------------------------------------------------------------

    @property
    def outstanding(self) -> int | None:
        """A participant released and not yet reported back (the lowest id), or None."""
        return min(self._running) if self._running else None

    def running(self) -> list[int]:
        """The participants released and not yet reported back."""
        return sorted(self._running)

    def on_report(
        self,
        host: str,
        pid: int,
        step: int,
        wake: float,
        wake_on,
        sent,
        done,
        prio,
        gone=False,
        subs=None,
        pubs=None,
        horizon=None,
    ):
        s = self.p.get(pid)
        if s is None or s.dead or step < s.step:
            return  # not rostered, dead (frozen), or stale
        answered = s.running is not None and (int(step) >= s.released or bool(done) or gone)
        at: Key = s.order if answered and s.order is not None else (0.0, _START, pid)
        s.host, s.priority, s.step = host, int(prio), int(step)
        s.wake, s.wake_on = float(wake), tuple(wake_on)
        if subs is not None:
            s.subs = frozenset(subs)
        if pubs is not None:
            s.pubs = frozenset(pubs)
        s.horizon = None if horizon is None else float(horizon)
        for stream, n in sent.items():
            old = s.sent.get(stream, 0)
            if n > old:
                s.sent[stream] = n
                self.totals[stream] = self.totals.get(stream, 0) + n - old
                self.changes.append((stream, pid, n))
                if len(self.changes) > 2 * CHANGES_KEPT:  # bounded: older asks get every count
                    del self.changes[:CHANGES_KEPT]
                    self.changes_base += CHANGES_KEPT
                ks, counts = s.history.setdefault(stream, ([], []))
                if ks and ks[-1] >= at:
                    at = ks[-1]  # a repeated report of sends already keyed: keep their key
                ks.append(at)
                counts.append(n)
                last_n = self._last_n.get(stream)
                if last_n is None:
                    last_n = self._last_n[stream] = np.zeros(len(self.col), np.int64)
                    self._last_t[stream] = np.full(len(self.col), -math.inf)
                i = self.col[pid]
                last_n[i] = n
                self._last_t[stream][i] = ks[-1][0]
                for r, pend in self._pend_by.get(stream, ()):
                    if r != pid:
                        self._owe(r, pid, stream, pend)
        if gone:  # it left (a scheduled crash): dead, its counts frozen at this report
            s.dead, s.alive = True, False
            s.death = at if answered else (self.t, s.priority, pid)
            s.running = None
            self._dead.append((s.death, pid))
            self._index(pid)
            return
        s.done = s.done or bool(done)
        if answered:
            s.running = None  # answered (or gave up: a failed gate reports it done)
        self._index(pid)

    def on_alive(self, pid: int, alive: bool) -> None:
        s = self.p.get(pid)
        if s is None:
            return
        if alive:
            s.alive = True
        elif not s.done and not s.dead:
            s.dead = True  # sent counts stay frozen at its last report
            s.death = (self.frontier(), s.priority, pid)
            s.running = None
            self._dead.append((s.death, pid))
            self._index(pid)

    def ready(self) -> bool:
        if not self.started:
            self.started = all((s.alive and s.step >= 0) or s.dead for s in self.p.values())
        return self.started

    def missing(self) -> list[int]:
        """Rostered participants that have not joined yet (no token, or no first report)."""
        return sorted(p for p, s in self.p.items() if not s.dead and not (s.alive and s.step >= 0))

    # -- decisions --------------------------------------------------------------------------

    def _lat(self, stream: str) -> float:
        return self.lookahead.get(stream, 0.0)

    def _first_undelivered(self, pid: int, s: _State, stream: str) -> Key | None:
        """The key of the release that sent the first frame on ``stream`` not yet given to
        ``pid`` (None: there is none)."""
        got = s.delivered.get(stream, {})
        pend = self._pend.get((pid, stream))
        if pend is None:  # first asked: from now on kept up to date by reports (_owe)
            heap: list[tuple[float, int]] = []
            pend = (heap, set())
            self._pend[(pid, stream)] = pend
            self._pend_by.setdefault(stream, []).append((pid, pend))
            for q in self.p:
                if q != pid:
                    self._owe(pid, q, stream, pend)
        heap, members = pend
        # The heap holds, per sender, the key of its first frame not given to pid when it was
        # filed; deliveries only move that later, so stale tops are refiled or dropped.
        while heap:
            k, q = heap[0]
            now = self._first_frame_after(self.p[q], stream, got.get(q, 0))
            if now is None:
                heapq.heappop(heap)
                members.discard(q)
            elif now != k:
                heapq.heapreplace(heap, (now, q))
            else:
                return k
        return None

    @staticmethod
    def _first_frame_after(qs: _State, stream: str, got: int) -> Key | None:
        """The key of the release that sent ``q``'s first frame on ``stream`` after its first
        ``got``."""
        if qs.sent.get(stream, 0) <= got:
            return None
        ks, counts = qs.history[stream]
        return ks[bisect.bisect_right(counts, got)]

    def _woken_key(self, pid: int, s: _State, stream: str) -> Key | None:
        """``pid``'s key if woken by its first undelivered frame on ``stream`` (None: none): at
        the time the frame becomes visible in its own ``(priority, pid)`` place, and after the
        release that sent it (the sender's key followed by its own, when that is below)."""
        sent = self._first_undelivered(pid, s, stream)
        if sent is None:
            return None
        own = (sent[0] + self._lat(stream), s.priority, pid)
        return own if own > sent else (*sent, *own)

    def _owe(self, pid: int, q: int, stream: str, pend: tuple[list, set[int]]) -> None:
        """File ``q`` in ``pid``'s heap for ``stream`` if it has frames ``pid`` was not given."""
        heap, members = pend
        if q in members:
            return  # its first undelivered frame is filed already (new sends come after it)
        got = self.p[pid].delivered.get(stream, {}).get(q, 0)
        t = self._first_frame_after(self.p[q], stream, got)
        if t is not None:
            heapq.heappush(heap, (t, q))
            members.add(q)

    @staticmethod
    def _wake_key(pid: int, s: _State) -> Key:
        """``pid``'s key when due at its wake time: its own ``(wake, priority, pid)``, or, due
        again at the place of its last release (a step of no duration), right after that
        release and what it woke."""
        own = (s.wake, s.priority, pid)
        last = s.order
        if last is None or own > last:
            return own
        if len(last) > 3 and last[-3] == math.inf and last[-1] == pid:
            # its n-th step of no duration in a row after a release: (..., inf, n, pid); a
            # count, not one more (inf, priority, pid) a step, so a participant that sleeps 0
            # in a loop keeps a key of fixed length
            return (*last[:-2], last[-2] + 1, pid)
        return (*last, math.inf, 1, pid)

    def _due(self, pid: int, s: _State) -> Key:
        best: Key = self._wake_key(pid, s)
        for stream in s.wake_on:
            k = self._woken_key(pid, s, stream)
            if k is not None and k < best:
                best = k
        return best

    @staticmethod
    def _fixed(qs: _State) -> bool:
        """Whether ``q``'s next-send bound (:meth:`_next_send`) is the same whoever asks:
        running, or woken by no stream."""
        return qs.running is not None or not qs.wake_on

    def _index(self, pid: int) -> None:
        """File ``pid`` anew in the indexes after a change of its state."""
        old = self._entry.pop(pid, None)
        if old is not None:
            cand, item, pubs, fixed, woken_pub, subs = old
            if cand is not None:
                _remove(self._static, cand)
            self._woken.discard(pid)
            self._unfixed.discard(pid)
            _remove(self._live, item)
            for lst in self._lists(self._pub, self._pub_any, pubs):
                _remove(lst, item)
            if fixed:
                for lst in self._lists(self._fix, self._fix_any, pubs):
                    _remove(lst, item)
            if woken_pub:
                for st in self._sets(pubs):
                    st.discard(pid)
            self._subs_live[subs] -= 1
        s = self.p[pid]
        if s.running is not None:
            self._running.add(pid)
        else:
            self._running.discard(pid)
        if s.dead or s.done:
            return
        cand: Key | None = None
        if s.running is None:
            if s.wake_on:
                self._woken.add(pid)
            else:
                cand = self._wake_key(pid, s)
                bisect.insort(self._static, cand)
        item = (self._plain_next(pid, s), pid)
        bisect.insort(self._live, item)
        for lst in self._lists(self._pub, self._pub_any, s.pubs):
            bisect.insort(lst, item)
        fixed = self._fixed(s)
        if fixed:
            for lst in self._lists(self._fix, self._fix_any, s.pubs):
                bisect.insort(lst, item)
        else:
            self._unfixed.add(pid)
        woken_pub = bool(s.wake_on) and s.horizon is None
        if woken_pub:
            for st in self._sets(s.pubs):
                st.add(pid)
        self._subs_live[s.subs] = self._subs_live.get(s.subs, 0) + 1
        self._entry[pid] = (cand, item, s.pubs, fixed, woken_pub, s.subs)

    @staticmethod
    def _lists(per: dict[str, list], anywhere: list, pubs: frozenset[str] | None) -> list[list]:
        if pubs is None:
            return [anywhere]
        return [per.setdefault(stream, []) for stream in pubs]

    def _sets(self, pubs: frozenset[str] | None) -> list[set[int]]:
        if pubs is None:
            return [self._wpub_any]
        return [self._wpub.setdefault(stream, set()) for stream in pubs]

    def _next_send(self, q: int, qs: _State, exclude: int) -> Key:
        """The earliest event at which ``q`` may still send (a lower bound), as seen by
        ``exclude`` (whose own future frames come after its own event)."""
        if qs.running is not None or not qs.wake_on:
            return self._plain_next(q, qs)
        best: Key = self._wake_key(q, qs)
        skip = (q, exclude)
        for stream in qs.wake_on:
            lat = self._lat(stream)
            first = self._woken_key(q, qs, stream)
            if first is not None:
                # woken by a frame: due as :meth:`_due` says, in its own (priority, pid) place
                # after its sender. A lower bound (once ``(time, -inf)``) blocked participants
                # due before it, while it waited for them: the clock stalled (a robot woken by
                # the radio and a peer due at the same time; 150 of the 600 random schedules
                # of tests/transport/test_schedule.py).
                best = min(best, first)
            # Whoever may send on the stream bounds it: the earliest of them, or, if one of
            # them may itself be woken early (no horizon), the earliest of anyone
            # (conservative; the simulator reports a horizon).
            woken = _any_but(self._wpub.get(stream, ()), skip) or _any_but(self._wpub_any, skip)
            if woken:
                k = _first_but(self._live, skip)
            else:
                ks = (_first_but(self._pub.get(stream, []), skip), _first_but(self._pub_any, skip))
                k = min((x for x in ks if x is not None), default=None)
            if k is not None:
                best = min(best, (k[0] + lat, qs.priority, q) if lat else k)
        if qs.horizon is not None:  # it sends nothing before then
            best = max(best, (qs.horizon, qs.priority, q))
        return best

    def _plain_next(self, r: int, rs: _State) -> Key:
        if rs.running is not None:
            return rs.order  # type: ignore[return-value]
        if rs.horizon is None:
            return self._wake_key(r, rs)
        horizon = (rs.horizon, rs.priority, r)
        # a participant woken by a stream may run before its wake; one woken by no stream not
        return horizon if rs.wake_on else max(horizon, self._wake_key(r, rs))

    def _safe(self, pid: int, s: _State, key: Key, fixed: _Fixed | None = None) -> bool:
        """Whether no other participant can still send ``pid`` a frame it is owed at ``key``.

        The fixed participants (:meth:`_fixed`) are checked through the indexes (only the
        earliest of them on each stream matters: ``fixed``, :meth:`_fixed_firsts` of
        ``s.subs``, computed here if None); the others one by one."""
        if _blocked(fixed if fixed is not None else self._fixed_firsts(s.subs), pid, key):
            return False
        for q in self._unfixed:
            if q == pid:
                continue
            qs = self.p[q]
            shared = self._shared(s, qs)
            if not shared:
                continue
            nxt = self._next_send(q, qs, pid)
            if any(self._owes(stream, nxt, key) for stream in shared):
                return False
        return True

    @staticmethod
    def _shared(s: _State, qs: _State) -> set[str] | frozenset[str]:
        """The streams on which ``qs`` may send ``s`` frames; unknown reads or sends depend on
        everything (``"*"``, as a stream of latency 0 would)."""
        if s.subs is None and qs.pubs is None:
            return {"*"}
        if s.subs is None:
            return qs.pubs  # type: ignore[return-value]
        if qs.pubs is None:
            return s.subs
        return s.subs & qs.pubs

    def _owes(self, stream: str, nxt: Key, key: Key) -> bool:
        """Whether a sender whose next send is at ``nxt`` may still owe, on ``stream``, a
        frame to a participant released at ``key``."""
        return _owes_at(self._lat(stream), nxt, key)

    def _give(self, pid: int, s: _State, key: Key) -> dict[str, dict[int, int]]:
        """What ``pid`` is owed at ``key`` beyond what its earlier releases gave it, recorded as
        given (``s.delivered`` and ``s.got``): per stream, the senders whose owed frame count
        grew since then, with that count. Senders with nothing new are left out: a release
        lists what changed, not every sender (case 4 at 100 robots: half the entries; the
        simulator's releases ~1 % of them).

        Per stream, every sender is compared at once on arrays (its sent count, the time of
        the release that sent its last frame, what ``pid`` was given): a sender whose last
        frame is old enough is owed all of it; only one that sent around this release's time
        is looked up in its history (with a loop over every sender, the cut was the
        coordinator's largest cost: ``large`` at 300 robots, docs/performance.md Round 8).
        """
        cut: dict[str, dict[int, int]] = {}
        subs = s.subs
        me = self.col[pid]
        for stream, last_n in self._last_n.items():
            got = s.got.get(stream)
            if got is None:
                got = s.got[stream] = np.zeros(len(self.col), np.int64)
            if subs is not None and stream not in subs:  # only its own frames
                n = int(last_n[me])
                if n > got[me]:
                    cut[stream] = {pid: n}
                    got[me] = n
                    s.delivered.setdefault(stream, {})[pid] = n
                continue
            fresh = np.flatnonzero(last_n > got)
            if not fresh.size:
                continue  # nothing it was not given already
            lat = self._lat(stream)
            # without latency, every frame of a release before this one (keys are the order;
            # with lookahead a participant after it may have run already); with latency L,
            # every frame sent at a time <= t - L
            below = key if lat == 0 else (key[0] - lat, math.inf, math.inf)
            last_t = self._last_t[stream][fresh]
            recent = np.flatnonzero(last_t >= key[0] if lat == 0 else last_t > below[0])
            n = last_n[fresh]
            if recent.size:  # sent around this release's time: counted from the history
                n = n.copy()
                for j, q in zip(recent.tolist(), self._ids[fresh[recent]].tolist(), strict=True):
                    if q == pid:
                        continue  # its own: all of them
                    ks, counts = self.p[q].history[stream]
                    i = bisect.bisect_left(ks, below)
                    n[j] = counts[i - 1] if i else 0
                keep = n > got[fresh]
                fresh, n = fresh[keep], n[keep]
                if not fresh.size:
                    continue
            got[fresh] = n
            per = cut[stream] = dict(zip(self._ids[fresh].tolist(), n.tolist(), strict=True))
            s.delivered.setdefault(stream, {}).update(per)
        return cut

    def frontier(self) -> float:
        """The earliest time any live participant is at (running) or due at (blocked)."""
        times = [
            s.running if s.running is not None else s.wake
            for s in self.p.values()
            if not s.dead and not s.done
        ]
        return min(times, default=self.t)

    def next(self) -> Release | str | None:
        """The next release, or an end reason (``"finished"``, ``"idle"``), or None (wait).

        Call it again after each release: with lookahead more than one may be safe at once.
        """
        if not self.ready() or (not self.parallel and self._running):
            return None  # without lookahead: one participant at a time, as a reference heap
        woken = sorted(self._due(p, self.p[p]) for p in self._woken)
        first = min(self._static[:1] + woken[:1], default=None)
        if first is None:
            return None if self._running else "finished"
        if first[0] == math.inf:
            return None if self._running else "idle"
        if not self.parallel:  # one at a time: only the earliest
            s = self.p[first[-1]]
            return self._release(first[-1], s, first) if self._safe(first[-1], s, first) else None
        # Candidates in key order, up to the first key that a fixed participant blocks for
        # every candidate of every kind (past it they are all unsafe): same releases as
        # checking each one, in O(candidates before that key).
        # What blocks a candidate among the fixed participants depends only on what it reads:
        # found once per call (the indexes change only when a release is made).
        fixed = {subs: self._fixed_firsts(subs) for subs, n in self._subs_live.items() if n}
        bounds = {subs: _bound(f) for subs, f in fixed.items()}
        stop = max(bounds.values())
        for key in heapq.merge(self._static, woken):
            if key >= stop or key[0] == math.inf:
                break
            pid = key[-1]
            s = self.p[pid]
            if key >= bounds[s.subs]:
                continue
            if self._safe(pid, s, key, fixed[s.subs]):
                return self._release(pid, s, key)
        return None

    def _fixed_firsts(self, subs: frozenset[str] | None) -> _Fixed:
        """For a participant reading ``subs``: per stream it may be sent frames on, the
        stream's latency and its two earliest fixed participants (``(key, pid)`` or None), as
        :func:`_blocked` and :func:`_bound` take them."""
        if subs is None:
            checks = [(stream, lst) for stream, lst in self._fix.items()]
            checks.append(("*", self._fix_any))
        else:
            checks = [(stream, self._fix.get(stream, [])) for stream in subs]
            checks += [(stream, self._fix_any) for stream in subs]
        return tuple(
            (self._lat(stream), lst[0], lst[1] if len(lst) > 1 else None)
            for stream, lst in checks
            if lst
        )

    # -- grants: a host releasing its own participants ---------------------------------------

    @property
    def batchable(self) -> bool:
        """Whether hosts may run batches of their own releases (:meth:`grant`): one at a time
        and without latency, where a release's cut is every frame sent before it."""
        return not self.parallel and not self.lookahead

    def grant(self, rel: Release) -> tuple[Key, tuple[str, ...]] | None:
        """What lets ``rel``'s host go on releasing its own participants after ``rel`` exactly
        as :meth:`next` would, without asking: ``(bound, wakes)``, or None (no batch now).

        One at a time, while no participant of another host runs, the next release is the
        least due key, and the keys of other hosts' participants change only through a frame
        on a stream that wakes one of them. So the host may release its own participant with
        the least key ``k`` (its cut: every frame sent before it) while ``k < bound`` - the
        least key at which a participant of another host is due or may send - until one of its
        participants sends on a stream of ``wakes`` (those that wake a participant), is woken
        by a stream itself, reports a horizon, or leaves. None where that does not hold:
        lookahead (several run at once), a participant of the host woken by a stream, one woken
        by a stream and owed a frame (its due then moves with time), or a death that is not in
        every later release's ``dead``.
        """
        host = rel.host
        if not self.batchable or host is None:
            return None
        key = (rel.t, self.p[rel.pid].priority, rel.pid)
        if any(death >= key for death, _ in self._dead):
            return None
        bound: Key = (math.inf, math.inf, math.inf)  # type: ignore[assignment]
        wakes: set[str] = set()
        for q in self._woken:
            qs = self.p[q]
            if qs.host == host or any(
                self._first_undelivered(q, qs, stream) is not None for stream in qs.wake_on
            ):
                return None
            wakes.update(qs.wake_on)
            bound = min(bound, self._wake_key(q, qs))
        for k in self._static:  # due (the least of another host)
            if self.p[k[-1]].host != host:
                bound = min(bound, k)
                break
        for k, q in self._live:  # may send (a horizon may come before the wake)
            if self.p[q].host != host:
                bound = min(bound, k)
                break
        return bound, tuple(sorted(wakes))

    def changes_since(self, start: int, host: str) -> tuple[dict[str, dict[int, int]], int]:
        """The sent counts of the participants of hosts other than ``host`` that rose since
        change ``start`` of :attr:`changes` (all of them if the log no longer reaches back that
        far), and the index to ask from next time."""
        end = self.changes_base + len(self.changes)
        out: dict[str, dict[int, int]] = {}
        if start < self.changes_base:
            for q, qs in self.p.items():
                if qs.host != host:
                    for stream, n in qs.sent.items():
                        out.setdefault(stream, {})[q] = n
            return out, end
        for stream, q, n in self.changes[start - self.changes_base :]:
            if self.p[q].host != host:
                out.setdefault(stream, {})[q] = n
        return out, end

    def replay(self, pid: int, t: float, step: int) -> Release | None:
        """Apply a release a host made within a grant: the release :meth:`next` gives now,
        which must be ``pid``'s step ``step`` at ``t`` (None, and nothing changed, if it is
        not: the host did not follow the rules)."""
        if not self.batchable or self._running:
            return None
        s = self.p.get(pid)
        if s is None or s.dead or s.done or s.running is not None or step != s.step + 1:
            return None
        woken = [self._due(q, self.p[q]) for q in self._woken]
        first = min(self._static[:1] + woken, default=None)
        if first is None or first[-1] != pid or first[0] != t or not self._safe(pid, s, first):
            return None
        return self._release(pid, s, first)

    def _release(self, pid: int, s: _State, key: Key) -> Release:
        t = key[0]
        self.t = max(self.t, t)
        s.released = s.step + 1
        s.running = t
        s.order = key
        self._index(pid)
        cut = self._give(pid, s, key)
        self.events += 1
        running = len(self._running)
        self.max_running = max(self.max_running, running)
        self.sum_running += running
        if self.log is not None:
            self.log.append((t, pid))
        dead = tuple(
            sorted(
                q
                for death, q in self._dead
                if (death < key if self.death_lag == 0 else death[0] + self.death_lag <= t)
            )
        )
        return Release(pid, s.host, t, s.released, cut, dead)


def _remove(lst: list, item: object) -> None:
    """Remove ``item`` from the sorted list ``lst`` (it is there)."""
    del lst[bisect.bisect_left(lst, item)]


def _first_but(lst: list[tuple[Key, int]], skip: tuple[int, int]) -> Key | None:
    """The least key in the sorted ``lst`` whose participant is not in ``skip``."""
    for k, q in lst:
        if q not in skip:
            return k
    return None


def _any_but(ids: set[int] | tuple, skip: tuple[int, int]) -> bool:
    return len(ids) > 2 or any(q not in skip for q in ids)


_Fixed = tuple[tuple[float, tuple[Key, int], tuple[Key, int] | None], ...]
"""Per stream a participant may be sent frames on: the stream's latency and its two earliest
fixed participants' ``(next-send key, pid)`` (the second None if there is none)."""


def _blocked(fixed: _Fixed, pid: int, key: Key) -> bool:
    """Whether a fixed participant makes ``pid`` unsafe at ``key`` (exactly as checking each of
    them would find: on each stream it reads, the earliest other than itself decides)."""
    for lat, first, second in fixed:
        if first[1] != pid:
            nxt = first[0]
        elif second is not None:
            nxt = second[0]
        else:
            continue
        if _owes_at(lat, nxt, key):
            return True
    return False


def _owes_at(lat: float, nxt: Key, key: Key) -> bool:
    """Whether a sender whose next send is at ``nxt`` may still owe a frame on a stream of
    latency ``lat`` to a participant released at ``key``: without latency, any frame sent at
    an earlier key; with it, one sent at a time ``<= key's time - lat``."""
    return (nxt < key) if lat == 0 else (nxt[0] + lat <= key[0])


def _bound(fixed: _Fixed) -> Key:
    """The least key from which every candidate with these ``fixed`` participants is blocked
    by one of them, whichever candidate it is (the second earliest decides: the earliest may be
    the candidate itself)."""
    bound: Key = (math.inf, math.inf, math.inf)
    for lat, _first, second in fixed:
        if second is None:
            continue
        nxt = second[0]
        # blocked: key > nxt (no latency), key[0] >= nxt[0] + lat; (t, p, pid + 1) is above
        # every key that begins with nxt, so this never counts a key that is not blocked
        b = (nxt[0], nxt[1], nxt[2] + 1) if lat == 0 else (nxt[0] + lat, -math.inf, -math.inf)
        bound = min(bound, b)
    return bound
