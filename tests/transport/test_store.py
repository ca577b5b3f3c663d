"""The received side of a clock host's frame store (`transport.store.StreamStore`): what a
release's gate checks (`missing`) and hands over (`hand_over`), and what is forgotten, against
plain definitions on random arrivals with gaps and duplicates."""

from __future__ import annotations

import numpy as np
import pytest

from transport.framing import Envelope
from transport.store import StreamStore

STREAMS = ("radio", "sim/leg")


def _store() -> StreamStore:
    # The received side never touches the bus (only replay does).
    return StreamStore(None, "store-test")  # type: ignore[arg-type]


def _env(sender: int, seq: int) -> Envelope:
    return Envelope(sender, seq, float(seq), b"x" * (1 + (7 * sender + seq) % 5))


@pytest.mark.parametrize("seed", range(6))
def test_a_gate_is_handed_exactly_the_owed_frames_in_sender_then_sequence_order(seed: int):
    rng = np.random.default_rng(seed)
    store = _store()
    arrived: dict[tuple[str, int], set[int]] = {}
    senders = list(range(-1, 9))
    given: dict[tuple[str, int], int] = {}
    reader = int(rng.choice(senders))
    for _ in range(40):
        # frames arrive out of order, some twice, some not yet
        for _ in range(int(rng.integers(1, 30))):
            stream, q = STREAMS[int(rng.integers(2))], int(rng.choice(senders))
            seq = int(rng.integers(0, 12))
            kept = store.ingest(stream, _env(q, seq))
            assert kept == (seq not in arrived.setdefault((stream, q), set()))
            arrived[(stream, q)].add(seq)
        for stream in STREAMS:
            # a release owes some senders a count at least what the reader was given
            owed = {
                q: given.get((stream, q), 0) + int(rng.integers(0, 3))
                for q in rng.permutation(senders)[: int(rng.integers(0, len(senders)))].tolist()
            }

            def have(q: int, stream: str = stream) -> int:
                n, got = 0, arrived.get((stream, q), set())
                while n in got:
                    n += 1
                return n

            short = [(q, have(q), n) for q, n in owed.items() if q != reader and have(q) < n]
            assert store.missing(stream, owed, reader) == short
            if short:
                continue  # the gate waits: nothing is handed over
            before = dict(given)
            frames = store.hand_over(stream, owed, given, reader)
            want = [
                (q, seq)
                for q in sorted(owed)
                if q != reader
                for seq in range(before.get((stream, q), 0), owed[q])
            ]
            assert [(e.sender, e.seq) for e in frames] == want
            for q, n in owed.items():
                if q != reader and n > before.get((stream, q), 0):
                    assert given[(stream, q)] == n
                else:
                    assert given.get((stream, q)) == before.get((stream, q))


def test_forgetting_keeps_what_a_reader_has_not_been_given():
    store = _store()
    for q in (1, 2):
        for seq in range(5):
            store.ingest("radio", _env(q, seq))
    assert store.held_keys() == [("radio", 1), ("radio", 2)]
    store.drop_below("radio", 1, 5)
    store.drop_below("radio", 2, 3)
    assert store.held_keys() == [("radio", 2)]
    assert store.held() == (2, len(_env(2, 3).payload) + len(_env(2, 4).payload))
    # forgotten frames are still counted as arrived: a repeat of one is a duplicate
    assert not store.ingest("radio", _env(1, 2)) and store.stats["duplicates"] == 1
    assert store.have("radio", 1) == 5
