"""Features of the LSTM labeller: neighbour order, variants, causal kinematics."""

from __future__ import annotations

import numpy as np

from qtm_live.labeller.features import (
    KinematicsTracker,
    Normaliser,
    frame_features,
    n_features,
    track_kinematics,
)

NORM = Normaliser(
    pos_scale=1.0, vel_scale=1.0, acc_scale=1.0, own_mean=(0, 0, 0), own_scale=(1, 1, 1)
)


def test_neighbours_are_ordered_by_distance_and_padded():
    pos = np.array([[0, 0, 0], [10, 0, 0], [0, 3, 0], [0, 0, -50]], dtype=np.float32)
    f = frame_features(pos, None, None, k=5, norm=NORM, five_input=False)
    assert f.shape == (4, n_features(5, False))
    # point 0: nearest is point 2 (3 mm), then 1 (10 mm), then 3 (50 mm); two empty slots
    np.testing.assert_allclose(f[0, 0:3], [0, 3, 0])
    np.testing.assert_allclose(f[0, 3:6], [10, 0, 0])
    np.testing.assert_allclose(f[0, 6:9], [0, 0, -50])
    assert np.all(f[0, 9:15] == 0)
    presence = f[0, 15:20]
    np.testing.assert_array_equal(presence, [1, 1, 1, 0, 0])
    np.testing.assert_allclose(f[:, -3:], pos)  # own aligned position


def test_five_input_adds_relative_speed_and_acceleration():
    pos = np.array([[0, 0, 0], [100, 0, 0]], dtype=np.float32)
    vel = np.array([[0, 0, 0], [3, 4, 0]], dtype=np.float32)
    acc = np.array([[1, 0, 0], [1, 0, 0]], dtype=np.float32)
    f = frame_features(pos, vel, acc, k=2, norm=NORM, five_input=True)
    assert f.shape == (2, n_features(2, True))
    assert f[0, 6] == 5.0  # |v1 - v0|
    assert f[0, 8] == 0.0  # |a1 - a0|
    assert np.all(f[0, 10:12] == [1, 0])


def test_relative_part_is_translation_invariant():
    rng = np.random.default_rng(0)
    pos = rng.normal(0, 300, (25, 3)).astype(np.float32)
    a = frame_features(pos, None, None, 20, NORM, False)
    b = frame_features(pos + np.float32(1000.0), None, None, 20, NORM, False)
    np.testing.assert_allclose(a[:, :-3], b[:, :-3], atol=1e-3)
    assert not np.allclose(a[:, -3:], b[:, -3:])


def test_live_kinematics_match_offline_twin_including_gaps():
    rng = np.random.default_rng(1)
    pos = rng.normal(0, 100, (30, 4, 3)).astype(np.float32)
    pos[10:13, 1] = np.nan  # a gap restarts velocity and acceleration
    v_off, a_off = track_kinematics(pos, 100.0)
    kin = KinematicsTracker()
    for t in range(30):
        ok = ~np.isnan(pos[t, :, 0])
        keys = np.flatnonzero(ok)
        v, a = kin.update(keys, pos[t, ok], t, 0.01)
        np.testing.assert_allclose(v, v_off[t, ok], rtol=1e-4, atol=1e-2)
        np.testing.assert_allclose(a, a_off[t, ok], rtol=1e-4, atol=1.0)
