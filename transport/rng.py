"""Counter-based random streams keyed by tuples of integers.

Every random choice in the project comes from here. A stream is identified by a seed and a key
(for example ``(seed, "noise", robot, sample_index)``); the same key always yields the same
numbers, whatever else was drawn before, in whichever process, in whichever order. This is what
makes a seeded mission repeat exactly however the robots are placed on processes.

Philox (Salmon et al., "Parallel random numbers: as easy as 1, 2, 3", SC 2011) is a counter-based
generator: its output is a pure function of (key, counter). We derive the 128-bit key from the
seed and the stream key with BLAKE2b, so distinct keys give independent streams.
"""

from __future__ import annotations

import hashlib
import struct

import numpy as np

__all__ = ["derive_key", "keyed_rng", "keyed_uniform"]

KeyPart = int | str


def derive_key(seed: int, *parts: KeyPart) -> int:
    """Return the 128-bit Philox key for ``(seed, *parts)``.

    Args:
        seed: the mission seed (any integer).
        parts: integers or short strings naming the stream.

    Raises:
        TypeError: a part is neither an int nor a str.
    """
    h = hashlib.blake2b(digest_size=16)
    for part in (seed, *parts):
        if isinstance(part, bool) or not isinstance(part, int | str):
            raise TypeError(f"rng key parts must be int or str (got {part!r})")
        if isinstance(part, int):
            h.update(
                b"i" + struct.pack("<q", part)
                if -(2**63) <= part < 2**63
                else b"I" + str(part).encode()
            )
        else:
            raw = part.encode()
            h.update(b"s" + struct.pack("<I", len(raw)) + raw)
    return int.from_bytes(h.digest(), "little")


def keyed_rng(seed: int, *parts: KeyPart) -> np.random.Generator:
    """A numpy Generator whose stream depends only on ``(seed, *parts)``."""
    return np.random.Generator(np.random.Philox(key=derive_key(seed, *parts)))


def keyed_uniform(seed: int, *parts: KeyPart) -> float:
    """One uniform draw in [0, 1) that depends only on ``(seed, *parts)``."""
    return float(keyed_rng(seed, *parts).random())
