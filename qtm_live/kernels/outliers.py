"""clean_outliers' per-frame test (stages/clean_outliers.py) as plain loops: each usable
point's distance from the body (the median of the long-lived points) and the repeated
mean + n SD test of thesis 4.3.2.4.

The same float64 operations in the same order as the numpy code it replaced, so the same
bits: squares summed x, y, z in order (numpy's sum over a last axis of 3), the mean by
numpy's pairwise summation (`pairwise_sum`, as np.add.reduce adds a 1-D array), the sum of
squared deviations by np.dot (numba calls the same BLAS routine numpy does).
tests/kernels/test_outliers_kernel.py compares them with that numpy code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def pairwise_sum(a: np.ndarray) -> float:
    """np.add.reduce of a 1-D float64 array, bit for bit: numpy sums blocks of up to 128
    with eight interleaved partial sums, and halves longer arrays."""
    n = a.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    if n <= 128:
        r = a[:8].copy()
        i = 8
        while i < n - (n % 8):
            for j in range(8):
                r[j] += a[i + j]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        while i < n:
            res += a[i]
            i += 1
        return res
    half = n // 2
    half -= half % 8
    return pairwise_sum(a[:half]) + pairwise_sum(a[half:])


@njit(cache=True, nogil=True)
def far_outliers(
    pos: np.ndarray,
    old: np.ndarray,
    from_body: bool,
    min_points: int,
    n_sd: float,
    max_iter: int,
    min_distance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(far outlier per point, distance per point) for the usable points `pos` (m, 3); `old`:
    the long-lived ones, whose median is the body and whose distances the profile, when
    there are `min_points` of them. Nothing is flagged when no point is beyond
    `min_distance` (the distances are still returned)."""
    m = pos.shape[0]
    n_old = 0
    for i in range(m):
        n_old += old[i]
    enough_old = n_old >= min_points
    ref = np.zeros(3)
    if from_body:
        k = n_old if enough_old else m
        col = np.empty(k)
        for c in range(3):
            j = 0
            for i in range(m):
                if old[i] or not enough_old:
                    col[j] = np.float64(pos[i, c])
                    j += 1
            col.sort()
            ref[c] = 0.5 * (col[(k - 1) // 2] + col[k // 2])
    d = np.empty(m)
    beyond = False
    for i in range(m):
        dx = np.float64(pos[i, 0]) - ref[0]
        dy = np.float64(pos[i, 1]) - ref[1]
        dz = np.float64(pos[i, 2]) - ref[2]
        d[i] = math.sqrt(dx * dx + dy * dy + dz * dz)
        beyond |= d[i] > min_distance
    out = np.zeros(m, dtype=np.bool_)
    if not beyond:
        return out, d
    rest = np.empty(m)
    for _ in range(max_iter):
        n = 0
        for i in range(m):
            if (old[i] or not enough_old) and not out[i]:
                rest[n] = d[i]
                n += 1
        if n < min_points:
            break
        mean = pairwise_sum(rest[:n]) / n
        dev = rest[:n] - mean
        limit = mean + n_sd * math.sqrt(np.dot(dev, dev) / n)
        new = False
        profile_lost = False
        for i in range(m):
            if not out[i] and d[i] > limit and d[i] > min_distance:
                out[i] = True
                new = True
                profile_lost |= old[i] or not enough_old
        if not new or not profile_lost:
            break  # nothing new, or the profile lost no member: the same limit again
    return out, d


def warm_up() -> None:
    pos = np.zeros((5, 3), np.float32)
    far_outliers(pos, np.ones(5, np.bool_), True, 5, 3.0, 5, 1800.0)
    pairwise_sum(np.zeros(9))
