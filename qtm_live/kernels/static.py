"""clean_static's per-frame bookkeeping (stages/clean_static.py) as one loop: each point
still within the radius of its anchor, or moved (a new anchor, its still period starting
again, its static flag cleared), and how long it has been still.

float32 as the numpy code it replaced ((dx^2 + dy^2) + dz^2 of float32 differences against
the squared radius in float32), so the same decisions; tests/kernels/test_static_kernel.py
compares them with that numpy code.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def stillness(
    rows: np.ndarray,
    pos: np.ndarray,
    number: int,
    radius2: np.float32,
    static_frames: int,
    anchor: np.ndarray,
    still_since: np.ndarray,
    static: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """-> (frames still, stationary, static before this frame, whether any stationary point
    is not static yet); moved points get a new anchor (`anchor`, `still_since`, `static`
    updated). A NaN anchor (a new trajectory) counts as moved."""
    n = rows.shape[0]
    still_frames = np.empty(n, dtype=np.int64)
    stationary = np.empty(n, dtype=np.bool_)
    was_static = np.empty(n, dtype=np.bool_)
    candidates = False
    for i in range(n):
        r = rows[i]
        dx = pos[i, 0] - anchor[r, 0]
        dy = pos[i, 1] - anchor[r, 1]
        dz = pos[i, 2] - anchor[r, 2]
        if not (dx * dx + dy * dy + dz * dz <= radius2):
            anchor[r, 0], anchor[r, 1], anchor[r, 2] = pos[i, 0], pos[i, 1], pos[i, 2]
            still_since[r] = number
            static[r] = False
        still_frames[i] = number - still_since[r] + 1
        stationary[i] = still_frames[i] >= static_frames
        was_static[i] = static[r]
        candidates |= stationary[i] and not was_static[i]
    return still_frames, stationary, was_static, candidates


def warm_up() -> None:
    rows = np.zeros(1, np.int64)
    rows.flags.writeable = False  # as TrajectoryTable's rows are
    stillness(
        rows,
        np.zeros((1, 3), np.float32),
        1,
        np.float32(100.0),
        100,
        np.full((1, 3), np.nan, np.float32),
        np.zeros(1, np.int64),
        np.zeros(1, np.bool_),
    )
