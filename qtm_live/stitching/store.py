"""The tracks and the lookup from a frame's trajectory ids to their track ids.

Active tracklets live in a `TrajectoryTable` (column `track` = their track id, and their
last positions for velocity); tracks are plain records in a dict by track id. Lost tracks are
kept in insertion order, so predictions and assignments are deterministic.
"""

from __future__ import annotations

import numpy as np

from qtm_live.stitching.history import TrajectoryTable
from qtm_live.stitching.types import Track


class TrackStore:
    def __init__(self, evict_after: int, history: int = 5):
        self.table = TrajectoryTable(history=history, evict_after=evict_after)
        self.table.add_column("track", np.int64, (), -1)
        self.tracks: dict[int, Track] = {}
        self.lost: dict[int, Track] = {}  # track id -> track, while lost

    def add(self, track: Track) -> None:
        self.tracks[track.track_id] = track

    def mark_lost(self, track: Track) -> None:
        self.lost[track.track_id] = track

    def mark_found(self, track: Track) -> None:
        track.loss = None
        self.lost.pop(track.track_id, None)

    def delete(self, track_id: int) -> None:
        self.tracks.pop(track_id, None)
        self.lost.pop(track_id, None)

    def velocity(self, row: int, frame: int) -> np.ndarray:
        """mm per frame from the row's newest consecutive samples (zeros if only one)."""
        t = self.table
        k = int(t.consecutive(np.array([row]), frame)[0])
        if k < 2:
            return np.zeros(3)
        h = t["hist"][row].astype(np.float64)
        return (h[0] - h[k - 1]) / (k - 1)
