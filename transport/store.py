"""A process's counted frames: what it received (for the clock's cut) and what it sent (for
replay after an outage).

Received side: one Zenoh subscription per counted stream feeds :meth:`StreamStore.ingest`, which
accepts a frame only if its sender is in the mission (``roster``), its size fits its stream, its
sequence number lies in the sender's window ``[have, have + window)`` and it is new. So a flood
of forged or far-future frames costs at most ``window`` frames per sender, never unbounded
memory; what is refused is counted by cause in :attr:`StreamStore.stats`.

Sent side: each sender keeps its last ``keep`` frames per stream and answers
``replay/<stream>/<sender>`` queries with them. A frame lost on the way (the hub restarted while
it was in flight) is fetched again by whoever waits for it (:meth:`StreamStore.fetch`), so an
outage loses nothing the clock's cut needs.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass

import msgpack

from transport import keys
from transport.bus import Bus
from transport.codec import MAX_BYTES, MAX_MESSAGE_BYTES
from transport.framing import HEADER_BYTES, STREAM_MESSAGES, Envelope, frame, unframe

__all__ = [
    "KEEP_SENT",
    "MAX_HELD_BYTES",
    "MAX_REPLAY_FRAMES",
    "SEQ_WINDOW",
    "Replayed",
    "StreamStore",
    "ask_replay",
]

log = logging.getLogger(__name__)

SEQ_WINDOW = 1024
"""How far past the first missing frame of a sender a frame may be and still be kept. Each
publisher's frames arrive in order, so a genuine frame beyond it means a gap that long: it is
refused and fetched again (replay) once the gap closes."""
MAX_HELD_BYTES = 32 << 20
"""Most bytes of one sender's frames held per stream (not yet handed to every local reader)."""
KEEP_SENT = 1024
"""Frames a sender keeps per stream for replay (an outage holds the virtual clock, so at most one
participant's step is in flight when it starts)."""
MAX_REPLAY_FRAMES = 256
"""Frames one replay answer carries at most."""

StreamKey = tuple[str, int]


def _limit(stream: str) -> int:
    """The largest framed payload ``stream`` carries (its message type's limit, else the
    codec's default limit)."""
    cls = STREAM_MESSAGES.get(stream)
    return HEADER_BYTES + (MAX_BYTES[cls] if cls is not None else MAX_MESSAGE_BYTES)


@dataclass
class Replayed:
    """What a sender's replay queryable answered: ``frames`` (framed bytes, as sent),
    ``malformed`` (answers or items that were not a list of bytes), ``answered`` (whether
    anyone replied at all: a replay query may be denied, or the sender gone)."""

    frames: list[bytes]
    malformed: int
    answered: bool


async def ask_replay(
    bus: Bus, run: str, stream: str, sender: int, lo: int, hi: int, *, timeout_s: float
) -> Replayed:
    """Ask ``sender``'s replay queryable for its frames ``lo .. hi - 1`` (at most
    ``MAX_REPLAY_FRAMES`` come back); answers larger than that many frames can be are refused."""
    replies = await bus.query(
        keys.replay(run, stream, sender), msgpack.packb([lo, hi]), timeout_s=timeout_s
    )
    out = Replayed([], 0, any(r.ok for r in replies))
    cap = MAX_REPLAY_FRAMES * _limit(stream) + 64
    for r in replies:
        if not r.ok or len(r.payload) > cap:
            continue
        try:
            frames = msgpack.unpackb(r.payload, max_array_len=MAX_REPLAY_FRAMES)
        except Exception:
            out.malformed += 1
            continue
        for data in frames if isinstance(frames, list) else ():
            if isinstance(data, bytes):
                out.frames.append(data)
            else:
                out.malformed += 1
    return out


