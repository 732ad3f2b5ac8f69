"""clean_motion's per-frame numbers (stages/clean_motion.py) as plain loops: each trajectory's
running mean speed, acceleration and jerk, and the repeated SD test of its three profiles.

The same float64 operations in the same order as the numpy code they replaced, so the same
bits: the finite differences of float32 samples with coefficients 1, 2, 3 are exact in float64
whatever the order of the sum; squares summed x, y, z in order, as numpy sums a last axis of
3; sums over a frame's trajectories (an outer axis for numpy) added row after row.
tests/kernels/test_motion_kernel.py compares them with that numpy code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Backward differences of samples newest-first: velocity, acceleration, jerk.
_COEF = ((1.0, -1.0, 0.0, 0.0), (1.0, -2.0, 1.0, 0.0), (1.0, -3.0, 3.0, -1.0))


@njit(cache=True, nogil=True)
def motion_means(
    rows: np.ndarray,
    number: int,
    stride: int,
    scales: np.ndarray,
    floors: np.ndarray,
    fill_frames: int,
    hist: np.ndarray,
    hist_frame: np.ndarray,
    sums: np.ndarray,
    counts: np.ndarray,
    count: np.ndarray,
    abnormal: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Per row: the instantaneous |v|, |a|, |j| of its newest samples `stride` frames apart
    added to its running sums (`sums`, `counts` updated) -> (means (n, 3), NaN where none;
    young: below `fill_frames` frames; bad: flagged before; whether some young unflagged row
    has a mean above its floor, i.e. whether the SD test can flag anything)."""
    n = rows.shape[0]
    means = np.empty((n, 3), dtype=np.float64)
    young = np.empty(n, dtype=np.bool_)
    bad = np.empty(n, dtype=np.bool_)
    h = np.empty((4, 3), dtype=np.float64)
    test = False
    for i in range(n):
        r = rows[i]
        for j in range(4):
            for c in range(3):
                v = np.float64(hist[r, j * stride, c])
                h[j, c] = 0.0 if math.isnan(v) else v  # a missing sample: 0, see `have`
        young[i] = count[r] < fill_frames
        bad[i] = abnormal[r]
        for k in range(3):
            s2 = 0.0
            for c in range(3):
                d = (
                    _COEF[k][0] * h[0, c]
                    + _COEF[k][1] * h[1, c]
                    + _COEF[k][2] * h[2, c]
                    + _COEF[k][3] * h[3, c]
                )
                s2 += d * d
            # The derivative needs its oldest sample on the frame it should be.
            back = (k + 1) * stride
            have = hist_frame[r, back] == number - back
            inst = math.sqrt(s2) * scales[k] if have else 0.0
            sums[r, k] += inst
            if have:
                counts[r, k] += 1
            cnt = counts[r, k]
            means[i, k] = sums[r, k] / max(cnt, 1) if cnt else np.nan
            if young[i] and not bad[i] and means[i, k] > floors[k]:
                test = True
    return means, young, bad, test


@njit(cache=True, nogil=True)
def abnormal_motion(
    means: np.ndarray,
    established: np.ndarray,
    n_sd: float,
    max_iter: int,
    min_population: int,
    floors: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per row: abnormal in any of the three profiles (the repeated SD test, thesis 4.3.2.4),
    and the first profile it is abnormal in (-1 none). Each profile is taken over the
    established rows when there are `min_population` of them, else over all valid rows."""
    n = means.shape[0]
    valid = np.empty((n, 3), dtype=np.bool_)
    profile = np.empty((n, 3), dtype=np.bool_)
    flagged = np.zeros((n, 3), dtype=np.bool_)
    for k in range(3):
        n_base = 0
        for i in range(n):
            valid[i, k] = math.isfinite(means[i, k])
            if valid[i, k] and established[i]:
                n_base += 1
        for i in range(n):
            profile[i, k] = valid[i, k] and (established[i] or n_base < min_population)
    mu = np.zeros(3)
    sd = np.zeros(3)
    cnt = np.zeros(3, dtype=np.int64)
    for _ in range(max_iter):
        enough = False
        for k in range(3):
            c = 0
            total = 0.0
            for i in range(n):
                if profile[i, k] and not flagged[i, k]:
                    c += 1
                    total += means[i, k]
            cnt[k] = c
            enough |= c >= min_population
            mu[k] = total / max(c, 1)
        if not enough:
            break
        for k in range(3):
            sq = 0.0
            for i in range(n):
                if profile[i, k] and not flagged[i, k]:
                    dev = means[i, k] - mu[k]
                    sq += dev * dev
            sd[k] = math.sqrt(sq / max(cnt[k], 1))
        any_new = False
        profile_lost = False
        for k in range(3):
            if cnt[k] < min_population:
                continue
            limit = max(mu[k] + n_sd * sd[k], floors[k])
            for i in range(n):
                if valid[i, k] and not flagged[i, k] and means[i, k] > limit:
                    flagged[i, k] = True
                    any_new = True
                    profile_lost |= profile[i, k]
        if not any_new or not profile_lost:
            break  # nothing new, or the profile lost no member: the same limits again
    out = np.zeros(n, dtype=np.bool_)
    why = np.full(n, -1, dtype=np.int8)
    for i in range(n):
        for k in range(3):
            if flagged[i, k]:
                out[i] = True
                why[i] = k
                break
    return out, why


def warm_up() -> None:
    rows = np.zeros(1, np.int64)
    rows.flags.writeable = False  # as TrajectoryTable's rows are
    f3 = np.ones(3)
    means, young, _, _ = motion_means(
        rows,
        4,
        1,
        f3,
        f3,
        1,
        np.zeros((1, 4, 3), np.float32),
        np.zeros((1, 4), np.int64),
        np.zeros((1, 3)),
        np.zeros((1, 3), np.int64),
        np.zeros(1, np.int64),
        np.zeros(1, np.bool_),
    )
    abnormal_motion(means, ~young, 3.0, 3, 5, f3)
