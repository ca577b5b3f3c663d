"""A robot's growing record of observations: positions, values and whose they are.

A robot appends a few samples per leg (its own and those heard from peers) and hands all of them
to its policy at every decision. Keeping them as a list of chunks made every decision concatenate
the whole history again, O(n) per decision and O(n^2) per mission (5.5 of 18 s in a 6,000 s
random-walk mission on case 1). Here the arrays grow by doubling, so appending is amortised O(1)
and :meth:`ObservationLog.arrays` returns read-only views without copying.

Views handed out stay valid: rows already written are never changed, and a reallocation leaves
the old buffer to whoever still holds a view of it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ObservationLog"]


class ObservationLog:
    """Append-only observations ``(x, y, own)``, stored in doubling buffers."""

    def __init__(self, capacity: int = 64) -> None:
        cap = max(1, int(capacity))
        self._X = np.empty((cap, 2), dtype=float)
        self._y = np.empty(cap, dtype=float)
        self._own = np.empty(cap, dtype=bool)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def add(self, X: np.ndarray, y: np.ndarray, own: bool) -> None:
        """Append observations at positions ``X`` (k x 2) with values ``y`` (k)."""
        X = np.asarray(X, dtype=float).reshape(-1, 2)
        y = np.asarray(y, dtype=float).reshape(-1)
        if len(X) != len(y):
            raise ValueError(f"{len(X)} positions but {len(y)} values")
        k = len(y)
        if k == 0:
            return
        need = self._n + k
        if need > len(self._y):
            self._grow(need)
        self._X[self._n : need] = X
        self._y[self._n : need] = y
        self._own[self._n : need] = own
        self._n = need

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Read-only views ``(X, y, own)`` of every observation so far, oldest first."""
        n = self._n
        views = (self._X[:n], self._y[:n], self._own[:n])
        for v in views:
            v.flags.writeable = False
        return views

    def n_own(self) -> int:
        """How many of the observations are the robot's own."""
        return int(np.count_nonzero(self._own[: self._n]))

    def _grow(self, need: int) -> None:
        cap = max(need, 2 * len(self._y))
        for name in ("_X", "_y", "_own"):
            old = getattr(self, name)
            new = np.empty((cap, *old.shape[1:]), dtype=old.dtype)
            new[: self._n] = old[: self._n]
            setattr(self, name, new)
