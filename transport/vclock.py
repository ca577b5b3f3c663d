"""The virtual-clock coordinator: decides who runs next and at which virtual time.

Exactly one participant runs at a time. The pure core (:class:`Schedule`) keeps, per rostered
participant, what its last report said (blocked step, wake time, ``wake_on`` streams, sent
counts, done) and picks the next release; :class:`VirtualCoordinator` wires it to the bus.

Protocol (keys under ``swarm/<run>/clock/``; payloads msgpack):

- ``rep/<host>``  host -> coordinator: ``{h, r: [[pid, step, wake, wake_on, sent, done, prio]]}``
  sent whenever a participant blocks or finishes (and again on ``sync``). A host id is
  ``<identity>/<uuid>`` (two key chunks), the identity being the host's role.
- ``ctl/<host>``  coordinator -> host: release ``{pid, t, step, cut}``, ``cut`` being the
  global sent counts ``{stream: {sender: n}}``.
- ``ctl/all``     coordinator -> every host: ``{sync: 1}`` (repeat your reports).
- ``end``         coordinator -> every host: ``{t, reason}``.
- ``coord``       the coordinator's liveliness token (its loss ends the mission for hosts).
- ``alive/<pid>`` (outside ``clock/``) the participants' tokens.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import msgpack

from transport import keys
from transport.bus import Bus
from transport.presence import DEFAULT_GRACE_S, Presence, participant_of

__all__ = ["Release", "Schedule", "VirtualCoordinator"]

log = logging.getLogger(__name__)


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
        for key in cands:
            if key[0] == math.inf:
                break
            pid = key[2]
            s = self.p[pid]
            if self._safe(pid, s, key):
                return self._release(pid, s, key)
            if not self.parallel:
                break  # one at a time: only the earliest
        return None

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


class VirtualCoordinator:
    """Runs the virtual clock of one mission over the bus.

    Args:
        bus: the coordinator's bus (typically the hub's, next to the simulator).
        run: the run id.
        roster: the participant ids to wait for; others are ignored (no late joiners).
        resend_s: after this long without progress, repeat the last release / ask for reports.
        record: keep the release trace ``[(t, pid), ...]`` in :attr:`log`.
        grace_s: how long a participant's token may be gone before it is dead
            (``transport.presence``): a hub restart makes tokens vanish and come back.
        on_death: called with ``(pid, virtual time)`` when a participant is declared dead
            (its token gone past the grace period, or its own "gone" report).
        lookahead: latency per stream (s): participants that cannot owe each other a frame
            within it run at once (see :class:`Schedule`); none: one at a time.
        parallel: with lookahead, run safe participants at once (False: one at a time).
        owners: which participants each host identity (the first chunk of its id) may report
            for; a row for another is refused and counted in :attr:`malformed` (None: any).

    Attributes:
        ended: a future resolved with the stats dict when the mission ends.
    """

    def __init__(
        self,
        bus: Bus,
        run: str,
        roster: set[int],
        *,
        resend_s: float = 0.5,
        record: bool = False,
        grace_s: float = DEFAULT_GRACE_S,
        on_death: Callable[[int, float], None] | None = None,
        lookahead: dict[str, float] | None = None,
        parallel: bool = True,
        owners: dict[str, set[int]] | None = None,
    ) -> None:
        self.bus = bus
        self.owners = None if owners is None else {k: frozenset(v) for k, v in owners.items()}
        self.run_id = keys.validate_run_id(run)
        self.schedule = Schedule(set(roster), record, lookahead, parallel=parallel)
        self.resend_s = resend_s
        self.ended: asyncio.Future = asyncio.get_running_loop().create_future()
        self._ctl: dict[str, object] = {}
        self._last: dict[int, tuple[Release, float]] = {}  # outstanding releases, when sent
        self._owned: list = []
        self._t0 = 0.0
        self._t_start: float | None = None
        self._running = False
        self._rep_prefix = keys.clock(self.run_id, "rep", "")
        self.grace_s = grace_s
        self._on_death = on_death
        self.malformed = 0  # control messages refused (bad encoding, a host naming another)

    async def run(self) -> dict:
        """Coordinate until the end; returns ``{events, t, reason, wall_s, ...}``."""
        if self._running:
            raise RuntimeError("VirtualCoordinator.run() called twice")
        self._running = True
        bus, run = self.bus, self.run_id
        self._t0 = time.perf_counter()
        self._all = bus.publisher(keys.clock(run, "ctl", "all"), reliable=True, block=True)
        self._end_pub = bus.publisher(keys.clock(run, "end"), reliable=True, block=True)
        self._owned += [
            self._all,
            self._end_pub,
            bus.subscribe_callback(keys.clock(run, "rep", "**"), self._on_report),
            Presence(
                bus,
                keys.alive_all(run),
                grace_s=self.grace_s,
                on_back=lambda k: self._on_alive(k, True),
                on_gone=lambda k: self._on_alive(k, False),
                on_outage=self._on_outage,
            ),
        ]
        self._token = bus.declare_token(keys.clock(run, "coord"))
        bus.local[("vclock-coord", run)] = self
        self._all.put(msgpack.packb({"sync": 1}))
        ticker = asyncio.ensure_future(self._tick())
        try:
            return await asyncio.shield(self.ended)
        finally:
            ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await ticker
            if bus.local.get(("vclock-coord", run)) is self:
                del bus.local[("vclock-coord", run)]
            for obj in self._owned:
                obj.close()
            self._owned.clear()

    @property
    def log(self) -> list[tuple[float, int]] | None:
        """The release trace (with ``record=True``)."""
        return self.schedule.log

    @property
    def now(self) -> float:
        """The mission's virtual time: that of the latest release."""
        return self.schedule.t

    async def wait_started(self, timeout_s: float) -> None:
        """Wait until every rostered participant has joined.

        Raises:
            TimeoutError: not all joined within ``timeout_s``; the message names who is missing.
        """
        deadline = time.monotonic() + timeout_s
        while not self.schedule.ready():
            if self.ended.done():
                return
            if time.monotonic() > deadline:
                who = ", ".join(keys.participant_name(p) for p in self.schedule.missing())
                raise TimeoutError(f"participant(s) {who} did not join within {timeout_s:g} s")
            await asyncio.sleep(0.05)

    def stop(self, reason: str = "stopped") -> None:
        """End the mission now."""
        self._finish(reason)

    async def close(self) -> None:
        """Withdraw the coordinator's token (after ``ended``)."""
        tok = getattr(self, "_token", None)
        if tok is not None:
            tok.close()
            self._token = None

    # -- events -----------------------------------------------------------------------------

    def _on_report(self, key: str, data: bytes) -> None:
        if self.ended.done():
            return
        # The host is who published on the key (the hub's access control binds keys to
        # identities); a payload naming another host is refused.
        host = key[len(self._rep_prefix) :]
        try:
            msg = msgpack.unpackb(data, strict_map_key=False)
            named, rows = str(msg["h"]), list(msg["r"])
        except Exception:
            self.malformed += 1
            log.warning("coordinator: malformed report on %s", key)
            return
        if named != host:
            self.malformed += 1
            log.warning("coordinator: report on %s names host %r", key, named[:80])
            return
        self._on_rows(host, rows)

    def _on_rows(self, host: str, rows: list) -> None:
        if self.ended.done():
            return
        allowed = None if self.owners is None else self.owners.get(host.split("/", 1)[0], ())
        for row in rows:
            pid = row[0] if isinstance(row, list) and row else None
            if allowed is not None and pid not in allowed:
                self.malformed += 1
                log.warning("coordinator: host %s may not report for participant %r", host, pid)
                continue
            was_dead = pid in self.schedule.p and self.schedule.p[pid].dead
            try:
                self.schedule.on_report(host, *row)
            except Exception:
                self.malformed += 1
                log.warning("coordinator: malformed report row %r from host %s", row, host)
                continue
            if not was_dead and pid in self.schedule.p and self.schedule.p[pid].dead:
                self._died(pid)
        self._advance()

    def _on_alive(self, key: str, alive: bool) -> None:
        if self.ended.done():
            return  # DELETEs after the end are normal exits
        pid = participant_of(key)
        if pid is None:
            return
        st = self.schedule.p.get(pid)
        if not alive and st is not None and not st.done and not st.dead:
            log.warning("coordinator: participant %d is gone (liveliness token lost)", pid)
            self.schedule.on_alive(pid, alive)
            self._died(pid)
        else:
            self.schedule.on_alive(pid, alive)
        self._advance()

    def _died(self, pid: int) -> None:
        if self._on_death is not None:
            self._on_death(pid, self.schedule.t)

    def _on_outage(self, key: str) -> None:
        pid = participant_of(key)
        if not self.ended.done() and pid in self.schedule.p and not self.schedule.p[pid].done:
            log.info("coordinator: participant %s's token went; waiting %g s", pid, self.grace_s)

    def _advance(self) -> None:
        # Every release that is safe now (one at a time without lookahead).
        while not self.ended.done():
            nxt = self.schedule.next()
            if nxt is None:
                return
            if isinstance(nxt, str):
                self._finish(nxt)
                return
            if self._t_start is None:
                self._t_start = time.perf_counter()
            self._send(nxt)

    def _send(self, rel: Release) -> None:
        self._last[rel.pid] = (rel, time.perf_counter())
        msg = {"pid": rel.pid, "t": rel.t, "step": rel.step, "cut": rel.cut, "dead": rel.dead}
        host = self.bus.local.get(("vclock-hosts", self.run_id), {}).get(rel.host)
        if host is not None:  # same process: skip Zenoh
            asyncio.get_running_loop().call_soon(host._on_ctl_msg, msg)
            return
        pub = self._ctl.get(rel.host)
        if pub is None:
            pub = self.bus.publisher(
                keys.clock(self.run_id, "ctl", rel.host), reliable=True, block=True
            )
            self._ctl[rel.host] = pub
            self._owned.append(pub)
        pub.put(msgpack.packb(msg))

    async def _tick(self) -> None:
        while not self.ended.done():
            await asyncio.sleep(self.resend_s / 2)
            sch = self.schedule
            if not sch.started:
                self._all.put(msgpack.packb({"sync": 1}))
                continue
            now = time.perf_counter()
            for pid in sch.running():
                last = self._last.get(pid)
                stale = last is not None and now - last[1] > self.resend_s
                if stale and last[0].step == sch.p[pid].released:
                    self._send(last[0])  # lost, or a slow gate (the host ignores duplicates)

    def _finish(self, reason: str) -> None:
        if self.ended.done():
            return
        sch = self.schedule
        end_pub = getattr(self, "_end_pub", None)
        if end_pub is not None:
            end_pub.put(msgpack.packb({"t": sch.t, "reason": reason}))
        now = time.perf_counter()
        run_s = now - (self._t_start or now)
        stats = {
            "reason": reason,
            "events": sch.events,
            "t": sch.t,
            "wall_s": now - self._t0,
            "run_wall_s": run_s,
            "events_per_s": sch.events / run_s if run_s > 0 else math.nan,
            "dead": sorted(p for p, s in sch.p.items() if s.dead),
            "max_concurrent": sch.max_running,
            "mean_concurrent": sch.sum_running / sch.events if sch.events else 0.0,
            "finished": sorted(p for p, s in sch.p.items() if s.done),
        }
        self.ended.set_result(stats)
