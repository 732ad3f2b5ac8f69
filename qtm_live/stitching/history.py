"""Per-trajectory state kept in parallel numpy arrays, looked up by trajectory id.

Cleaning stages, the tracker and the stitcher all need a little memory per trajectory id
(when it was first and last seen, how many frames it has, its last few positions). A dict of
small objects per id would put Python work on every point of every frame; instead the table
holds one row per id in sorted arrays and maps a frame's ids to rows with `np.searchsorted`.
Rows of ids not seen for `evict_after` frames are dropped, so memory is bounded by the
number of trajectories alive in a recent window, not by the stream's length.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from qtm_live.kernels.tables import merge_index, push_history, rows_of, touch_rows

if TYPE_CHECKING:
    from qtm_live.frame import Frame

_NO_FRAME = np.iinfo(np.int64).min // 2


class TrajectoryTable:
    """Rows of per-trajectory state, looked up by id.

    Columns always present: `ids`, `first` (frame number first seen), `last` (last seen),
    `count` (frames present); with history K > 0 also `hist` (K, 3) last K positions (index
    0 = newest) and `hist_frame` (K,) their frame numbers. Stages add their own columns with `add_column`.
    Storage grows by doubling and new ids take free rows at the end, so a frame with a new
    id costs a merge into the sorted index, not a copy of every column. `table[name]` is the
    column's whole storage, to be indexed by rows (rows from len(table) on are free).
    """

    def __init__(
        self, history: int = 4, evict_after: int = 200, evict_every: int = 25, capacity: int = 64
    ):
        self.history = int(history)
        self.evict_after = int(evict_after)
        self.evict_every = max(1, int(evict_every))
        self._specs: dict[str, tuple[Any, tuple[int, ...], Any]] = {}
        self._store: dict[str, np.ndarray] = {}
        self._m = 0
        self._cap = int(capacity)
        self._order = np.zeros(0, np.int64)  # rows sorted by id
        self._sorted_ids = np.zeros(0, np.int64)
        self._frames_since_evict = 0
        self._prev_ids: np.ndarray | None = None  # the last update's ids and rows (see update)
        self._prev_rows = np.zeros(0, np.int64)
        self._back = np.arange(self.history)  # 0, 1, .. K-1 frames back
        self.add_column("ids", np.int64, (), 0)
        self.add_column("first", np.int64, (), 0)
        self.add_column("last", np.int64, (), 0)
        self.add_column("count", np.int64, (), 0)
        if self.history:  # history=0: a table of counts and columns only (no positions kept)
            self.add_column("hist", np.float32, (self.history, 3), np.nan)
            self.add_column("hist_frame", np.int64, (self.history,), _NO_FRAME)

    @classmethod
    def forgetting_after(cls, seconds: float, rate: float, history: int = 0) -> TrajectoryTable:
        """A table that drops a trajectory unseen for `seconds` at `rate` Hz (the cleaning
        stages' `forget_after_s`); by default it keeps no positions."""
        return cls(history=history, evict_after=max(1, int(seconds * rate)))

    # -- columns ---------------------------------------------------------------------
    def add_column(self, name: str, dtype: Any, tail: tuple[int, ...], fill: Any) -> None:
        self._specs[name] = (dtype, tail, fill)
        self._store[name] = np.full((self._cap, *tail), fill, dtype=dtype)

    def __getitem__(self, name: str) -> np.ndarray:
        return self._store[name]

    def __len__(self) -> int:
        return self._m

    def _reindex(self) -> None:
        ids = self._store["ids"][: self._m]
        self._order = ids.argsort(kind="stable")
        self._sorted_ids = ids[self._order]

    # -- lookup ----------------------------------------------------------------------
    def rows_of(self, ids: np.ndarray) -> np.ndarray:
        """Row of each id, -1 where the id is unknown."""
        return rows_of(self._sorted_ids, self._order, np.asarray(ids, np.int64))[0]

    def _insert(self, new_ids: np.ndarray, frame_number: int) -> np.ndarray:
        """Append rows for `new_ids` (sorted, unique, unknown); returns their rows. Free rows
        already hold each column's fill (set at growth or eviction), so only ids and first
        are written, and the sorted index is merged, not re-sorted."""
        n_new = new_ids.size
        need = self._m + n_new
        if need > self._cap:
            cap = max(need, 2 * self._cap)
            for name, (dtype, tail, fill) in self._specs.items():
                grown = np.full((cap, *tail), fill, dtype=dtype)
                grown[: self._m] = self._store[name][: self._m]
                self._store[name] = grown
            self._cap = cap
        new_rows = np.arange(self._m, need)
        self._store["ids"][self._m : need] = new_ids
        self._store["first"][self._m : need] = frame_number
        self._m = need
        self._sorted_ids, self._order = merge_index(
            self._sorted_ids, self._order, new_ids, new_rows
        )
        return new_rows

    def evict(self, frame_number: int) -> np.ndarray:
        """Drop rows not seen for `evict_after` frames; returns the evicted ids."""
        keep = self._store["last"][: self._m] >= frame_number - self.evict_after
        gone = self._store["ids"][: self._m][~keep]
        if gone.size:
            k = int(keep.sum())
            for name, (_dtype, _tail, fill) in self._specs.items():
                arr = self._store[name]
                arr[:k] = arr[: self._m][keep]
                arr[k : self._m] = fill  # freed rows hold the fill again, ready for _insert
            self._m = k
            self._reindex()
            self._prev_ids = None  # rows moved
        return gone

    def update(
        self, frame_number: int, ids: np.ndarray, positions: np.ndarray | None = None
    ) -> np.ndarray:
        """Record that `ids` (unique, >= 0) were seen at `positions` in this frame (only a table
        with history keeps them: the others take None); returns their rows. Evicts stale rows
        every few frames first."""
        self._frames_since_evict += 1
        if self._frames_since_evict >= self.evict_every:
            self._frames_since_evict = 0
            self.evict(frame_number)
        prev = self._prev_ids
        if prev is not None and prev.shape == ids.shape and not np.count_nonzero(prev != ids):
            rows = self._prev_rows  # most frames: the same trajectories as the last update
        else:
            rows = self._lookup(ids, frame_number)
            self._prev_ids, self._prev_rows = ids.copy(), rows
        c = self._store
        if self.history:
            push_history(rows, positions, frame_number, c["hist"], c["hist_frame"])
        touch_rows(rows, frame_number, c["last"], c["count"])
        return rows

    def _lookup(self, ids: np.ndarray, frame_number: int) -> np.ndarray:
        """Rows of `ids`, inserting the unknown ones (read-only: it is reused while the
        table's rows do not move)."""
        rows, n_unknown = rows_of(self._sorted_ids, self._order, ids)
        if n_unknown:
            unknown = (rows < 0).nonzero()[0]
            if unknown.size > 1:
                unknown = unknown[ids[unknown].argsort()]  # ids are unique: a sort, not np.unique
            rows[unknown] = self._insert(ids[unknown], frame_number)
        rows.flags.writeable = False
        return rows

    def consecutive(self, rows: np.ndarray, frame_number: int) -> np.ndarray:
        """How many of the newest history samples of each row are on consecutive frames
        ending at `frame_number` (0..K)."""
        # History frames fall strictly from newest to oldest, so once sample j is older than
        # frame_number - j every later one is too: the matches are exactly the leading run.
        return np.add.reduce(
            self._store["hist_frame"].take(rows, axis=0) == frame_number - self._back, axis=1
        )


def with_removed(
    frame: Frame, stage: str, points: np.ndarray, flag: int, reasons: list[str]
) -> Frame:
    """`frame` with `flag` added to `points` (indices) and the stage's removal report (one
    reason per point) in `meta["removed"]`: what every cleaning stage returns."""
    flags = frame.flags.copy()
    flags[points] |= np.uint16(flag)
    flags.flags.writeable = False  # a fresh array nobody else holds: the frame need not copy it
    return frame.evolve(
        flags=flags, meta_update=removed_meta(frame.meta, stage, frame.ids[points], reasons)
    )


def removed_meta(
    frame_meta: Any, stage: str, ids: np.ndarray, reasons: list[str] | np.ndarray
) -> dict:
    """The `meta_update` that adds this stage's removal report to `meta["removed"]`
    (stage name -> list of (trajectory id, reason)), keeping other stages' entries."""
    removed = dict(frame_meta.get("removed", {}))
    removed[stage] = list(zip(np.asarray(ids).tolist(), list(reasons)))
    return {"removed": removed}
