"""clean_outliers' kernel (qtm_live/kernels/outliers.py) against the numpy code it replaced,
bit for bit, on random frames: a body of markers, noise near it, far outliers (several at
once: masking), few long-lived points, both references; and its pairwise sum against
np.add.reduce."""

from __future__ import annotations

import numpy as np
import pytest

from qtm_live.kernels.outliers import far_outliers, pairwise_sum


def reference_far_outliers(pos32, old, from_body, min_points, n_sd, max_iter, min_distance):
    """CleanOutliers.step's test before the kernel (numpy)."""
    pos = pos32.astype(np.float64)
    enough_old = np.count_nonzero(old) >= min_points
    if from_body:
        base = pos[old] if enough_old else pos
        srt = np.sort(base, axis=0)
        k = srt.shape[0]
        ref = 0.5 * (srt[(k - 1) // 2] + srt[k // 2])
    else:
        ref = np.zeros(3)
    d = np.sqrt(((pos - ref) ** 2).sum(1))
    out = np.zeros(len(pos), bool)
    if not np.count_nonzero(d > min_distance):
        return out, d
    profile = old if enough_old else np.ones(len(pos), bool)
    for _ in range(max_iter):
        rest = d[profile & ~out]
        if rest.size < min_points:
            break
        mean = np.add.reduce(rest) / rest.size
        dev = rest - mean
        limit = mean + n_sd * np.sqrt(np.dot(dev, dev) / rest.size)
        new = ~out & (d > limit) & (d > min_distance)
        if not np.count_nonzero(new):
            break
        out |= new
        if not np.count_nonzero(new & profile):
            break
    return out, d


def test_pairwise_sum_is_numpys_add_reduce():
    rng = np.random.default_rng(1)
    for n in list(range(300)) + [1000, 4097]:
        a = rng.lognormal(7, 2, n)
        assert pairwise_sum(a) == np.add.reduce(a)


@pytest.mark.parametrize("from_body", [True, False])
def test_far_outliers_matches_numpy(from_body):
    rng = np.random.default_rng(2 + from_body)
    flagged = 0
    for _ in range(3000):
        n_body = int(rng.integers(0, 22))
        n_noise = int(rng.integers(0, 35))
        centre = rng.uniform(-10000, 10000, 3)
        body = centre + rng.normal(0, 500, (n_body, 3))
        noise = centre + rng.normal(0, 1000, (n_noise, 3))
        far = rng.random(n_noise) < 0.2
        noise[far] += rng.normal(0, 5000, (int(far.sum()), 3))
        pos = np.concatenate([body, noise]).astype(np.float32)
        if len(pos) == 0:
            continue
        old = np.concatenate([rng.random(n_body) < 0.9, rng.random(n_noise) < 0.2])
        args = (pos, old, from_body, int(rng.integers(3, 8)), 3.0, int(rng.integers(1, 6)), 1800.0)
        want = reference_far_outliers(*args)
        got = far_outliers(*args)
        assert (got[0] == want[0]).all()
        assert got[1].tobytes() == want[1].tobytes()
        flagged += int(want[0].any())
    assert flagged > 300  # the test flags often enough to mean something
