"""Clocks: every wait of an agent or of the simulator goes through one.

``Clock`` is the small interface (``now()``, ``await sleep_until(t)``). Two implementations:

- :class:`WallClock`: real time, optionally scaled, counted from a mission epoch (so its values
  never look like ``time.time()`` and cannot be mixed with raw wall time by accident).
- the virtual clock: :class:`ClockHost` (one per process) hands out :class:`Participant`
  objects that are clocks too; a :class:`~transport.vclock.VirtualCoordinator` advances time.
  In wall mode the same host and participants run on a :class:`WallClock` without coordinator.

Participants exchange *counted streams*: every message of ``publish(stream, payload)`` is framed
with ``(sender, seq, t_send)`` so the virtual clock can promise that a participant released at
time t has received exactly the messages sent before its release (see ``docs/transport.md``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
import uuid
from typing import Literal, Protocol, runtime_checkable

import msgpack

from transport import keys
from transport.bus import Bus
from transport.errors import ClockError, GateTimeout, MissionOver
from transport.framing import Envelope, frame, unframe

__all__ = [
    "Clock",
    "ClockHost",
    "Envelope",
    "MissionOver",
    "Participant",
    "WallClock",
    "frame",
    "unframe",
]

log = logging.getLogger(__name__)


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float:
        """Current mission time in seconds."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Wait until mission time ``t``. Raises ClockError if ``t < now()``."""
        ...


def _check_forward(t: float, now: float) -> float:
    t = float(t)
    if math.isnan(t):
        raise ClockError(f"sleep_until needs a time, got {t!r}")
    if t < now:
        raise ClockError(f"time can't go backwards (sleep_until({t!r}) at now={now!r})")
    return t


class WallClock:
    """Real time scaled by ``speed``, counted from ``epoch``.

    Args:
        speed: mission seconds per wall second (> 0).
        epoch: a ``time.time()`` value at which mission time is 0 (share it between processes
            of one mission); default: now.
    """

    def __init__(self, speed: float = 1.0, epoch: float | None = None) -> None:
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"'speed' must be a finite number > 0 (got {speed!r})")
        self.speed = float(speed)
        # Monotonic inside the process; the epoch makes processes agree.
        offset = time.time() - time.monotonic()
        self._base = (epoch if epoch is not None else time.time()) - offset

    def now(self) -> float:
        return (time.monotonic() - self._base) * self.speed

    async def sleep_until(self, t: float) -> None:
        t = _check_forward(t, self.now())
        while (left := t - self.now()) > 0:
            await asyncio.sleep(left / self.speed)


# -- participants ---------------------------------------------------------------------------


