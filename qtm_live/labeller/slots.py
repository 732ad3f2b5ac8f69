"""Rows of per-track state arrays, handed out by track key.

The labeller keeps per-track state (LSTM h and c, evidence sums, last position) in arrays
with one row per track, so a frame's tracks are gathered and scattered with one fancy index
instead of a Python loop over dicts. Rows of forgotten tracks are reused.
"""

from __future__ import annotations

import numpy as np


class Slots:
    def __init__(self, capacity: int = 64):
        self.row: dict[int, int] = {}
        self.free: list[int] = list(range(capacity - 1, -1, -1))
        self.capacity = capacity
        # the last call's keys and rows: a live stream mostly repeats the same tracks in the
        # same order frame after frame, and then the rows are the same (until a release)
        self._last_keys: list | None = None
        self._last_rows = np.zeros(0, dtype=np.int64)

    def rows(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row per key (new keys get a free row) and a mask of the keys that are new.

        The same keys as the last call (no release since) give the same rows, none new.
        Otherwise known keys are looked up in one list comprehension (the common case: most
        tracks of a frame were there the frame before); only new keys take the slower path."""
        kl = keys.tolist()
        if kl == self._last_keys:
            return self._last_rows.copy(), np.zeros(len(kl), dtype=bool)
        out, new = self._rows(kl)
        self._last_keys, self._last_rows = kl, out.copy()
        return out, new

    def _rows(self, kl: list) -> tuple[np.ndarray, np.ndarray]:
        get = self.row.get
        found = [get(k, -1) for k in kl]
        out = np.array(found, dtype=np.int64)
        new = out < 0
        if new.any():
            for i in np.flatnonzero(new).tolist():
                k = kl[i]
                r = get(k)  # a key given twice in one call gets one row
                if r is None:
                    if not self.free:
                        self._grow()
                    r = self.free.pop()
                    self.row[k] = r
                else:
                    new[i] = False
                out[i] = r
        return out, new

    def lookup(self, keys: np.ndarray) -> np.ndarray:
        """Row per key, -1 for keys without one."""
        get = self.row.get
        return np.fromiter((get(k, -1) for k in keys.tolist()), dtype=np.int64, count=len(keys))

    def release(self, keys) -> list[int]:
        self._last_keys = None
        freed = []
        for k in keys:
            r = self.row.pop(k, None)
            if r is not None:
                self.free.append(r)
                freed.append(r)
        return freed

    def _grow(self) -> None:
        old = self.capacity
        self.capacity *= 2
        self.free.extend(range(self.capacity - 1, old - 1, -1))

    def __len__(self) -> int:
        return len(self.row)
