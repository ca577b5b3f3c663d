"""The virtual-clock coordinator: decides who runs next and at which virtual time.

The pure core (:class:`Schedule`) keeps, per rostered participant, what its last report said
(blocked step, wake time, ``wake_on`` streams, sent counts, done) and picks the next release
(one at a time, or with stream latencies every participant no one can still owe a frame);
:class:`VirtualCoordinator` wires it to the bus.

Protocol (keys under ``swarm/<run>/clock/``; payloads msgpack):

- ``rep/<host>``  host -> coordinator: ``{h, r: [[pid, step, wake, wake_on, sent, done, prio]]}``
  sent whenever a participant blocks or finishes (and again on ``sync``). A host id is
  ``<identity>/<uuid>`` (two key chunks), the identity being the host's role.
- ``ctl/<host>``  coordinator -> host: release ``{pid, t, step, cut, dead}``, ``cut`` being
  ``{stream: {sender: n}}``: the participant is owed the sender's first ``n`` frames, listed
  for the senders with frames its earlier releases did not give it. A *grant* is a release
  with ``{g, bound, wakes, tot[, own]}`` added: after it the host goes on releasing its own
  participants in key order below ``bound`` (:meth:`Schedule.grant`), each owed every frame
  sent so far (``tot``: the sent counts of other hosts' senders that rose since its previous
  grant; ``own``, in the first grant: the participants the coordinator knows it hosts), and
  reports each as it blocks: ``{h, r: [row], b: [g, [[pid, t, step]], index, last]}`` (the
  whole batch from index 0 again if the grant is repeated after it ended). The coordinator
  replays them through the schedule while the host runs the next, refusing (and ending the
  mission on) any that :meth:`Schedule.next` would not have made, and releases nothing else
  until the last.
- ``ctl/all``     coordinator -> every host: ``{sync: 1}`` (repeat your reports).
- ``end``         coordinator -> every host: ``{t, reason}``.
- ``coord``       the coordinator's liveliness token (its loss ends the mission for hosts).
- ``alive/<pid>`` (outside ``clock/``) the participants' tokens.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import msgpack

from transport import keys
from transport.bus import Bus
from transport.presence import DEFAULT_GRACE_S, Presence, participant_of
from transport.schedule import Release, Schedule

__all__ = ["Release", "Schedule", "VirtualCoordinator"]  # Release, Schedule: transport.schedule

log = logging.getLogger(__name__)

RESEND_MAX = 8
"""The longest wait before repeating an unanswered release, in ``resend_s``: a lost release
costs at most this much more, a long step this many fewer repeats."""


@dataclass(slots=True)
class _Grant:
    """A grant outstanding: whom it released first, the message (repeated while no part of
    the answer comes), the next release of the batch to apply."""

    g: int
    pid: int
    step: int
    msg: dict
    t_last: float  # when sent or last answered in part
    next: int = 0


@dataclass(slots=True)
class _Sent:
    """A participant's outstanding release: repeated at ``due`` until it is answered, each
    repeat waiting twice as long as the one before (up to ``RESEND_MAX`` × ``resend_s``)."""

    rel: Release
    msg: dict
    due: float
    wait: float
    data: bytes | None = None  # the message packed, once it has gone to another process


class VirtualCoordinator:
    """Runs the virtual clock of one mission over the bus.

    Args:
        bus: the coordinator's bus (typically the hub's, next to the simulator).
        run: the run id.
        roster: the participant ids to wait for; others are ignored (no late joiners).
        resend_s: after this long without progress, repeat the last release / ask for reports
            (a release still unanswered is repeated after twice as long each time, up to
            ``RESEND_MAX`` × ``resend_s``: a step may run for seconds in a busy process).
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
        batch: which hosts get grants (batches of their own releases, one at a time without
            latency): ``"remote"`` (those in other processes, where a round trip costs most),
            ``"all"``, or ``"off"``. The releases are the same either way.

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
        batch: str = "remote",
    ) -> None:
        if batch not in ("remote", "all", "off"):
            raise ValueError(f"'batch' must be 'remote', 'all' or 'off' (got {batch!r})")
        self.batch = batch
        self.bus = bus
        self.owners = None if owners is None else {k: frozenset(v) for k, v in owners.items()}
        self.run_id = keys.validate_run_id(run)
        self.schedule = Schedule(set(roster), record, lookahead, parallel=parallel)
        self.resend_s = resend_s
        self.ended: asyncio.Future = asyncio.get_running_loop().create_future()
        self._ctl: dict[str, object] = {}
        self._last: dict[int, _Sent] = {}  # outstanding releases, by participant
        self.resent = 0  # releases repeated (lost, or a step still running)
        self._g = 0  # grants made
        self._grants: dict[str, _Grant] = {}  # outstanding, by host
        self._told: dict[str, int] = {}  # host -> index into schedule.changes it was told to
        self.batches = 0  # grants answered
        self.batched = 0  # releases hosts made within grants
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
            batch = msg.get("b")
        except Exception:
            self.malformed += 1
            log.warning("coordinator: malformed report on %s", key)
            return
        if named != host:
            self.malformed += 1
            log.warning("coordinator: report on %s names host %r", key, named[:80])
            return
        if batch is not None:
            self._on_batch(host, batch, rows)
        else:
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

    def _on_batch(self, host: str, batch: object, rows: list) -> None:
        """Part of a host's answer to a grant: releases ``index..`` of it in order, a report
        row for each, and whether they are the last."""
        if self.ended.done():
            return
        try:
            g, raw, first, last = batch  # type: ignore[misc]
            entries = [(int(e[0]), float(e[1]), int(e[2])) for e in raw]
            first, last = int(first), bool(last)
            if not entries or len(entries) != len(rows) or first < 0:
                raise ValueError("rows and releases differ in number")
        except Exception:
            self.malformed += 1
            log.warning("coordinator: malformed batch report from host %s", host)
            return
        grant = self._grants.get(host)
        if grant is None or grant.g != g or first > grant.next:
            return  # a repeat of what was applied, or after a lost part (the whole comes again)
        grant.t_last = time.perf_counter()
        sch = self.schedule
        allowed = None if self.owners is None else self.owners.get(host.split("/", 1)[0], ())
        for i in range(grant.next - first, len(entries)):
            pid, t, step = entries[i]
            row, index = rows[i], first + i
            if not isinstance(row, list) or not row or row[0] != pid:
                self._refuse_batch(host, f"row {index} is not participant {pid}'s")
                return
            if allowed is not None and pid not in allowed:
                self._refuse_batch(host, f"it may not report for participant {pid}")
                return
            if index == 0:
                if (pid, step) != (grant.pid, grant.step):
                    self._refuse_batch(host, "its first release is not the granted one")
                    return
            else:
                rel = sch.replay(pid, t, step)
                if rel is None or rel.host != host:
                    self._refuse_batch(host, f"participant {pid} at t={t:g} was not next")
                    return
                self.batched += 1
            was_dead = sch.p[pid].dead
            try:
                sch.on_report(host, *row)
            except Exception:
                self._refuse_batch(host, f"row {index} is malformed")
                return
            grant.next = index + 1
            if not was_dead and sch.p[pid].dead:
                self._died(pid)
        if last and self._grants.get(host) is grant:
            del self._grants[host]
            self.batches += 1
        self._advance()

    def _refuse_batch(self, host: str, why: str) -> None:
        # The host ran participants the schedule did not release: the mission is no longer
        # the sequential schedule's, so it ends here, loudly.
        self.malformed += 1
        log.error("coordinator: batch report from host %s refused: %s", host, why)
        self._finish("batch refused")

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
        # A host whose participant died mid-grant is likely gone: the clock goes on without
        # the rest of its batch (a later part is not applied).
        self._grants.pop(self.schedule.p[pid].host, None)  # type: ignore[arg-type]
        if self._on_death is not None:
            self._on_death(pid, self.schedule.t)

    def _on_outage(self, key: str) -> None:
        pid = participant_of(key)
        if not self.ended.done() and pid in self.schedule.p and not self.schedule.p[pid].done:
            log.info("coordinator: participant %s's token went; waiting %g s", pid, self.grace_s)

    def _advance(self) -> None:
        # Every release that is safe now (one at a time without lookahead); none while a host
        # releases its own participants within a grant.
        while not self.ended.done() and not self._grants:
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
        msg: dict = {"pid": rel.pid, "t": rel.t, "step": rel.step, "cut": rel.cut, "dead": rel.dead}
        local = self.bus.local.get(("vclock-hosts", self.run_id), {}).get(rel.host)
        if self.batch == "all" or (self.batch == "remote" and local is None):
            self._add_grant(rel, msg)
        sent = _Sent(rel, msg, time.perf_counter() + self.resend_s, self.resend_s)
        self._last[rel.pid] = sent
        self._put(rel.host, msg, sent)

    def _add_grant(self, rel: Release, msg: dict) -> None:
        sch = self.schedule
        grant = sch.grant(rel)
        if grant is None:
            return
        bound, wakes = grant
        host = rel.host
        self._g += 1
        start = self._told.get(host)
        tot, end = sch.changes_since(-1 if start is None else start, host)
        if start is None:  # its first grant: which participants it may release
            msg["own"] = sorted(q for q, s in sch.p.items() if s.host == host)
        self._told[host] = end
        msg.update(g=self._g, bound=list(bound), wakes=list(wakes), tot=tot)
        self._grants[host] = _Grant(self._g, rel.pid, rel.step, msg, time.perf_counter())

    def _put(self, host_id: str, msg: dict, sent: _Sent | None = None) -> None:
        host = self.bus.local.get(("vclock-hosts", self.run_id), {}).get(host_id)
        if host is not None:  # same process: skip Zenoh
            asyncio.get_running_loop().call_soon(host._on_ctl_msg, msg)
            return
        if sent is not None:  # packed once: a repeat sends the same bytes
            if sent.data is None:
                sent.data = msgpack.packb(msg)
            data = sent.data
        else:
            data = msgpack.packb(msg)
        pub = self._ctl.get(host_id)
        if pub is None:
            pub = self.bus.publisher(
                keys.clock(self.run_id, "ctl", host_id), reliable=True, block=True
            )
            self._ctl[host_id] = pub
            self._owned.append(pub)
        pub.put(data)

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
                if last is None or now < last.due or "g" in last.msg:
                    continue
                if last.rel.step == sch.p[pid].released:
                    # lost, a slow gate or a long step (the host ignores duplicates): repeated
                    # after twice as long each time (at 1000 robots a process runs hundreds of
                    # released steps in turn: repeating each every resend_s took 40 % of the
                    # samples of the coordinator's main thread, docs/performance.md Round 8)
                    last.wait = min(2.0 * last.wait, RESEND_MAX * self.resend_s)
                    last.due = now + last.wait
                    self.resent += 1
                    self._put(last.rel.host, last.msg, last)
            for host, grant in list(self._grants.items()):
                if now - grant.t_last > self.resend_s:
                    # lost, a slow step, or a lost part of the answer (then it comes whole)
                    grant.t_last = now
                    self._put(host, grant.msg)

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
            "batches": self.batches,
            "batched": self.batched,
            "resent": self.resent,
        }
        self.ended.set_result(stats)