class Participant:
    """One robot's (or the simulator's) view of the clock; create with ``host.participant``.

    Also a :class:`Clock`. Use as ``async with host.participant(...) as p:`` so that it is
    started, and finished even when the body raises (a participant that neither sleeps nor
    finishes would hold the virtual clock forever).
    """

    def __init__(self, host: ClockHost, pid: int, priority: int, streams: tuple[str, ...]):
        self.host = host
        self.pid = pid
        self.priority = priority
        self.streams = streams
        self._now = 0.0
        self.state: Literal["new", "started", "running", "blocked", "done"] = "new"
        self.step = 0  # releases consumed
        self.wake = 0.0
        self.wake_on: tuple[str, ...] = ()
        self.sent: dict[str, int] = {}
        self.delivered: dict[tuple[str, int], int] = {}
        self.inbox: dict[str, list[Envelope]] = {s: [] for s in streams}
        self._resume: asyncio.Future | None = None
        # Participants known dead: in virtual mode as of this participant's latest release (the
        # coordinator's view, deterministic); in wall mode from liveliness as it arrives.
        self.lost: frozenset[int] = frozenset()
        self._pubs: dict = {}
        self._token = None
        # wall mode: arrivals per stream, and the counts at the last wake
        self._arrived = asyncio.Event()
        self._arrivals: dict[str, int] = dict.fromkeys(streams, 0)
        self._seen: dict[str, int] = dict.fromkeys(streams, 0)

    def now(self) -> float:
        if self.host.mode == "wall":
            return self.host.wall.now()
        return self._now

    async def start(self) -> None:
        """Declare this participant's liveliness token. Call once, before ``sleep_until``."""
        if self.state != "new":
            raise ClockError(f"participant {self.pid} already started")
        self._token = self.host.bus.declare_token(keys.alive(self.host.run, self.pid))
        self.state = "started"

    async def sleep_until(self, t: float, wake_on: tuple[str, ...] | list[str] = ()) -> None:
        """Block until time ``t``, or until new messages arrive on a ``wake_on`` stream.

        In virtual mode, returns when the coordinator releases this participant: then ``now()``
        is the release time (``< t`` if woken by a message) and ``take`` holds every message
        sent before the release. Check ``now() >= t`` to tell why it woke.

        In wall mode a time already past returns at once (real time moves while the caller
        computes); virtual time never moves on its own, so there a past time is a bug.

        Raises:
            ClockError: ``t < now()`` in virtual mode ("time can't go backwards"), or not
                started / finished.
            MissionOver: the mission ended.
            GateTimeout: announced messages did not arrive (a transport bug; loud).
        """
        now = self.now()
        if self.host.mode == "wall" and isinstance(t, int | float) and t < now:
            t = now
        t = _check_forward(t, now)
        if self.host.ended.done():
            raise MissionOver(f"the mission is over ({self.host.end_reason})")
        if self.state in ("new", "done"):
            what = "not started" if self.state == "new" else "finished"
            raise ClockError(f"participant {self.pid} is {what}; it cannot sleep")
        wake_on = tuple(wake_on)
        for s in wake_on:
            if s not in self.streams:
                raise ClockError(
                    f"wake_on stream {s!r} is not subscribed by participant {self.pid} "
                    f"(streams={list(self.streams)})"
                )
        if self.host.mode == "wall":
            await self._wall_sleep(t, wake_on)
            return
        self.wake, self.wake_on = t, wake_on
        self.state = "blocked"
        self._resume = asyncio.get_running_loop().create_future()
        self.host._report(self)
        try:
            await self._resume
        finally:
            self._resume = None
        self.state = "running"

    async def _wall_sleep(self, t: float, wake_on: tuple[str, ...]) -> None:
        clock = self.host.wall
        self.state = "blocked"
        try:
            while True:
                if self.host.ended.done():
                    raise MissionOver(f"the mission is over ({self.host.end_reason})")
                if any(self._arrivals[s] > self._seen[s] for s in wake_on):
                    break
                left = t - clock.now()
                if left <= 0:
                    break
                self._arrived.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._arrived.wait(), left / clock.speed)
        finally:
            self.state = "running"
        self._seen.update(self._arrivals)

    def publish(self, stream: str, payload: bytes) -> int:
        """Send ``payload`` on the counted stream ``stream``; returns its sequence number.

        Allowed while running (between a release and the next sleep), or after ``start`` before
        the first sleep. Local participants receive it through the host directly.
        """
        if self.state in ("new", "blocked", "done") and not self.host.ended.done():
            raise ClockError(
                f"participant {self.pid} cannot publish while {self.state} "
                "(publish between start/wake-up and the next sleep_until)"
            )
        pub = self._pubs.get(stream)
        if pub is None:
            pub = self.host.bus.publisher(
                keys.stream(self.host.run, stream, self.pid), reliable=True, block=True
            )
            self._pubs[stream] = pub
        seq = self.sent.get(stream, 0)
        self.sent[stream] = seq + 1
        t_send = self.now()
        pub.put(frame(self.pid, seq, t_send, payload))
        env = Envelope(self.pid, seq, t_send, bytes(payload))
        # Every host of this run on this bus (their subscribers ignore this session's puts).
        for host in list(self.host.bus.local.get(("vclock-hosts", self.host.run), {}).values()):
            host._ingest(stream, env)
        return seq

    def take(self, stream: str) -> list[Envelope]:
        """Messages received on ``stream`` since the last take (own messages excluded).

        Virtual mode: in release order, then by (sender, seq) within a release.
        Wall mode: in arrival order.
        """
        box = self.inbox.get(stream)
        if box is None:
            raise ClockError(
                f"participant {self.pid} does not subscribe to {stream!r} "
                f"(streams={list(self.streams)})"
            )
        self.inbox[stream] = []
        return box

    async def finish(self) -> None:
        """No more wake-ups for this participant. Keeps its token until the host closes."""
        if self.state in ("done", "new"):
            self.state = "done"
            return
        self.state = "done"
        if self.host.mode == "virtual":
            self.host._report(self)

    async def leave(self) -> None:
        """Vanish as a crashed robot would: withdraw the token without a final report.

        The coordinator sees the liveliness DELETE of an unfinished participant and treats it
        as a death (its sent counts stay frozen at its last report). Used for scheduled crashes,
        so that a crash in one process behaves like a SIGKILL of a worker.
        """
        self.state = "done"
        for pub in self._pubs.values():
            pub.close()
        self._pubs.clear()
        if self._token is not None:
            self._token.close()
            self._token = None

    async def __aenter__(self) -> Participant:
        await self.start()
        return self

    async def __aexit__(self, exc_type, exc, tb) -> bool:
        await self.finish()
        return exc_type is not None and issubclass(exc_type, MissionOver)


