"""clean_overlap's per-frame test (stages/clean_overlap.py) as plain loops: the pairs of
usable points closer than the smallest marker, and which of each close group to drop.

The same float64 operations in the same order as the numpy code it replaced, so the same
pairs: points centred on their mean (columns summed row after row, as numpy reduces an outer
axis), squared distances by the expansion |a|^2 + |b|^2 - 2 a.b with the dot products by
np.dot (numba calls the same BLAS routine numpy's matmul does). Best first: the longest
tracklet, then the lowest residual (unknown: last), then the lowest index.
tests/kernels/test_overlap_kernel.py compares them with that numpy code.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _before(i: int, j: int, age: np.ndarray, res: np.ndarray) -> bool:
    """Whether point i ranks before point j (the better one to keep)."""
    if age[i] != age[j]:
        return age[i] > age[j]
    if res[i] != res[j]:
        return res[i] < res[j]
    return i < j


@njit(cache=True, nogil=True)
def overlap_drops(
    pos32: np.ndarray, residuals: np.ndarray, age: np.ndarray, min_d2: float
) -> np.ndarray:
    """Indices (into the usable points `pos32`, best-ranked first) of the points to drop: each
    closer than sqrt(min_d2) to a better point that is kept."""
    n = pos32.shape[0]
    pos = np.empty((n, 3))
    mean = np.zeros(3)
    for i in range(n):
        for c in range(3):
            pos[i, c] = np.float64(pos32[i, c])
            mean[c] += pos[i, c]
    for c in range(3):
        mean[c] /= n
    for i in range(n):
        for c in range(3):
            pos[i, c] -= mean[c]
    sq = np.empty(n)
    for i in range(n):
        sq[i] = pos[i, 0] * pos[i, 0] + pos[i, 1] * pos[i, 1] + pos[i, 2] * pos[i, 2]
    gram = np.dot(pos, pos.T)
    close = np.zeros((n, n), dtype=np.bool_)
    involved = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        for j in range(n):
            if i != j and sq[i] + sq[j] - 2.0 * gram[i, j] < min_d2:
                close[i, j] = True
                involved[i] = True
    order = np.flatnonzero(involved)
    if order.size == 0:
        return order
    res = np.empty(n)
    for i in range(n):
        r = np.float64(residuals[i])
        res[i] = r if r >= 0 else np.inf
    for a in range(1, order.size):  # insertion sort: a few points in close pairs
        x = order[a]
        b = a - 1
        while b >= 0 and _before(x, order[b], age, res):
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = x
    kept = np.zeros(n, dtype=np.bool_)
    drop = np.zeros(order.size, dtype=np.bool_)
    for a in range(order.size):
        i = order[a]
        for j in range(n):
            if close[i, j] and kept[j]:
                drop[a] = True
                break
        if not drop[a]:
            kept[i] = True
    return order[drop]


def warm_up() -> None:
    pos = np.zeros((3, 3), np.float32)
    overlap_drops(pos, np.zeros(3, np.float32), np.zeros(3, np.int64), 36.0)
