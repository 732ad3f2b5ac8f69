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

Beside the votes the channel holds the geometry's per-frame chain (`chain`: what it labels a
frame with now, replaced when the geometry sizes the subject or switches calibration), so
the fuse stage can ask it for this frame's answer about an identity the votes do not cover
yet (a tracklet born this frame, the geometry's first frames): the one vote the geometry
itself adds at this frame, without waiting a frame for it.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class FrameLabeller(Protocol):
    """The geometry's per-frame chain (qtm_live.geometry.live.FrameChain): labels (n,) of one
    frame's usable points from that frame alone (and the pelvis stage's estimate on it)."""

    def label_frame(self, frame) -> np.ndarray: ...


def identity_keys(track_ids: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """One int64 key per point: 2 * track id where stitched, else 2 * trajectory id + 1."""
    track_ids = np.asarray(track_ids, dtype=np.int64)
    return np.where(track_ids >= 0, 2 * track_ids, 2 * np.asarray(ids, dtype=np.int64) + 1)


@dataclass(frozen=True, eq=False)
class VoteSnapshot:
    """The geometry's votes after frame `frame`: `votes[j]` (n_markers,) for identity
    `keys[j]`; a vote is one frame's answer, decayed with the vote half-life. Built on the
    geometry's side (off the latency path) with what the reader looks up each frame: the row
    of each identity and its best-voted label with that label's votes."""

    frame: int
    keys: np.ndarray  # (k,) int64, unique
    votes: np.ndarray  # (k + 1, n_markers) float32; the last row is zeros (unknown identities)
    rows: dict[int, int]  # identity -> row
    best: dict[int, tuple[int, float]]  # identity -> (best-voted label, its votes)
    strongest: float = 0.0  # the most votes any identity's best label has (0: none labelled yet)

    @classmethod
    def build(cls, frame: int, keys, votes) -> VoteSnapshot:
        keys = np.asarray(keys, dtype=np.int64).reshape(-1)
        votes = np.asarray(votes, dtype=np.float32)
        if votes.ndim != 2:  # a list of rows, or no rows at all (a frame with no usable point)
            votes = votes.reshape(len(keys), -1) if len(keys) else np.zeros((0, 0), np.float32)
        rows = {k: j for j, k in enumerate(keys.tolist())}  # a key given twice: its last row
        top = votes.argmax(axis=1).tolist() if votes.size else [-1] * len(keys)
        top_votes = votes.max(axis=1).tolist() if votes.size else [0.0] * len(keys)
        best = {k: (top[j], top_votes[j]) for k, j in rows.items()}
        padded = np.zeros((len(keys) + 1, votes.shape[1]), np.float32)
        padded[:-1] = votes
        keys.flags.writeable = False
        padded.flags.writeable = False
        return cls(int(frame), keys, padded, rows, best, max(top_votes, default=0.0))

    def lookup(self, keys, n_markers: int) -> np.ndarray:
        """(n, n_markers) votes of `keys`, zeros for identities the snapshot does not know."""
        unknown = len(self.votes) - 1
        get = self.rows.get
        rows = [get(k, unknown) for k in np.asarray(keys).tolist()]
        out = self.votes.take(rows, axis=0)
        if out.shape[1] != n_markers:  # another marker set's votes: as many columns as asked
            out = np.pad(out[:, :n_markers], ((0, 0), (0, max(0, n_markers - out.shape[1]))))
        return out


class GeometryVotes:
    """The channel: the geometry stage `publish`es a snapshot per frame, the fuse stage reads
    `at(frame, lag)`. Bounded: the last `history` snapshots are kept."""

    def __init__(self, history: int = 16):
        self._snaps: deque[VoteSnapshot] = deque(maxlen=history)
        self._lock = threading.Lock()
        self.chain: FrameLabeller | None = None  # the geometry's chain now (None: it has none)

    def set_chain(self, chain: FrameLabeller | None) -> None:
        """The geometry labels with `chain` from now on (one reference swap: no lock needed)."""
        self.chain = chain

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
