"""clean_motion's kernels (qtm_live/kernels/motion.py) against the numpy code they replaced,
bit for bit, on random trajectory states: gaps in the history, missing samples (NaN), young
and old trajectories, outliers in each profile, strides 1 and 2."""

from __future__ import annotations

import numpy as np
import pytest

from qtm_live.kernels.motion import abnormal_motion, motion_means

_DIFFERENCES = np.array([[1.0, -1.0, 0.0, 0.0], [1.0, -2.0, 1.0, 0.0], [1.0, -3.0, 3.0, -1.0]])


def reference_means(
    rows, number, s, scales, floors, fill_frames, hist, hf, sums, counts, count, abn
):
    """CleanMotion.step's numbers before the kernel (numpy)."""
    h = hist.take(rows, axis=0)[:, ::s].astype(np.float64)
    np.copyto(h, 0.0, where=np.isnan(h))
    d = _DIFFERENCES @ h
    inst = np.sqrt(np.add.reduce(d * d, axis=-1)) * scales
    back = np.array([1, 2, 3]) * s
    have = hf.take(rows, axis=0)[:, back] == number - back
    inst *= have
    total = sums.take(rows, axis=0) + inst
    sums[rows] = total
    cnt = counts.take(rows, axis=0) + have
    counts[rows] = cnt
    means = total / np.maximum(cnt, 1)
    means[cnt == 0] = np.nan
    young = count[rows] < fill_frames
    bad = abn[rows]
    eligible = young & ~bad
    test = bool(np.count_nonzero(eligible) and np.count_nonzero(means[eligible] > floors))
    return means, young, bad, test


def reference_abnormal(means, established, n_sd, max_iter, min_population, floors):
    """CleanMotion._abnormal before the kernel (numpy)."""
    valid = np.isfinite(means)
    x = np.where(valid, means, 0.0)
    flagged = np.zeros(means.shape, bool)
    base = valid & established[:, None]
    profile = np.where((np.add.reduce(base, axis=0) >= min_population)[None, :], base, valid)
    for _ in range(max_iter):
        rest = profile & ~flagged
        cnt = np.add.reduce(rest, axis=0)
        if not np.count_nonzero(cnt >= min_population):
            break
        c = np.maximum(cnt, 1)
        mu = np.add.reduce(np.where(rest, x, 0.0), axis=0) / c
        sd = np.sqrt(np.add.reduce(np.where(rest, (x - mu) ** 2, 0.0), axis=0) / c)
        limit = np.maximum(mu + n_sd * sd, floors)
        new = valid & ~flagged & (x > limit) & (cnt >= min_population)
        if not np.count_nonzero(new):
            break
        flagged |= new
        if not np.count_nonzero(new & profile):
            break
    out = np.logical_or.reduce(flagged, axis=1)
    why = np.where(out, flagged.argmax(axis=1), -1).astype(np.int8)
    return out, why


def _state(rng, n_rows, stride):
    k = 3 * stride + 1
    number = 1000
    hist = rng.normal(0, 800, (n_rows + 5, k, 3)).astype(np.float32)
    hist[rng.random(hist.shape[:2]) < 0.05] = np.nan
    # Frames of the samples: consecutive, with a gap in some rows.
    hf = (
        number
        - np.arange(k)[None, :]
        - (rng.random((n_rows + 5, 1)) < 0.2) * rng.integers(1, 4, (n_rows + 5, 1))
    )
    sums = rng.random((n_rows + 5, 3)) * np.array([1e4, 1e6, 1e8])
    counts = rng.integers(0, 40, (n_rows + 5, 3))
    count = rng.integers(1, 80, n_rows + 5)
    abn = rng.random(n_rows + 5) < 0.1
    rows = rng.permutation(n_rows + 5)[:n_rows]
    return (
        rows,
        number,
        hist,
        hf.astype(np.int64),
        sums,
        counts.astype(np.int64),
        count.astype(np.int64),
        abn,
    )


@pytest.mark.parametrize("stride", [1, 2])
def test_motion_means_matches_numpy(stride):
    rng = np.random.default_rng(stride)
    scales = np.array([100.0, 1e4, 1e6]) / stride ** np.arange(1, 4)
    floors = np.array([6000.0, 1.5e5, 3.0e7])
    tests_seen = set()
    for trial in range(300):
        n = int(rng.integers(1, 60))
        rows, number, hist, hf, sums, counts, count, abn = _state(rng, n, stride)
        s2, c2 = sums.copy(), counts.copy()
        want = reference_means(
            rows, number, stride, scales, floors, 30, hist, hf, s2, c2, count, abn
        )
        got = motion_means(
            rows, number, stride, scales, floors, 30, hist, hf, sums, counts, count, abn
        )
        np.testing.assert_array_equal(got[0], want[0])  # NaN where NaN, else the same bits
        assert got[0].tobytes() == want[0].tobytes()
        assert (got[1] == want[1]).all() and (got[2] == want[2]).all() and got[3] == want[3]
        assert sums.tobytes() == s2.tobytes() and (counts == c2).all()
        tests_seen.add(want[3])
    assert tests_seen == {True, False}  # both outcomes were exercised


def test_abnormal_motion_matches_numpy():
    rng = np.random.default_rng(7)
    floors = np.array([6000.0, 1.5e5, 3.0e7])
    flagged_any = 0
    for trial in range(2000):
        n = int(rng.integers(1, 60))
        means = rng.lognormal(0, 0.5, (n, 3)) * floors * rng.choice([0.2, 0.5], (1, 3))
        outliers = rng.random((n, 3)) < 0.08
        means[outliers] *= rng.uniform(3, 30, outliers.sum())
        means[rng.random((n, 3)) < 0.05] = np.nan
        if trial % 5 == 0 and n > 2:
            means[1] = means[0]  # ties
        established = rng.random(n) < rng.uniform(0, 1)
        args = (means, established, 3.0, int(rng.integers(1, 5)), int(rng.integers(3, 8)), floors)
        want = reference_abnormal(*args)
        got = abnormal_motion(*args)
        assert (got[0] == want[0]).all() and (got[1] == want[1]).all()
        flagged_any += int(want[0].any())
    assert flagged_any > 100  # the test flags often enough to mean something
