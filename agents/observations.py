"""Observations: one store per process, and each robot's record as rows of it.

Every robot of a process hears mostly the same Plans, and each Plan carries ~10 observations. A
copy per robot made memory grow with robots × observations (the issue-11 profile of 1000 robots).
Here a process keeps each observation once, in an :class:`ObservationStore`: the robot's own
samples, and every Plan's samples under the Plan's ``(sender, seq)``, stored the first time a robot
of the process is delivered that Plan. A robot's :class:`ObservationLog` is a list of row numbers
into the store (4 bytes and an "own" flag per row instead of 25 bytes), in the order the robot
received them, so its view is exactly what was delivered to it (faults stay per pair).

The store and the logs grow by doubling (amortised O(1) appends); :meth:`ObservationLog.arrays`
gathers the robot's rows, a copy of O(n) per call (~0.1 ms per 10,000 rows), which a decision
pays once. Rows already written are never changed.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

import numpy as np

__all__ = ["ObservationLog", "ObservationStore"]


def _grown(old: np.ndarray, n: int, need: int) -> np.ndarray:
    new = np.empty((max(need, 2 * len(old)), *old.shape[1:]), dtype=old.dtype)
    new[:n] = old[:n]
    return new


def _checked(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(X, dtype=float).reshape(-1, 2)
    y = np.asarray(y, dtype=float).reshape(-1)
    if len(X) != len(y):
        raise ValueError(f"{len(X)} positions but {len(y)} values")
    return X, y


def _read_only(*arrays: Any) -> bool:
    return all(isinstance(a, np.ndarray) and not a.flags.writeable for a in arrays)


class ObservationStore:
    """A process's observations ``(x, y)``, each stored once, in doubling buffers.

    Rows are appended (:meth:`append`) or, for the samples of a radio message, stored once per
    ``key`` (:meth:`shared`): a second robot delivered the same message gets the same rows.
    """

    def __init__(self, capacity: int = 1024) -> None:
        cap = max(1, int(capacity))
        self._X = np.empty((cap, 2), dtype=float)
        self._y = np.empty(cap, dtype=float)
        self._n = 0
        # key -> (rows, the arrays first given): a message decoded once per process hands every
        # robot the same read-only arrays, which need no comparison.
        self._keyed: dict[Hashable, tuple[tuple[int, int], Any, Any]] = {}

    def __len__(self) -> int:
        return self._n

    def append(self, X: np.ndarray, y: np.ndarray) -> tuple[int, int]:
        """Store the rows; returns their range ``[start, stop)``."""
        X, y = _checked(X, y)
        start, stop = self._n, self._n + len(y)
        if stop > len(self._y):
            self._X = _grown(self._X, self._n, stop)
            self._y = _grown(self._y, self._n, stop)
        self._X[start:stop] = X
        self._y[start:stop] = y
        self._n = stop
        return start, stop

    def shared(self, key: Hashable, X: np.ndarray, y: np.ndarray) -> tuple[int, int]:
        """The rows of the message ``key``: stored the first time, the same range after that.

        A message whose content differs from what was stored under its key (a forged or
        corrupted copy) is stored on its own, so a robot always gets the values it was given.
        """
        hit = self._keyed.get(key)
        if hit is not None and hit[1] is X and hit[2] is y and _read_only(X, y):
            return hit[0]  # the very arrays stored, read-only (one decoded message): same values
        Xc, yc = _checked(X, y)
        if hit is not None:
            start, stop = hit[0]
            if np.array_equal(self._X[start:stop], Xc) and np.array_equal(self._y[start:stop], yc):
                return hit[0]
            return self.append(Xc, yc)
        rows = self.append(Xc, yc)
        self._keyed[key] = (rows, X, y)
        return rows

    def gather(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the positions and values at the row numbers ``rows``."""
        return self._X[rows], self._y[rows]


class ObservationLog:
    """One robot's observations ``(x, y, own)``, oldest first, as rows of an
    :class:`ObservationStore` (a private one unless ``store`` is given)."""

    def __init__(self, capacity: int = 64, store: ObservationStore | None = None) -> None:
        cap = max(1, int(capacity))
        self.store = store if store is not None else ObservationStore(cap)
        self._rows = np.empty(cap, dtype=np.int32)  # < 2**31 rows per process
        self._own = np.empty(cap, dtype=bool)
        self._n = 0
        self._n_own = 0

    def __len__(self) -> int:
        return self._n

    def add(self, X: np.ndarray, y: np.ndarray, own: bool, key: Hashable | None = None) -> None:
        """Append observations at positions ``X`` (k x 2) with values ``y`` (k); ``key`` names
        the radio message they came in (its rows are then shared with the process's robots)."""
        if key is None:
            start, stop = self.store.append(X, y)
        else:  # the arrays as given: the store recognises a once-decoded message's by identity
            start, stop = self.store.shared(key, X, y)
        if stop == start:
            return
        need = self._n + (stop - start)
        if need > len(self._rows):
            self._rows = _grown(self._rows, self._n, need)
            self._own = _grown(self._own, self._n, need)
        self._rows[self._n : need] = np.arange(start, stop)
        self._own[self._n : need] = own
        self._n = need
        self._n_own += (stop - start) if own else 0

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Read-only ``(X, y, own)`` of every observation so far, oldest first (X and y are
        copies gathered from the store; ``own`` a view)."""
        n = self._n
        X, y = self.store.gather(self._rows[:n])
        own = self._own[:n]
        for v in (X, y, own):
            v.flags.writeable = False
        return X, y, own

    def n_own(self) -> int:
        """How many of the observations are the robot's own."""
        return self._n_own
