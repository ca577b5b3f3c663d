"""The clock side of one process: :class:`ClockHost` - its participants, its frame store, and
its link to the coordinator (virtual mode) or to the start barrier and its peers (wall mode).

See :mod:`transport.clock` for the participants it hands out, ``docs/transport.md`` for the
protocol.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import logging
import math
import time
import uuid
from dataclasses import dataclass, field
from typing import Literal

import msgpack

from transport import keys
from transport.bus import Bus
from transport.clock import Participant, WallClock
from transport.errors import BusError, GateTimeout, MissionOver
from transport.framing import Envelope
from transport.presence import DEFAULT_GRACE_S, Presence, participant_of
from transport.store import StreamStore

__all__ = ["REFETCH_AFTER_S", "REFETCH_EVERY_S", "ClockHost"]

log = logging.getLogger(__name__)

REFETCH_AFTER_S = 0.3
"""A frame a release promised that is still missing this long after it was due is refetched."""
REFETCH_EVERY_S = 1.0
END_REPEAT_S = 0.5
"""How often a wall-clock end announcement is repeated until the announcing host closes."""
SAMPLE_QUEUE = 65_536
"""Samples of one counted stream waiting for the event loop, at most."""


# -- the host -------------------------------------------------------------------------------


@dataclass(slots=True)
class _Gate:
    """A release waiting until the store holds every frame its cut promises."""

    p: Participant
    step: int
    t: float
    cut: dict
    timer: asyncio.TimerHandle
    t0: float


@dataclass(slots=True)
class _Batch:
    """A grant being used: this host releases its own participants until a rule stops it."""

    g: int
    bound: tuple  # (time, priority, pid): release only below it
    wakes: frozenset[str]  # a send on one of these streams ends the batch
    dead: tuple[int, ...]
    current: int  # the participant running now
    step: int  # its released step
    before: dict[str, int]  # its sent counts when released
    entries: list[list] = field(default_factory=list)  # [pid, t, step] per release
    rows: list[list] = field(default_factory=list)  # the report row of each


class ClockHost:
    """The clock side of one process: its participants, its stream store, its protocol link.

    One subscriber per stream family (``keys.stream_all``) per process feeds a store that
    dispatches to the local participants; a process's own messages go straight into the store.

    Args:
        bus: this process's bus.
        run: the run id (keys live under ``swarm/<run>/``).
        mode: ``"virtual"`` (a VirtualCoordinator decides) or ``"wall"`` (WallClock).
        speed, epoch: the WallClock's, in wall mode.
        gate_timeout_s: how long a release may wait for announced messages before GateTimeout.
        identity: who hosts these participants (a role name of ``swarm certs``, e.g.
            ``agents-0``; default ``anon``): the first chunk of the host's clock keys.
        roster: the mission's participant ids; frames from others are refused (None: any).
        grace_s: how long the coordinator's token (virtual) or a peer's (wall) may be gone
            before it counts as lost (``transport.presence``): a hub restart is an outage.
        barrier: wall mode only: take the mission's epoch from the start barrier
            (``transport.barrier``) at the first ``sleep_until`` instead of from ``epoch``.

    A release whose announced frames are missing for more than ``REFETCH_AFTER_S`` asks their
    senders again (``transport.store``): frames lost in an outage are fetched, not waited for.

    Create it inside the running event loop. Several hosts may share one bus (e.g. the
    simulator's and the robots' in one process); they hand each other messages directly.
    """

    def __init__(
        self,
        bus: Bus,
        run: str,
        mode: Literal["virtual", "wall"] = "virtual",
        *,
        speed: float = 1.0,
        epoch: float | None = None,
        gate_timeout_s: float = 60.0,
        identity: str = "anon",
        roster: frozenset[int] | set[int] | None = None,
        grace_s: float = DEFAULT_GRACE_S,
        barrier: bool = False,
    ) -> None:
        if mode not in ("virtual", "wall"):
            raise ValueError(f"'mode' must be 'virtual' or 'wall' (got {mode!r})")
        self.bus = bus
        self.run = keys.validate_run_id(run)
        self.mode = mode
        self.speed = speed
        self.wall = WallClock(speed, epoch) if mode == "wall" and not barrier else None
        self.offset_s: float | None = None  # to the coordinator's clock, once measured
        self._joining: asyncio.Task | None = None
        self.gate_timeout_s = gate_timeout_s
        # "<identity>/<uuid>": the identity (a role such as "sim" or "agents-0") comes first so
        # that the hub's access control can bind a host's report and control keys to it.
        self.identity = keys.validate_chunk(identity, "identity")
        self.id = f"{self.identity}/{uuid.uuid4().hex[:16]}"
        self.participants: dict[int, Participant] = {}
        self.store = StreamStore(bus, self.run, frozenset(roster) if roster is not None else None)
        self.stats = self.store.stats
        self.stats["releases"] = 0
        self.ended: asyncio.Future = asyncio.get_running_loop().create_future()
        self.end_reason = ""
        self.end_time: float | None = None
        self._subscribed: set[str] = set()
        # Releases waiting for their frames, by participant (several at once with lookahead).
        self._gates: dict[int, _Gate] = {}
        self._gates_since_forget = 0
        self._refetch: asyncio.Task | None = None
        self._announce: asyncio.Task | None = None
        # Grants (``transport.vclock``): the batch running, the last one answered (repeated
        # if its grant comes again), the participants the coordinator knows this host has,
        # the sent counts of others' senders as granted, own blocked participants by key
        # (``(wake, priority, pid, step)``, stale entries skipped), those with a horizon.
        self._batch: _Batch | None = None
        self._answered: tuple[int, dict] | None = None
        self._own: frozenset[int] | None = None
        self._counts: dict[str, dict[int, int]] = {}
        self._queue: list[tuple[float, int, int, int]] = []
        self._horizons: set[int] = set()
        # The bytes of each participant's last release from another process, so that a repeat
        # (the coordinator repeats a release until its step is answered: ~3 repeats a release
        # at 1000 robots, each carrying a cut of every sender) is recognised without unpacking.
        self._release_bytes: dict[int, bytes] = {}
        self._releases_by_bytes: dict[bytes, tuple[int, int]] = {}
        self.repeats_skipped = 0
        self._closed = False
        self._rep = bus.publisher(keys.clock(run, "rep", self.id), reliable=True, block=True)
        bus.local.setdefault(("vclock-hosts", self.run), {})[self.id] = self
        bus.subscribe_callback(keys.clock(run, "end"), self._on_end)
        if mode == "virtual":
            bus.subscribe_callback(keys.clock(run, "ctl", self.id), self._on_ctl)
            bus.subscribe_callback(keys.clock(run, "ctl", "all"), self._on_ctl)
            self._presence = Presence(
                bus,
                keys.clock(run, "coord"),
                grace_s=grace_s,
                on_gone=lambda _k: self._end(None, "coordinator lost"),
            )
        else:
            self._presence = Presence(
                bus, keys.alive_all(run), grace_s=grace_s, on_gone=self._on_peer_gone
            )

    def participant(
        self,
        pid: int,
        priority: int = 0,
        streams: tuple[str, ...] | list[str] = (),
        publishes: tuple[str, ...] | list[str] | None = None,
    ) -> Participant:
        """A new participant ``pid`` (>= -1; -1 is the simulator) subscribing to ``streams``.

        ``priority`` orders participants due at the same time (lower first, then pid).
        ``publishes`` names the streams it sends on (None: any); with stream latencies the
        coordinator uses it to run at once participants that cannot owe each other a frame.
        """
        if isinstance(pid, bool) or not isinstance(pid, int) or pid < keys.SIM_ID:
            raise ValueError(f"'pid' must be an int >= {keys.SIM_ID} (got {pid!r})")
        if isinstance(priority, bool) or not isinstance(priority, int):
            raise ValueError(f"'priority' must be an int (got {priority!r})")
        if pid in self.participants:
            raise ValueError(f"participant {pid} already exists in this host")
        streams = tuple(streams)
        for s in streams:
            self._subscribe(s)
        pubs = None if publishes is None else tuple(publishes)
        p = Participant(self, pid, priority, streams, pubs)
        self.participants[pid] = p
        return p

    async def join_start(self) -> None:
        """Wall mode with a barrier: wait for the mission's epoch (once per host).

        Raises:
            ClockError: refused by the barrier (too late, clock too far off) or no start.
        """
        if self._joining is None:
            self._joining = asyncio.ensure_future(self._join())
        await asyncio.shield(self._joining)

    async def _join(self) -> None:
        from transport.barrier import join_start

        epoch, speed = await join_start(self.bus, self.run, self.id, list(self.participants))
        self.wall = WallClock(speed, epoch)

    # -- stream store -----------------------------------------------------------------------

    def _subscribe(self, stream: str) -> None:
        if stream in self._subscribed:
            return
        self._subscribed.add(stream)
        prefix_len = len(keys.stream_all(self.run, stream)) - 1

        def on_sample(key: str, data: bytes) -> None:
            env = self.store.on_sample(stream, prefix_len, key, data)
            if env is not None:
                self._deliver(stream, env)

        # Bounded hand-off from Zenoh's thread: a flood beyond it drops the oldest samples,
        # which the gate fetches again if they were genuine (see StreamStore.fetch).
        self.bus.subscribe_callback(
            keys.stream_all(self.run, stream), on_sample, remote_only=True, maxlen=SAMPLE_QUEUE
        )

    def _ingest(self, stream: str, env: Envelope) -> None:
        """A frame sent by a participant of this process (handed over directly)."""
        if stream in self._subscribed and self.store.ingest(stream, env):
            self._deliver(stream, env)

    def _deliver(self, stream: str, env: Envelope) -> None:
        if self.mode == "wall":
            for p in self.participants.values():
                if stream in p.streams and p.pid != env.sender and p.state != "done":
                    p.inbox[stream].append(env)
                    p._arrivals[stream] += 1
                    p._arrived.set()
            # Wall mode hands frames over as they come: the store keeps only the window.
            self.store.drop_below(stream, env.sender, self.store.have(stream, env.sender))
        elif self._gates:
            self._try_gates()

    # -- protocol ---------------------------------------------------------------------------

    def _report(self, p: Participant) -> None:
        self._publish_report([p])

    def _publish_report(self, ps: list[Participant], *, gone: bool = False) -> None:
        if self._closed or not ps:
            return
        batch = self._batch
        if batch is not None and not (len(ps) == 1 and ps[0].pid == batch.current):
            return  # mid-batch only the participant running reports (no repeats, no sync)
        rows = [
            [
                p.pid, p.step, p.wake, list(p.wake_on), dict(p.sent), p.state == "done",
                p.priority, gone, list(p.streams),
                None if p.publishes is None else list(p.publishes), p.horizon,
            ]
            for p in ps
        ]  # fmt: skip
        for p in ps:
            self._file(p)
        if batch is not None:
            p = ps[0]
            if p.step >= batch.step or p.state == "done" or gone:
                batch.rows.append(rows[0])
                self._batch_next(batch, p, gone)
            return
        coord = self.bus.local.get(("vclock-coord", self.run))
        if coord is not None:  # same process: skip Zenoh, keep the message order
            asyncio.get_running_loop().call_soon(coord._on_rows, self.id, rows)
        else:
            self._rep.put(msgpack.packb({"h": self.id, "r": rows}))

    # -- grants -----------------------------------------------------------------------------

    def _file(self, p: Participant) -> None:
        """Note ``p``'s report for grants: its key if blocked, whether it has a horizon."""
        if p.horizon is not None and p.state != "done":
            self._horizons.add(p.pid)
        else:
            self._horizons.discard(p.pid)
        if self._own is not None and p.state == "blocked" and not p.wake_on:
            heapq.heappush(self._queue, (p.wake, p.priority, p.pid, p.step))
            if len(self._queue) > 4 * len(self.participants) + 64:
                self._requeue()

    def _requeue(self) -> None:
        self._queue = [
            (p.wake, p.priority, p.pid, p.step)
            for p in self.participants.values()
            if p.state == "blocked" and not p.wake_on
        ]
        heapq.heapify(self._queue)

    def _on_grant(self, msg: dict) -> None:
        g = int(msg["g"])
        if self._answered is not None and g <= self._answered[0]:
            if g == self._answered[0]:  # our answer may have been lost: repeat it
                self._send_batch(self._answered[1])
            return
        if self._batch is not None:
            return  # a repeat of the grant being used
        p = self.participants.get(msg["pid"])
        step = msg["step"]
        if p is None or step <= p.step or p.state != "blocked":
            log.warning("clock host: grant for participant %s it cannot run", msg["pid"])
            return
        if "own" in msg:
            self._own = frozenset(int(q) for q in msg["own"])
            self._requeue()
        for stream, per in msg["tot"].items():
            counts = self._counts.setdefault(stream, {})
            for sender, n in per.items():
                if n > counts.get(sender, 0):
                    counts[sender] = n
        dead = tuple(msg.get("dead", ()))
        self._batch = _Batch(
            g, tuple(msg["bound"]), frozenset(msg["wakes"]), dead, p.pid, step, dict(p.sent)
        )
        self._batch.entries.append([p.pid, float(msg["t"]), step])
        self._open_gate(p, step, float(msg["t"]), msg["cut"], dead)

    def _batch_next(self, b: _Batch, p: Participant, gone: bool) -> None:
        """After a batch release answered: report it, and release the next own participant
        or end the batch. Each step is reported at once (``b: [g, [entry], index, last]``), so
        that the coordinator replays it while the next one runs."""
        stop = (
            gone
            or bool(self._horizons)
            or (p.state != "done" and bool(p.wake_on))
            or any(p.sent.get(s, 0) > b.before.get(s, 0) for s in b.wakes)
        )
        q = None if stop else self._next_own(b)
        last = q is None or (q.wake, q.priority, q.pid) >= b.bound or q.wake == math.inf
        index = len(b.rows) - 1
        self._send_batch({"h": self.id, "r": b.rows[-1:], "b": [b.g, b.entries[-1:], index, last]})
        if last or q is None:
            self._batch = None
            # kept whole, to be repeated should a part of it be lost (its grant comes again)
            self._answered = (b.g, {"h": self.id, "r": b.rows, "b": [b.g, b.entries, 0, True]})
            return
        own = self._own or frozenset()
        cut: dict[str, dict[int, int]] = {}
        for stream in q.streams:  # every frame sent so far
            per: dict[int, int] = {}
            for sender, n in self._counts.get(stream, {}).items():
                if n > q.delivered.get((stream, sender), 0):
                    per[sender] = n
            for o in own:
                local = self.participants.get(o)
                n = 0 if local is None else local.sent.get(stream, 0)
                if o != q.pid and n > q.delivered.get((stream, o), 0):
                    per[o] = n
            if per:
                cut[stream] = per
        step = q.step + 1
        b.current, b.step, b.before = q.pid, step, dict(q.sent)
        b.entries.append([q.pid, q.wake, step])
        self._open_gate(q, step, q.wake, cut, b.dead)

    def _next_own(self, b: _Batch) -> Participant | None:
        """The own blocked participant with the least key (that the coordinator would run)."""
        own = self._own or frozenset()
        queue = self._queue
        while queue:
            wake, _prio, pid, step = queue[0]
            q = self.participants.get(pid)
            if (
                q is not None
                and q.state == "blocked"
                and q.step == step
                and q.wake == wake
                and not q.wake_on
                and pid in own
                and pid not in b.dead
                and pid not in self._gates
            ):
                return q
            heapq.heappop(queue)
        return None

    def _send_batch(self, msg: dict) -> None:
        coord = self.bus.local.get(("vclock-coord", self.run))
        if coord is not None:  # same process
            asyncio.get_running_loop().call_soon(coord._on_batch, self.id, msg["b"], msg["r"])
        else:
            self._rep.put(msgpack.packb(msg))

    def _on_ctl(self, key: str, data: bytes) -> None:
        known = self._releases_by_bytes.get(data)
        if known is not None and not self._closed:
            p = self.participants.get(known[0])
            if p is not None and self._repeated_release(p, known[1]):
                self.repeats_skipped += 1
                return  # the same bytes as a release handled already: handled as a repeat
        try:
            msg = msgpack.unpackb(data, strict_map_key=False)
        except Exception:
            log.error("clock host %s: malformed control message on %s", self.id, key)
            return
        self._on_ctl_msg(msg)
        if not isinstance(msg, dict) or "g" in msg:
            return  # grants are repeated whole and handled by their number
        pid, step = msg.get("pid"), msg.get("step")
        if type(pid) is int and type(step) is int and pid in self.participants:
            self._remember_release(pid, step, data)

    def _remember_release(self, pid: int, step: int, data: bytes) -> None:
        """Keep the bytes of ``pid``'s latest release (one per participant). What they are
        taken for is checked when a repeat comes (:meth:`_repeated_release`), so keeping
        them for a release that was refused changes nothing."""
        old = self._release_bytes.get(pid)
        if old == data:
            return
        if old is not None:
            self._releases_by_bytes.pop(old, None)
        self._release_bytes[pid] = data
        self._releases_by_bytes[data] = (pid, step)

    def _repeated_release(self, p: Participant, step: int) -> bool:
        """Handle a release of ``p``'s step ``step`` if it is one ``p`` has had (True): its
        gate is open or the step ran. If the step ran and ``p`` is blocked again or done, the
        coordinator may have lost the report that answered it, so the report is repeated."""
        if step <= p.step or p.pid in self._gates:
            if step <= p.step and p.state in ("blocked", "done"):
                self._report(p)  # our report may have been lost: repeat it
            return True
        return False

    def _on_ctl_msg(self, msg: dict) -> None:
        if self._closed:
            return
        if msg.get("sync"):
            self._publish_report(
                [p for p in self.participants.values() if p.state in ("blocked", "done")]
            )
            return
        if "g" in msg:
            self._on_grant(msg)
            return
        p = self.participants.get(msg["pid"])
        if p is None:
            return
        step = msg["step"]
        if self._repeated_release(p, step):
            return
        if p.state != "blocked":
            log.warning("clock host: release of participant %d while %s", p.pid, p.state)
            return
        self._open_gate(p, step, float(msg["t"]), msg["cut"], msg.get("dead", ()))

    def _open_gate(self, p: Participant, step: int, t: float, cut: dict, dead) -> None:
        """Release ``p`` as step ``step`` at ``t`` once the store holds what ``cut`` promises."""
        # The participants the coordinator has declared dead so far: a deterministic view of
        # deaths (a scheduled crash is noticed while the crashing participant is outstanding).
        p.lost = frozenset(int(q) for q in dead)
        timer = asyncio.get_running_loop().call_later(
            self.gate_timeout_s, self._gate_expired, p.pid
        )
        self._gates[p.pid] = _Gate(p, step, t, cut, timer, time.monotonic())
        self._try_gates()

    def _missing(self, p: Participant, cut: dict) -> list[tuple[str, int, int, int]]:
        """``(stream, sender, have, need)`` of every frame range the cut promises but that has
        not arrived."""
        missing = []
        for s in p.streams:
            owed = cut.get(s)
            if owed:
                missing.extend((s, q, have, n) for q, have, n in self.store.missing(s, owed, p.pid))
        return missing

    def _try_gates(self) -> None:
        for gate in sorted(self._gates.values(), key=lambda g: (g.t, g.p.priority, g.p.pid)):
            self._try_gate(gate)

    def _try_gate(self, gate: _Gate) -> None:
        p, step, t, cut = gate.p, gate.step, gate.t, gate.cut
        if self._missing(p, cut):
            if self._refetch is None or self._refetch.done():
                self._refetch = asyncio.ensure_future(self._refetch_missing())
            return
        gate.timer.cancel()
        del self._gates[p.pid]
        for s in p.streams:
            owed = cut.get(s)
            if owed:
                p.inbox[s].extend(self.store.hand_over(s, owed, p.delivered, p.pid))
        # Forgetting costs readers × senders; done once per round of this host's participants
        # (amortised O(senders) a gate) instead of at every gate (O(readers × senders) a gate:
        # 500 robots a host hearing 1000 senders spent most of their time here).
        self._gates_since_forget += 1
        if self._gates_since_forget >= len(self.participants):
            self._forget_delivered()
        p._now = max(p._now, t)
        p.step = step
        self.stats["releases"] += 1
        if p._resume is not None and not p._resume.done():
            p._resume.set_result(None)
            # Released: it runs from here, though its coroutine resumes later. Until then a
            # repeated release must not repeat its last report as if this step were answered
            # (the coordinator would take the old wake for the new step's report).
            p.state = "running"

    def _forget_delivered(self) -> None:
        """Drop the frames every local reader of their stream has been given."""
        self._gates_since_forget = 0
        readers: dict[str, list[Participant]] = {}
        for stream, sender in self.store.held_keys():
            local = readers.get(stream)
            if local is None:
                local = readers[stream] = [
                    q for q in self.participants.values()
                    if stream in q.streams and q.state != "done"
                ]  # fmt: skip
            got = [q.delivered.get((stream, sender), 0) for q in local if q.pid != sender]
            if got:
                self.store.drop_below(stream, sender, min(got))

    async def _refetch_missing(self) -> None:
        """While the gate waits, ask the senders again for what it waits for.

        On loopback a frame arrives within a millisecond; one still missing after
        ``REFETCH_AFTER_S`` was lost (a hub restart while it was in flight) and is fetched
        from its sender's replay queryable, again every ``REFETCH_EVERY_S`` until it comes.
        """
        await asyncio.sleep(REFETCH_AFTER_S)
        while self._gates and not self._closed:
            wanted = {
                (stream, sender): (have, need)
                for gate in list(self._gates.values())
                for stream, sender, have, need in self._missing(gate.p, gate.cut)
            }
            for (stream, sender), (have, need) in sorted(wanted.items()):
                if await self.store.fetch(stream, sender, have, need) and self._gates:
                    self._try_gates()
            if not self._gates:
                return
            await asyncio.sleep(REFETCH_EVERY_S)

    def _gate_expired(self, pid: int) -> None:
        gate = self._gates.pop(pid, None)
        if gate is None:
            return
        p, t, cut, t0 = gate.p, gate.t, gate.cut, gate.t0
        missing = self._missing(p, cut)
        desc = ", ".join(f"(stream {s!r}, sender {q}, seq {n})" for s, q, n, _ in missing)
        err = GateTimeout(
            f"clock gate of participant {p.pid} at t={t:g} timed out after "
            f"{time.monotonic() - t0:.1f} s waiting for {desc}"
        )
        log.error("%s", err)
        p.state = "done"  # it cannot continue; let the mission go on without it
        self._report(p)
        if p._resume is not None and not p._resume.done():
            p._resume.set_exception(err)

    def _on_peer_gone(self, key: str) -> None:
        pid = participant_of(key)
        if pid is None or self.ended.done():
            return
        for p in self.participants.values():
            if p.pid != pid:
                p.lost = p.lost | {pid}

    def _on_end(self, key: str, data: bytes) -> None:
        try:
            msg = msgpack.unpackb(data)
            t, reason = msg.get("t"), str(msg.get("reason", "end"))
        except Exception:
            t, reason = None, "end"
        self._end(t, reason)

    def _end(self, t: float | None, reason: str) -> None:
        if self.ended.done():
            return
        self.end_reason, self.end_time = reason, t
        self.ended.set_result(reason)
        self._batch = None
        for gate in self._gates.values():
            gate.timer.cancel()
        self._gates.clear()
        if self._refetch is not None:
            self._refetch.cancel()
        for p in self.participants.values():
            if p._resume is not None and not p._resume.done():
                p._resume.set_exception(MissionOver(f"the mission is over ({reason})"))
            p._arrived.set()

    def end_mission(self, reason: str = "stopped") -> None:
        """Announce the end to every host of the run (wall mode has no coordinator to do it).

        The announcement is a plain put, lost if the hub is down at that moment (a restart), so
        it is repeated every ``END_REPEAT_S`` until this host closes: a host cut off by the
        outage hears it once the hub is back (hosts take the first and ignore the rest)."""
        t = self.wall.now() if self.wall is not None else None
        data = msgpack.packb({"t": t, "reason": reason})
        self.bus.put(keys.clock(self.run, "end"), data)
        if self._announce is None and not self._closed:
            self._announce = asyncio.ensure_future(self._announce_end(data))
        self._end(t, reason)

    async def _announce_end(self, data: bytes) -> None:
        while not self._closed:
            await asyncio.sleep(END_REPEAT_S)
            if not self._closed:
                with contextlib.suppress(BusError):
                    self.bus.put(keys.clock(self.run, "end"), data)

    async def wait_end(self) -> str:
        """Wait for the end of the mission; returns its reason."""
        return await asyncio.shield(self.ended)

    async def close(self) -> None:
        """Withdraw this host's participants (their tokens go). Call after the mission end.

        Closing before the end makes the coordinator treat unfinished participants as dead.
        """
        if self._closed:
            return
        self._closed = True
        if self._announce is not None:
            self._announce.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._announce
        self.bus.local.get(("vclock-hosts", self.run), {}).pop(self.id, None)
        self._end(None, "host closed")
        self._presence.close()
        for p in self.participants.values():
            for pub in p._pubs.values():
                pub.close()
            if p._token is not None:
                p._token.close()
                p._token = None
