"""clean_static's kernel (qtm_live/kernels/static.py) against the numpy code it replaced on
random trajectory states (new trajectories with no anchor, points just inside and outside
the radius, static and not): the same outputs and the same state after."""

from __future__ import annotations

import numpy as np

from qtm_live.kernels.static import stillness


def reference_stillness(rows, pos, number, radius2, static_frames, anchor_all, since, static):
    """CleanStatic.step's bookkeeping before the kernel (numpy)."""
    anchor = anchor_all.take(rows, axis=0)
    moved = ~(((pos - anchor) ** 2).sum(1) <= radius2)
    if np.count_nonzero(moved):
        r = rows[moved]
        anchor_all[r] = pos[moved]
        since[r] = number
        static[r] = False
    still_frames = number - since[rows] + 1
    stationary = still_frames >= static_frames
    was_static = static[rows]
    return still_frames, stationary, was_static, bool(np.count_nonzero(stationary & ~was_static))


def test_stillness_matches_numpy():
    rng = np.random.default_rng(9)
    seen = set()
    for _ in range(3000):
        m = int(rng.integers(1, 60))
        cap = m + 8
        anchor = rng.normal(0, 1000, (cap, 3)).astype(np.float32)
        anchor[rng.random(cap) < 0.1] = np.nan
        rows = rng.permutation(cap)[:m]
        step = rng.choice([0.0, 5.0, 5.7735, 10.0], (m, 1)) * rng.choice([-1, 1], (m, 3))
        pos = (anchor[rows] + step).astype(np.float32)
        since = rng.integers(800, 1000, cap).astype(np.int64)
        static = rng.random(cap) < 0.3
        a2, s2, st2 = anchor.copy(), since.copy(), static.copy()
        args = (1000, np.float32(100.0), 100)
        want = reference_stillness(rows, pos, *args, a2, s2, st2)
        got = stillness(rows, pos, *args, anchor, since, static)
        for g, w in zip(got[:3], want[:3]):
            assert (g == w).all()
        assert got[3] == want[3]
        assert anchor.tobytes() == a2.tobytes()
        assert (since == s2).all() and (static == st2).all()
        seen.add(want[3])
    assert seen == {True, False}