class StreamStore:
    """The counted frames one clock host has received and sent.

    Args:
        bus: the process's bus.
        run: the run id.
        roster: the participant ids of the mission; frames from anyone else are refused
            (None: anyone, as in tests that build participants freely).
        window: see :data:`SEQ_WINDOW`.
        keep: see :data:`KEEP_SENT`.
    """

    def __init__(
        self,
        bus: Bus,
        run: str,
        roster: frozenset[int] | None = None,
        *,
        window: int = SEQ_WINDOW,
        keep: int = KEEP_SENT,
    ) -> None:
        self.bus = bus
        self.run = run
        self.roster = roster
        self.window = int(window)
        self.keep = int(keep)
        self.stats = {
            "received": 0,
            "duplicates": 0,
            "malformed": 0,
            "foreign": 0,
            "out_of_window": 0,
            "oversize": 0,
            "over_budget": 0,
            "replayed": 0,
        }
        self._held: dict[StreamKey, int] = {}  # bytes in _box per key
        self._box: dict[StreamKey, dict[int, Envelope]] = {}
        self._have: dict[StreamKey, int] = {}  # contiguous count from seq 0
        self._sent: dict[StreamKey, deque[Envelope]] = {}
        self._served: set[StreamKey] = set()

    # -- received ---------------------------------------------------------------------------

    def have(self, stream: str, sender: int) -> int:
        """How many of ``sender``'s frames on ``stream`` have arrived, counted from seq 0."""
        return self._have.get((stream, sender), 0)

    def ingest(self, stream: str, env: Envelope) -> bool:
        """Keep ``env`` if it is acceptable and new; True if it was kept."""
        if self.roster is not None and env.sender not in self.roster:
            self.stats["foreign"] += 1
            return False
        if len(env.payload) + HEADER_BYTES > _limit(stream):
            self.stats["oversize"] += 1
            return False
        ks = (stream, env.sender)
        have = self._have.get(ks, 0)
        box = self._box.setdefault(ks, {})
        if env.seq < have or env.seq in box:
            self.stats["duplicates"] += 1
            return False
        if env.seq >= have + self.window:
            self.stats["out_of_window"] += 1
            return False
        held = self._held.get(ks, 0) + len(env.payload)
        if held > MAX_HELD_BYTES:
            self.stats["over_budget"] += 1
            return False
        self._held[ks] = held
        self.stats["received"] += 1
        box[env.seq] = env
        while have in box:
            have += 1
        self._have[ks] = have
        return True

    def missing(self, stream: str, owed: dict[int, int], reader: int) -> list[tuple[int, int, int]]:
        """``(sender, have, need)`` of every sender in ``owed`` (its frame count on ``stream``)
        but ``reader`` whose first ``need`` frames have not all arrived."""
        have = self._have
        out = []
        for q, n in owed.items():
            h = have.get((stream, q), 0)
            if h < n and q != reader:
                out.append((q, h, n))
        return out

    def hand_over(
        self, stream: str, owed: dict[int, int], given: dict[StreamKey, int], reader: int
    ) -> list[Envelope]:
        """The frames on ``stream`` that ``owed`` (a frame count per sender) promises ``reader``
        beyond ``given`` (its counts so far by ``(stream, sender)``, updated here): sender by
        sender in id order, each sender's in sequence order. They must all have arrived
        (:meth:`missing` is empty); a release hands over one frame of most senders, so this
        is one pass of dict look-ups per sender."""
        out: list[Envelope] = []
        box_of = self._box
        for q in sorted(owed):
            if q == reader:
                continue
            ks = (stream, q)
            lo, hi = given.get(ks, 0), owed[q]
            if hi > lo:
                box = box_of[ks]
                if hi == lo + 1:
                    out.append(box[lo])
                else:
                    out.extend([box[i] for i in range(lo, hi)])
                given[ks] = hi
        return out

    def held_keys(self) -> list[StreamKey]:
        """Every ``(stream, sender)`` with frames held, in order."""
        return sorted(ks for ks, box in self._box.items() if box)

    def drop_below(self, stream: str, sender: int, n: int) -> None:
        """Forget ``sender``'s frames below ``n`` on ``stream`` (every local reader has them)."""
        ks = (stream, sender)
        box = self._box.get(ks)
        if not box:
            return
        for q in [q for q in box if q < n]:
            self._held[ks] -= len(box.pop(q).payload)

    def held(self) -> tuple[int, int]:
        """``(frames, bytes)`` held now, over every sender and stream."""
        return sum(len(b) for b in self._box.values()), sum(self._held.values())

    def on_sample(self, stream: str, prefix_len: int, key: str, data: bytes) -> Envelope | None:
        """A sample from the stream's subscription: the envelope if kept, else None."""
        if len(data) > _limit(stream):
            self.stats["oversize"] += 1
            return None
        env = unframe(data)
        try:
            chunk_sender = keys.parse_participant(key[prefix_len:])
        except ValueError:
            chunk_sender = None
        if env is None or chunk_sender != env.sender:
            self.stats["malformed"] += 1
            return None
        return env if self.ingest(stream, env) else None

    # -- sent and replay --------------------------------------------------------------------

    def sent(self, stream: str, env: Envelope) -> None:
        """Keep a frame this process sent, for replay; serve the sender's replay key."""
        ks = (stream, env.sender)
        ring = self._sent.get(ks)
        if ring is None:
            ring = self._sent[ks] = deque(maxlen=self.keep)
        ring.append(env)
        if ks not in self._served:
            self._served.add(ks)
            self.bus.serve(keys.replay(self.run, stream, env.sender), self._answer(ks))

    def _answer(self, ks: StreamKey):
        async def answer(_key: str, payload: bytes) -> bytes:
            try:
                lo, hi = msgpack.unpackb(payload)
                lo, hi = int(lo), int(hi)
            except Exception:
                raise ValueError("a replay query is [from_seq, to_seq]") from None
            hi = min(hi, lo + MAX_REPLAY_FRAMES)
            ring = self._sent.get(ks, ())
            out = [frame(e.sender, e.seq, e.t_send, e.payload) for e in ring if lo <= e.seq < hi]
            return msgpack.packb(out, use_bin_type=True)

        return answer

    async def fetch(self, stream: str, sender: int, lo: int, hi: int) -> int:
        """Ask ``sender`` again for its frames ``lo .. hi - 1``; returns how many were new."""
        got = await ask_replay(self.bus, self.run, stream, sender, lo, hi, timeout_s=2.0)
        self.stats["malformed"] += got.malformed
        new = 0
        for data in got.frames:
            env = unframe(data)
            if env is None or env.sender != sender or not lo <= env.seq < hi:
                self.stats["malformed"] += 1
                continue
            if self.ingest(stream, env):
                new += 1
        self.stats["replayed"] += new
        if new:
            log.info("replayed %d frame(s) of sender %d on %s", new, sender, stream)
        return new
