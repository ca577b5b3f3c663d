"""A robot's message log: rows of floats in growing numpy blocks, up to a cap.

A robot judges every radio message it receives (one row of ``EVENT_COLUMNS`` each): a
1000-robot mission logs tens of millions of rows. As Python tuples a row costs ~250 bytes; here
it costs its 64 bytes of float64.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RowLog"]


class RowLog:
    """Rows of ``width`` floats, appended one at a time; keeps the first ``cap`` rows.

    Args:
        width: values per row.
        cap: rows kept (later ones are counted in :attr:`over`, not kept).
        block: rows per allocation (the blocks double up to this size).
    """

    def __init__(self, width: int, cap: int, block: int = 4096) -> None:
        self.width, self.cap, self.block = int(width), int(cap), int(block)
        self._full: list[np.ndarray] = []
        self._cur = np.empty((min(64, self.block), self.width))
        self._n = 0  # rows in _cur
        self._kept = 0  # rows in _full
        self.over = 0

    def __len__(self) -> int:
        return self._kept + self._n

    def append(self, row: tuple[float, ...] | list[float]) -> None:
        if len(self) >= self.cap:
            self.over += 1
            return
        if self._n == len(self._cur):
            self._full.append(self._cur)
            self._kept += self._n
            self._cur = np.empty((min(2 * len(self._cur), self.block), self.width))
            self._n = 0
        self._cur[self._n] = row
        self._n += 1

    def extend(self, rows: np.ndarray) -> None:
        """Append the rows of a (k, width) array, in order (as many as the cap allows)."""
        rows = np.asarray(rows, dtype=np.float64).reshape(-1, self.width)
        room = max(0, self.cap - len(self))
        self.over += max(0, len(rows) - room)
        rows = rows[:room]
        while len(rows):
            if self._n == len(self._cur):
                self._full.append(self._cur)
                self._kept += self._n
                self._cur = np.empty((min(2 * len(self._cur), self.block), self.width))
                self._n = 0
            take = min(len(rows), len(self._cur) - self._n)
            self._cur[self._n : self._n + take] = rows[:take]
            self._n += take
            rows = rows[take:]

    def array(self) -> np.ndarray:
        """Every kept row, shape ``(len(self), width)``, in the order appended."""
        return np.concatenate([*self._full, self._cur[: self._n]]).reshape(-1, self.width)
