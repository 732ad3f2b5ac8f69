"""clean_overlap's kernel (qtm_live/kernels/overlap.py) against the numpy code it replaced on
random frames with clusters of coincident and near points (chains of close pairs, equal ages
and residuals, unknown residuals): the same points dropped, in the same order."""

from __future__ import annotations

import numpy as np

from qtm_live.kernels.overlap import overlap_drops


def reference_drops(pos32, residuals, age, min_d2):
    """CleanOverlap.step's test before the kernel (numpy)."""
    n = len(pos32)
    pos = pos32.astype(np.float64)
    pos -= pos.sum(0) / n
    sq = (pos * pos).sum(1)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (pos @ pos.T)
    close = d2 < min_d2
    close.ravel()[:: n + 1] = False
    involved = close.any(axis=1).nonzero()[0]
    if involved.size == 0:
        return np.zeros(0, np.int64)
    res = residuals.astype(np.float64)
    res = np.where(res >= 0, res, np.inf)
    order = involved[np.lexsort((involved, res[involved], -age[involved]))]
    kept = np.zeros(n, bool)
    drop = []
    for i in order:
        if np.count_nonzero(close[i] & kept):
            drop.append(i)
        else:
            kept[i] = True
    return np.asarray(drop, np.int64)


def test_overlap_drops_matches_numpy():
    rng = np.random.default_rng(5)
    dropped = 0
    for _ in range(4000):
        n = int(rng.integers(2, 60))
        pos = rng.uniform(-8000, 8000, 3) + rng.normal(0, 700, (n, 3))
        k = int(rng.integers(0, 6))  # near copies of some points, some chained
        for _ in range(k):
            j = int(rng.integers(0, n))
            i = int(rng.integers(0, n))
            pos[i] = pos[j] + rng.normal(0, rng.choice([0.0, 2.0, 4.0]), 3)
        pos32 = pos.astype(np.float32)
        residuals = rng.choice([-1.0, 0.5, 1.0, 1.5], n).astype(np.float32)
        age = rng.choice([1, 5, 40], n).astype(np.int64)
        want = reference_drops(pos32, residuals, age, 36.0)
        got = overlap_drops(pos32, residuals, age, 36.0)
        assert got.tolist() == want.tolist()
        dropped += int(want.size > 0)
    assert dropped > 1000
