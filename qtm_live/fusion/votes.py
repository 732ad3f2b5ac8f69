"""`GeometryVotes`: the geometry labeller's per-identity votes, handed to the fuse stage.

`label_geometry` runs after publishing (off the latency path, possibly in another thread), so
the stage that fuses its evidence into the published labels reads it a few frames late. After
each frame the geometry stage publishes a `VoteSnapshot` (its decayed votes for every identity
it saw in that frame); the fuse stage at frame t reads the newest snapshot of a frame at most
t - lag. Offline, where every frame's geometry step has run before the next frame, that is
exactly frame t - lag; live it is the same unless the geometry has fallen further behind, and
then older evidence is used (never newer: the published labels do not depend on timing when
the geometry keeps up).

An identity is a stitched track id where known, else the source trajectory id
(`identity_keys`, one formula for both stages). The channel keeps a few snapshots only and is
safe to write from one thread while another reads.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np


def identity_keys(track_ids: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """One int64 key per point: 2 * track id where stitched, else 2 * trajectory id + 1."""
    track_ids = np.asarray(track_ids, dtype=np.int64)
    return np.where(track_ids >= 0, 2 * track_ids, 2 * np.asarray(ids, dtype=np.int64) + 1)


@dataclass(frozen=True, eq=False)
class VoteSnapshot:
    """The geometry's votes after frame `frame`: `votes[j]` (n_markers,) for identity
    `keys[j]` (sorted, unique); a vote is one frame's answer, decayed with the vote half-life."""

    frame: int
    keys: np.ndarray  # (k,) int64, ascending
    votes: np.ndarray  # (k, n_markers) float32

    @classmethod
    def build(cls, frame: int, keys: np.ndarray, votes: np.ndarray) -> VoteSnapshot:
        keys = np.asarray(keys, dtype=np.int64)
        votes = np.asarray(votes, dtype=np.float32).reshape(len(keys), -1)
        order = np.argsort(keys, kind="stable")
        keys, votes = keys[order], votes[order]
        if len(keys) > 1 and (np.diff(keys) == 0).any():  # one row per identity: the last given
            last = np.append(np.diff(keys) != 0, True)
            keys, votes = keys[last], votes[last]
        keys.flags.writeable = False
        votes.flags.writeable = False
        return cls(int(frame), keys, votes)

    def lookup(self, keys: np.ndarray, n_markers: int) -> np.ndarray:
        """(n, n_markers) votes of `keys`, zeros for identities the snapshot does not know."""
        keys = np.asarray(keys, dtype=np.int64)
        out = np.zeros((len(keys), n_markers), dtype=np.float32)
        if not len(self.keys) or not len(keys):
            return out
        pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        hit = self.keys[pos] == keys
        out[hit] = self.votes[pos[hit], :n_markers]
        return out


class GeometryVotes:
    """The channel: the geometry stage `publish`es a snapshot per frame, the fuse stage reads
    `at(frame, lag)`. Bounded: the last `history` snapshots are kept."""

    def __init__(self, history: int = 16):
        self._snaps: deque[VoteSnapshot] = deque(maxlen=history)
        self._lock = threading.Lock()

    def publish(self, snap: VoteSnapshot) -> None:
        with self._lock:
            if self._snaps and snap.frame <= self._snaps[-1].frame:
                self._snaps.clear()  # numbers went back: a new stream, the old votes are void
            self._snaps.append(snap)

    def clear(self) -> None:
        with self._lock:
            self._snaps.clear()

    def at(self, frame: int, lag: int) -> VoteSnapshot | None:
        """The newest snapshot of a frame <= frame - lag (None if there is none)."""
        limit = frame - lag
        with self._lock:
            for snap in reversed(self._snaps):
                if snap.frame <= limit:
                    return snap
        return None

    def __len__(self) -> int:
        return len(self._snaps)
