"""The virtual clock's decisions, without I/O: :class:`Schedule`.

Feed it the participants' reports and deaths, ask :meth:`Schedule.next` for the next release.
:class:`transport.vclock.VirtualCoordinator` wires it to the bus; the protocol is in
``docs/transport.md``. Pure: no asyncio, no Zenoh; tested against a reference heap.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

from transport import keys

__all__ = ["Key", "Release", "Schedule"]

Key = tuple[float, int, int]
"""``(time, priority, pid)``: the order of events (SimPy's ``(time, priority, counter)``)."""
_START = -(2**62)  # priority of what was sent before any release (at start)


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
    death: Key | None = None
    # Per stream and sender: how many of the sender's frames it has been given.
    delivered: dict[str, dict[int, int]] = field(default_factory=dict)
    # Per stream: (key of the step, count after it) of its own sends, in order.
    history: dict[str, tuple[list[Key], list[int]]] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Release:
    pid: int
    host: str
    t: float
    step: int
    cut: dict[str, dict[int, int]]
    dead: tuple[int, ...] = ()


class Schedule:
    """The coordinator's decisions, without I/O (feed it reports and deaths, ask ``next``).

    Semantics (the same however many participants run at once): a participant released at
    ``(t, priority, pid)`` receives, on a stream of latency 0, every frame sent before its
    release (participants due at the same time run in ``(priority, pid)`` order; one woken by a
    frame runs after its sender); on a stream of latency ``L > 0`` (``lookahead``), every frame
    sent at a time ``<= t - L``. With no latency this is the one-at-a-time schedule of a reference
    heap; with ``L > 0`` participants whose events lie within ``L`` of each other do not depend
    on each other, so :meth:`next` releases every participant that is *safe*: no other
    participant can still send it a frame it is owed (conservative lookahead).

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
        self.t = 0.0
        self.started = False
        self.totals: dict[str, int] = {}
        self.events = 0
        self.max_running = 0  # most participants released at once (with lookahead)
        self.sum_running = 0
        self.lookahead = {k: float(v) for k, v in (lookahead or {}).items() if v > 0}
        self.death_lag = self.lookahead.get(death_stream, 0.0)
        self.parallel = parallel and bool(self.lookahead)

    # -- reports ----------------------------------------------------------------------------

    @property
    def outstanding(self) -> int | None:
        """A participant released and not yet reported back (the lowest id), or None."""
        running = [p for p, s in self.p.items() if s.running is not None]
        return min(running) if running else None

    def running(self) -> list[int]:
        """The participants released and not yet reported back."""
        return sorted(p for p, s in self.p.items() if s.running is not None)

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
        at: Key = (s.running, s.priority, pid) if answered else (0.0, _START, pid)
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
                ks, counts = s.history.setdefault(stream, ([], []))
                if ks and ks[-1] >= at:
                    at = ks[-1]  # a repeated report of sends already keyed: keep their key
                ks.append(at)
                counts.append(n)
        if gone:  # it left (a scheduled crash): dead, its counts frozen at this report
            s.dead, s.alive = True, False
            s.death = at if answered else (self.t, s.priority, pid)
            s.running = None
            return
        s.done = s.done or bool(done)
        if answered:
            s.running = None  # answered (or gave up: a failed gate reports it done)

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

    def _first_undelivered(self, pid: int, s: _State, stream: str) -> float:
        """When the earliest frame on ``stream`` not yet given to ``pid`` becomes visible."""
        best = math.inf
        got = s.delivered.get(stream, {})
        for q, qs in self.p.items():
            if q == pid or qs.sent.get(stream, 0) <= got.get(q, 0):
                continue
            ks, counts = qs.history[stream]
            i = bisect.bisect_right(counts, got.get(q, 0))
            if i < len(ks):
                best = min(best, ks[i][0] + self._lat(stream))
        return best

    def _due(self, pid: int, s: _State) -> Key:
        t = s.wake
        for stream in s.wake_on:
            t = min(t, max(self._first_undelivered(pid, s, stream), self.t))
        return (t, s.priority, pid)

    def _next_send(self, q: int, qs: _State, exclude: int) -> Key:
        """The earliest event at which ``q`` may still send (a lower bound), as seen by
        ``exclude`` (whose own future frames come after its own event)."""
        if qs.running is not None:
            return (qs.running, qs.priority, q)
        if qs.horizon is not None:
            return (qs.horizon, qs.priority, q)
        best: Key = (qs.wake, qs.priority, q)
        for stream in qs.wake_on:  # woken by a frame: right after its sender's event
            lat = self._lat(stream)
            first = self._first_undelivered(q, qs, stream)
            if first < math.inf:
                best = min(best, (first, qs.priority, q) if lat else (first, -math.inf, q))
            for r, rs in self.p.items():
                if r in (q, exclude) or rs.dead or rs.done:
                    continue
                if rs.pubs is None or stream in rs.pubs:
                    # A sender that may itself be woken early bounds nothing: use the earliest
                    # event of anyone else (conservative; the simulator reports a horizon).
                    k = (
                        min(self._plain_next(u, us) for u, us in self.p.items()
                            if u not in (q, exclude) and not (us.dead or us.done))
                        if rs.wake_on and rs.horizon is None
                        else self._plain_next(r, rs)
                    )  # fmt: skip
                    best = min(best, (k[0] + lat, qs.priority, q) if lat else k)
        return best

    def _plain_next(self, r: int, rs: _State) -> Key:
        if rs.running is not None:
            return (rs.running, rs.priority, r)
        if rs.horizon is not None:
            return (rs.horizon, rs.priority, r)
        return (rs.wake, rs.priority, r)

    def _safe(self, pid: int, s: _State, key: Key) -> bool:
        for q, qs in self.p.items():
            if q == pid or qs.dead or qs.done:
                continue
            # Unknown reads or sends depend on everything (as a stream of latency 0 would).
            if s.subs is None and qs.pubs is None:
                shared: set[str] = {"*"}
            elif s.subs is None:
                shared = set(qs.pubs)
            elif qs.pubs is None:
                shared = set(s.subs)
            else:
                shared = s.subs & qs.pubs
            if not shared:
                continue
            nxt = self._next_send(q, qs, pid)
            for stream in shared:
                lat = self._lat(stream)
                if (nxt < key) if lat == 0 else (nxt[0] + lat <= key[0]):
                    return False
        return True

    def _cut(self, pid: int, s: _State, key: Key) -> dict[str, dict[int, int]]:
        cut: dict[str, dict[int, int]] = {}
        for q, qs in self.p.items():
            for stream, (ks, counts) in qs.history.items():
                if s.subs is not None and stream not in s.subs and q != pid:
                    continue
                lat = self._lat(stream)
                if q == pid or lat == 0:
                    # Without latency: everything sent before this release, in the order the
                    # releases happened (a participant woken by a frame comes after its sender
                    # even at a smaller key). Safety guarantees nobody is still owing it one.
                    n = qs.sent.get(stream, 0)
                else:
                    i = bisect.bisect_right(ks, (key[0] - lat, math.inf, math.inf))
                    n = counts[i - 1] if i else 0
                if n:
                    cut.setdefault(stream, {})[q] = n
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
        if not self.ready() or (not self.parallel and self.running()):
            return None  # without lookahead: one participant at a time, as a reference heap
        cands = sorted(
            self._due(p, s)
            for p, s in self.p.items()
            if not (s.dead or s.done or s.running is not None)
        )
        if not cands and not self.running():
            return "finished"
        if not cands or cands[0][0] == math.inf:
            return None if self.running() else ("idle" if cands else "finished")
        # Participants whose next send does not depend on who asks rule a candidate out in
        # O(1); the exact check (O(participants)) only runs for the others. Same releases.
        blockers = self._fixed_blockers() if self.parallel and len(cands) > 1 else None
        for key in cands:
            if key[0] == math.inf:
                break
            pid = key[2]
            s = self.p[pid]
            if blockers is not None and self._blocked(pid, s, key, blockers):
                continue
            if self._safe(pid, s, key):
                return self._release(pid, s, key)
            if not self.parallel:
                break  # one at a time: only the earliest
        return None

    def _fixed_blockers(self) -> tuple[dict[str, list[tuple[Key, int]]], list[tuple[Key, int]]]:
        """Per stream, the two smallest next-send keys among live participants whose bound
        (:meth:`_next_send`) is the same whoever asks: running, with a reported horizon, or
        woken by no stream; and the same for those that send on any stream (``pubs`` None)."""
        per: dict[str, list[tuple[Key, int]]] = {}
        anywhere: list[tuple[Key, int]] = []

        def keep(two: list[tuple[Key, int]], item: tuple[Key, int]) -> None:
            two.append(item)
            two.sort()
            del two[2:]

        for q, qs in self.p.items():
            if qs.dead or qs.done:
                continue
            if qs.running is None and qs.horizon is None and qs.wake_on:
                continue
            item = (self._plain_next(q, qs), q)
            if qs.pubs is None:
                keep(anywhere, item)
            else:
                for stream in qs.pubs:
                    keep(per.setdefault(stream, []), item)
        return per, anywhere

    def _blocked(
        self,
        pid: int,
        s: _State,
        key: Key,
        blockers: tuple[dict[str, list[tuple[Key, int]]], list[tuple[Key, int]]],
    ) -> bool:
        """Whether a fixed blocker makes ``pid`` unsafe at ``key`` (exactly as :meth:`_safe`
        would find for it; False says nothing)."""
        per, anywhere = blockers
        if s.subs is None:
            checks = [(stream, two) for stream, two in per.items()]
            checks.append(("*", anywhere))
        else:
            checks = [(stream, per.get(stream, [])) for stream in s.subs]
            checks += [(stream, anywhere) for stream in s.subs]
        for stream, two in checks:
            lat = self._lat(stream)
            for nxt, q in two:
                if q == pid:
                    continue
                if (nxt < key) if lat == 0 else (nxt[0] + lat <= key[0]):
                    return True
                break  # the smallest other than pid decides
        return False

    def _release(self, pid: int, s: _State, key: Key) -> Release:
        t = key[0]
        self.t = max(self.t, t)
        s.released = s.step + 1
        s.running = t
        cut = self._cut(pid, s, key)
        for stream, per in cut.items():
            s.delivered.setdefault(stream, {}).update(per)
        self.events += 1
        running = sum(1 for x in self.p.values() if x.running is not None)
        self.max_running = max(self.max_running, running)
        self.sum_running += running
        if self.log is not None:
            self.log.append((t, pid))
        dead = tuple(
            sorted(
                q
                for q, qs in self.p.items()
                if qs.dead
                and qs.death is not None
                and (qs.death < key if self.death_lag == 0 else qs.death[0] + self.death_lag <= t)
            )
        )
        return Release(pid, s.host, t, s.released, cut, dead)
