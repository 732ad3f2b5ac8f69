"""The body fit's nearest-point kernel (qtm_live/kernels/nearest.py) against the numpy code
it replaced (pelvis/side._nearest), bit for bit: random frames, excluded points (all of them
included), NaN predictions, distances beyond the cap."""

from __future__ import annotations

import numpy as np

from qtm_live.kernels.nearest import nearest_capped


def reference_nearest(points, pred, cap_mm, exclude=None):
    """pelvis.side._nearest before the kernel (numpy)."""
    diff = pred.transpose(2, 0, 1)[..., None] - np.ascontiguousarray(points.T)[:, None, None, :]
    diff *= diff
    sq = diff[0] + diff[1] + diff[2]
    if exclude:
        sq[:, :, exclude] = np.inf
    return np.minimum(np.sqrt(np.minimum.reduce(sq, axis=2)), cap_mm)


def test_nearest_capped_matches_numpy():
    rng = np.random.default_rng(13)
    for trial in range(3000):
        n = int(rng.integers(1, 60))
        points = rng.normal(0, 600, (n, 3))
        h, k = 2, int(rng.integers(1, 14))
        pred = rng.normal(0, 600, (h, k, 3))
        if trial % 7 == 0:
            pred[int(rng.integers(0, h))] = np.nan  # a degenerate hypothesis
        exclude = sorted(set(rng.integers(0, n, int(rng.integers(0, 4))).tolist()))
        if trial % 50 == 0:
            exclude = list(range(n))
        cap = float(rng.choice([50.0, 150.0, 1e9]))
        want = reference_nearest(points, pred, cap, exclude)
        got = nearest_capped(points, pred, cap, np.array(exclude, np.int64))
        assert got.tobytes() == want.tobytes()
