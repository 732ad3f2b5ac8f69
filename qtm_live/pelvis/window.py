"""A sliding window of recent positions per point identity, as one dense array.

Each usable point is keyed by its stitched track id when it has one, else by its source
trajectory id (the keys cannot collide: track ids are even, trajectory ids odd). A key owns a
slot in a fixed (window, slots, 3) array while it was seen in the last `length` frames, so
the pair and triangle statistics are plain numpy reductions over axis 0 and memory is bounded.
"""

from __future__ import annotations

import numpy as np

from qtm_live.frame import Frame


def point_keys(frame: Frame, which: np.ndarray | None = None) -> np.ndarray:
    """(n,) int64 identity key per point: 2*track_id if stitched, else 2*id + 1; of the points
    at indices `which` only, when given."""
    tid, ids = frame.track_ids, frame.ids
    if which is not None:
        tid, ids = tid[which], ids[which]
    return np.where(tid >= 0, 2 * tid, 2 * ids + 1)


class PointWindow:
    """Positions of the last `length` frames, one slot per live key."""

    def __init__(self, length: int, max_slots: int = 256):
        self.length = int(length)
        self.max_slots = int(max_slots)
        self.pos = np.full((self.length, self.max_slots, 3), np.nan, dtype=np.float32)
        self.last_seen = np.full(self.max_slots, -(10**9), dtype=np.int64)
        self.slot_key = np.full(self.max_slots, -1, dtype=np.int64)
        self.counts = np.zeros(self.length, dtype=np.int32)  # usable points per row
        self.slot_of: dict[int, int] = {}
        self.t = -1
        self._rows_t = -2
        self._rows = np.zeros(0, np.int64)

    @property
    def row(self) -> int:
        """Row of the newest frame."""
        return self.t % self.length

    def row_at(self, back: int) -> int:
        """Row of the frame `back` frames before the newest (0 = newest)."""
        return (self.t - back) % self.length

    @property
    def filled(self) -> int:
        return min(self.t + 1, self.length)

    def push(self, keys: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Add one frame's usable points; returns their slots (same order as keys)."""
        self.t += 1
        row = self.row
        # Free slots of keys not seen within the window.
        stale = np.flatnonzero((self.slot_key >= 0) & (self.last_seen <= self.t - self.length))
        if len(stale):
            for key in self.slot_key[stale].tolist():
                self.slot_of.pop(key, None)
            self.slot_key[stale] = -1
        self.pos[row] = np.nan
        get = self.slot_of.get
        found = []
        for key in keys.tolist():
            s = get(key)
            if s is None:
                s = self._allocate(key)
            found.append(s)
        slots = np.array(found, dtype=np.int64)
        if len(set(found)) < len(found):
            # Two points with one key in a frame (a stitching fault): keep the first of each.
            _, first = np.unique(slots, return_index=True)
            keep = np.zeros(len(slots), bool)
            keep[first] = True
            slots = np.where(keep, slots, -1)
            ok = slots >= 0
            self.pos[row, slots[ok]] = positions[ok]
            self.last_seen[slots[ok]] = self.t
            self.counts[row] = int(ok.sum())
            return slots
        self.pos[row, slots] = positions
        self.last_seen[slots] = self.t
        self.counts[row] = len(found)
        return slots

    def _allocate(self, key: int) -> int:
        free = np.flatnonzero(self.slot_key < 0)
        if len(free):
            s = int(free[0])
        else:  # full: evict the key seen longest ago (bounded memory beats completeness)
            s = int(
                np.argmin(
                    np.where(self.last_seen == self.t, np.iinfo(np.int64).max, self.last_seen)
                )
            )
            self.slot_of.pop(int(self.slot_key[s]), None)
            self.pos[:, s] = np.nan
        self.slot_key[s] = key
        self.slot_of[key] = s
        self.last_seen[s] = self.t
        return s

    def rows(self) -> np.ndarray:
        """Window rows of the filled frames, oldest first (made once per frame: several
        readers ask for it)."""
        if self._rows_t != self.t:
            n = self.filled
            self._rows = (self.t - np.arange(n - 1, -1, -1)) % self.length
            self._rows_t = self.t
        return self._rows

    def ordered(self, slots: np.ndarray) -> np.ndarray:
        """(filled, len(slots), 3) positions of the given slots, oldest row first."""
        if not len(slots):
            return np.zeros((self.filled, 0, 3), np.float32)
        # Two takes: the same elements as pos[np.ix_(rows, slots)], at a fraction of its cost.
        return self.pos.take(slots, axis=1).take(self.rows(), axis=0)