# -- the host -------------------------------------------------------------------------------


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
        gate_timeout_s: float = 5.0,
        identity: str = "anon",
    ) -> None:
        if mode not in ("virtual", "wall"):
            raise ValueError(f"'mode' must be 'virtual' or 'wall' (got {mode!r})")
        self.bus = bus
        self.run = keys.validate_run_id(run)
        self.mode = mode
        self.wall = WallClock(speed, epoch) if mode == "wall" else None
        self.gate_timeout_s = gate_timeout_s
        # "<identity>/<uuid>": the identity (a role such as "sim" or "agents-0") comes first so
        # that the hub's access control can bind a host's report and control keys to it.
        self.identity = keys.validate_chunk(identity, "identity")
        self.id = f"{self.identity}/{uuid.uuid4().hex[:16]}"
        self.participants: dict[int, Participant] = {}
        self.stats = {"received": 0, "duplicates": 0, "malformed": 0, "releases": 0}
        self.ended: asyncio.Future = asyncio.get_running_loop().create_future()
        self.end_reason = ""
        self.end_time: float | None = None
        self._store: dict[tuple[str, int], dict[int, Envelope]] = {}
        self._have: dict[tuple[str, int], int] = {}  # contiguous count from seq 0
        self._subscribed: set[str] = set()
        self._gate: tuple | None = None  # (participant, step, t, cut, timer)
        self._coord_seen = False
        self._closed = False
        self._rep = bus.publisher(keys.clock(run, "rep", self.id), reliable=True, block=True)
        bus.local.setdefault(("vclock-hosts", self.run), {})[self.id] = self
        bus.subscribe_callback(keys.clock(run, "end"), self._on_end)
        if mode == "virtual":
            bus.subscribe_callback(keys.clock(run, "ctl", self.id), self._on_ctl)
            bus.subscribe_callback(keys.clock(run, "ctl", "all"), self._on_ctl)
            bus.watch_liveliness(keys.clock(run, "coord"), self._on_coord)
        else:
            bus.watch_liveliness(keys.alive_all(run), self._on_peer_liveliness)

    def participant(
        self, pid: int, priority: int = 0, streams: tuple[str, ...] | list[str] = ()
    ) -> Participant:
        """A new participant ``pid`` (>= -1; -1 is the simulator) subscribing to ``streams``.

        ``priority`` orders participants due at the same time (lower first, then pid).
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
        p = Participant(self, pid, priority, streams)
        self.participants[pid] = p
        return p

    # -- stream store -----------------------------------------------------------------------

    def _subscribe(self, stream: str) -> None:
        if stream in self._subscribed:
            return
        self._subscribed.add(stream)
        prefix_len = len(keys.stream_all(self.run, stream)) - 1

        def on_sample(key: str, data: bytes) -> None:
            env = unframe(data)
            try:
                chunk_sender = keys.parse_participant(key[prefix_len:])
            except ValueError:
                chunk_sender = None
            if env is None or chunk_sender != env.sender:
                self.stats["malformed"] += 1
                return
            self._ingest(stream, env)

        self.bus.subscribe_callback(keys.stream_all(self.run, stream), on_sample, remote_only=True)

    def _ingest(self, stream: str, env: Envelope) -> None:
        if stream not in self._subscribed:
            return
        ks = (stream, env.sender)
        box = self._store.setdefault(ks, {})
        have = self._have.get(ks, 0)
        if env.seq < have or env.seq in box:
            self.stats["duplicates"] += 1
            return
        self.stats["received"] += 1
        box[env.seq] = env
        while have in box:
            have += 1
        self._have[ks] = have
        if self.mode == "wall":
            for p in self.participants.values():
                if stream in p.streams and p.pid != env.sender and p.state != "done":
                    p.inbox[stream].append(env)
                    p._arrivals[stream] += 1
                    p._arrived.set()
        elif self._gate is not None:
            self._try_gate()

    # -- protocol ---------------------------------------------------------------------------

    def _report(self, p: Participant) -> None:
        self._publish_report([p])

    def _publish_report(self, ps: list[Participant]) -> None:
        if self._closed or not ps:
            return
        rows = [
            [p.pid, p.step, p.wake, list(p.wake_on), dict(p.sent), p.state == "done", p.priority]
            for p in ps
        ]
        coord = self.bus.local.get(("vclock-coord", self.run))
        if coord is not None:  # same process: skip Zenoh, keep the message order
            asyncio.get_running_loop().call_soon(coord._on_rows, self.id, rows)
        else:
            self._rep.put(msgpack.packb({"h": self.id, "r": rows}))

    def _on_ctl(self, key: str, data: bytes) -> None:
        try:
            msg = msgpack.unpackb(data, strict_map_key=False)
        except Exception:
            log.error("clock host %s: malformed control message on %s", self.id, key)
            return
        self._on_ctl_msg(msg)

    def _on_ctl_msg(self, msg: dict) -> None:
        if self._closed:
            return
        if msg.get("sync"):
            self._publish_report(
                [p for p in self.participants.values() if p.state in ("blocked", "done")]
            )
            return
        p = self.participants.get(msg["pid"])
        if p is None:
            return
        step = msg["step"]
        if step <= p.step or (self._gate is not None and self._gate[0] is p):
            if step <= p.step and p.state in ("blocked", "done"):
                self._report(p)  # our report may have been lost: repeat it
            return
        if p.state != "blocked":
            log.warning("clock host: release of participant %d while %s", p.pid, p.state)
            return
        cut = msg["cut"]
        # The participants the coordinator has declared dead so far: a deterministic view of
        # deaths (a scheduled crash is noticed while the crashing participant is outstanding).
        p.lost = frozenset(int(q) for q in msg.get("dead", ()))
        timer = asyncio.get_running_loop().call_later(self.gate_timeout_s, self._gate_expired)
        self._gate = (p, step, float(msg["t"]), cut, timer, time.monotonic())
        self._try_gate()

    def _missing(self, p: Participant, cut: dict) -> list[tuple[str, int, int]]:
        missing = []
        for s in p.streams:
            for sender, n in cut.get(s, {}).items():
                if sender != p.pid and self._have.get((s, sender), 0) < n:
                    missing.append((s, sender, self._have.get((s, sender), 0)))
        return missing

    def _try_gate(self) -> None:
        p, step, t, cut, timer, _ = self._gate
        if self._missing(p, cut):
            return
        timer.cancel()
        self._gate = None
        for s in p.streams:
            per_sender = cut.get(s, {})
            batch: list[Envelope] = []
            for sender in sorted(per_sender):
                if sender == p.pid:
                    continue
                ks = (s, sender)
                lo, hi = p.delivered.get(ks, 0), per_sender[sender]
                if hi > lo:
                    box = self._store[ks]
                    batch.extend(box[q] for q in range(lo, hi))
                    p.delivered[ks] = hi
            if batch:
                p.inbox[s].extend(batch)
        p._now = max(p._now, t)
        p.step = step
        self.stats["releases"] += 1
        if p._resume is not None and not p._resume.done():
            p._resume.set_result(None)

    def _gate_expired(self) -> None:
        if self._gate is None:
            return
        p, _step, t, cut, _timer, t0 = self._gate
        self._gate = None
        missing = self._missing(p, cut)
        desc = ", ".join(f"(stream {s!r}, sender {q}, seq {n})" for s, q, n in missing)
        err = GateTimeout(
            f"clock gate of participant {p.pid} at t={t:g} timed out after "
            f"{time.monotonic() - t0:.1f} s waiting for {desc}"
        )
        log.error("%s", err)
        p.state = "done"  # it cannot continue; let the mission go on without it
        self._report(p)
        if p._resume is not None and not p._resume.done():
            p._resume.set_exception(err)

    def _on_peer_liveliness(self, key: str, alive: bool) -> None:
        if alive or self.ended.done():
            return
        try:
            pid = keys.parse_participant(key.rsplit("/", 1)[-1])
        except ValueError:
            return
        for p in self.participants.values():
            if p.pid != pid:
                p.lost = p.lost | {pid}

    def _on_coord(self, key: str, alive: bool) -> None:
        if alive:
            self._coord_seen = True
        elif self._coord_seen:
            self._end(None, "coordinator lost")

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
        if self._gate is not None:
            self._gate[4].cancel()
            self._gate = None
        for p in self.participants.values():
            if p._resume is not None and not p._resume.done():
                p._resume.set_exception(MissionOver(f"the mission is over ({reason})"))
            p._arrived.set()

    def end_mission(self, reason: str = "stopped") -> None:
        """Announce the end to every host of the run (wall mode has no coordinator to do it)."""
        t = self.wall.now() if self.wall is not None else None
        self.bus.put(keys.clock(self.run, "end"), msgpack.packb({"t": t, "reason": reason}))
        self._end(t, reason)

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
        self.bus.local.get(("vclock-hosts", self.run), {}).pop(self.id, None)
        self._end(None, "host closed")
        for p in self.participants.values():
            for pub in p._pubs.values():
                pub.close()
            if p._token is not None:
                p._token.close()
                p._token = None
