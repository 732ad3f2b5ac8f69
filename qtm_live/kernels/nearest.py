"""The pelvis body fit's nearest-point search (pelvis/side._nearest) as plain loops: for each
predicted template marker the distance to the nearest frame point, capped.

The same float64 operations in the same order as the numpy code it replaced ((dx^2 + dy^2)
+ dz^2 of prediction minus point, the smallest of them, its square root, then the cap), so
the same bits; a NaN prediction (a degenerate triangle's axes) gives NaN, as numpy's
minimum did. tests/kernels/test_nearest_kernel.py compares them with that numpy code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def nearest_capped(
    points: np.ndarray, pred: np.ndarray, cap_mm: float, exclude: np.ndarray
) -> np.ndarray:
    """(h, k) distance from each predicted marker pred[h, k] to the nearest of `points`
    (n, 3) not at an index in `exclude`, at most `cap_mm`."""
    n = points.shape[0]
    skip = np.zeros(n, dtype=np.bool_)
    for e in exclude:
        skip[e] = True
    h, k = pred.shape[0], pred.shape[1]
    out = np.empty((h, k))
    for a in range(h):
        for b in range(k):
            px, py, pz = pred[a, b, 0], pred[a, b, 1], pred[a, b, 2]
            best = np.inf
            nan = False
            for i in range(n):
                if skip[i]:
                    continue
                dx = px - points[i, 0]
                dy = py - points[i, 1]
                dz = pz - points[i, 2]
                sq = dx * dx + dy * dy + dz * dz
                if sq < best:
                    best = sq
                elif math.isnan(sq):
                    nan = True
            if nan:
                out[a, b] = np.nan
            else:
                d = math.sqrt(best)
                out[a, b] = min(cap_mm, d)
    return out


def warm_up() -> None:
    nearest_capped(np.zeros((2, 3)), np.zeros((2, 3, 3)), 100.0, np.zeros(1, np.int64))
