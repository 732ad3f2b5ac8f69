"""The last few frames of every live track, as one dense ring buffer (W, slots, 3).

The neighbour predictor needs, at the moment a marker is lost, its recent positions and those
of every other track in the same frames, to find the neighbours that moved rigidly with it.
Each track holds a slot (reused after the track is deleted); each frame writes the positions
of the tracks seen into row `frame % W`. Memory: W x slots x 3 floats, with slots bounded by the
number of tracks alive at once.
"""

from __future__ import annotations

import numpy as np


class RecentPositions:
    def __init__(self, window: int, capacity: int = 64):
        self.window = int(window)
        self.ring = np.full((self.window, capacity, 3), np.nan)
        self.frames = np.full(self.window, -(10**12), np.int64)
        self.slot_track = np.full(capacity, -1, np.int64)  # which track holds each slot
        self._free: list[int] = list(range(capacity - 1, -1, -1))

    @property
    def capacity(self) -> int:
        return int(self.slot_track.size)

    def allocate(self, track_id: int) -> int:
        if not self._free:
            old = self.capacity
            self.ring = np.concatenate([self.ring, np.full((self.window, old, 3), np.nan)], axis=1)
            self.slot_track = np.concatenate([self.slot_track, np.full(old, -1, np.int64)])
            self._free = list(range(2 * old - 1, old - 1, -1))
        s = self._free.pop()
        self.slot_track[s] = track_id
        self.ring[:, s] = np.nan
        return s

    def release(self, slot: int) -> None:
        if 0 <= slot < self.capacity and self.slot_track[slot] >= 0:
            self.slot_track[slot] = -1
            self.ring[:, slot] = np.nan
            self._free.append(slot)

    def write(self, frame: int, slots: np.ndarray, positions: np.ndarray) -> None:
        r = frame % self.window
        self.frames[r] = frame
        self.ring[r] = np.nan
        ok = slots >= 0
        self.ring[r, slots[ok]] = positions[ok]

    def window_view(self) -> tuple[np.ndarray, np.ndarray]:
        """(W,) frame numbers and (W, slots, 3) positions, in ring order (not by time: the
        users need which rows are which frame, not their order). No copy."""
        return self.frames, self.ring
