"""A frame's update of a TrajectoryTable (stitching.history.TrajectoryTable.update) as a few
loops: the rows of the frame's ids by binary search in the sorted index, the new ids merged
into it, and each seen row's position history shifted by one (newest at 0), its `last` frame
and `count`. Only comparisons, copies and integer arithmetic: the same rows and values the
numpy searchsorted, argsort, gathers and puts gave (ids in the index are unique, so a merge
and a sort order them alike).

Rows are unique (a frame's ids are), so the order of the writes does not matter.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def rows_of(sorted_ids: np.ndarray, order: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, int]:
    """Row of each id (-1 where unknown) by binary search, and how many are unknown."""
    m = sorted_ids.shape[0]
    rows = np.full(ids.shape[0], -1, dtype=np.int64)
    unknown = 0
    for i in range(ids.shape[0]):
        lo, hi = 0, m
        x = ids[i]
        while lo < hi:
            mid = (lo + hi) // 2
            if sorted_ids[mid] < x:
                lo = mid + 1
            else:
                hi = mid
        if lo < m and sorted_ids[lo] == x:
            rows[i] = order[lo]
        else:
            unknown += 1
    return rows, unknown


@njit(cache=True, nogil=True)
def merge_index(
    sorted_ids: np.ndarray, order: np.ndarray, new_ids: np.ndarray, new_rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The sorted index with `new_ids` (sorted, unique, not in it) at `new_rows` merged in."""
    m, k = sorted_ids.shape[0], new_ids.shape[0]
    ids_out = np.empty(m + k, dtype=np.int64)
    order_out = np.empty(m + k, dtype=np.int64)
    i = j = 0
    for o in range(m + k):
        if j >= k or (i < m and sorted_ids[i] < new_ids[j]):
            ids_out[o], order_out[o] = sorted_ids[i], order[i]
            i += 1
        else:
            ids_out[o], order_out[o] = new_ids[j], new_rows[j]
            j += 1
    return ids_out, order_out


@njit(cache=True, nogil=True)
def touch_rows(rows: np.ndarray, frame_number: int, last: np.ndarray, count: np.ndarray) -> None:
    """The rows were seen in frame `frame_number`."""
    for i in range(rows.shape[0]):
        r = rows[i]
        last[r] = frame_number
        count[r] += 1


@njit(cache=True, nogil=True)
def push_history(
    rows: np.ndarray,
    positions: np.ndarray,
    frame_number: int,
    hist: np.ndarray,
    hist_frame: np.ndarray,
) -> None:
    """Shift each row's (K, 3) history and its frame numbers one back; `positions` (n, 3) of
    frame `frame_number` become the newest."""
    k = hist.shape[1]
    for i in range(rows.shape[0]):
        r = rows[i]
        for j in range(k - 1, 0, -1):
            hist[r, j, 0] = hist[r, j - 1, 0]
            hist[r, j, 1] = hist[r, j - 1, 1]
            hist[r, j, 2] = hist[r, j - 1, 2]
            hist_frame[r, j] = hist_frame[r, j - 1]
        hist[r, 0, 0] = positions[i, 0]
        hist[r, 0, 1] = positions[i, 1]
        hist[r, 0, 2] = positions[i, 2]
        hist_frame[r, 0] = frame_number


def warm_up() -> None:
    rows = np.zeros(1, np.int64)
    rows.flags.writeable = False  # as TrajectoryTable's rows are
    ids = np.zeros(1, np.int64)
    rows_of(ids, ids, ids)
    merge_index(ids, ids, np.ones(1, np.int64), np.ones(1, np.int64))
    touch_rows(rows, 1, np.zeros(1, np.int64), np.zeros(1, np.int64))
    push_history(
        rows,
        np.zeros((1, 3), np.float32),
        1,
        np.zeros((1, 4, 3), np.float32),
        np.zeros((1, 4), np.int64),
    )
