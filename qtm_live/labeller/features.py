"""Per-track, per-frame input of the LSTM (thesis 5.3.5.7, made causal).

For every point i of a frame (in the aligned body frame), the k nearest other points are
ordered by their distance to i *in this frame* (the offline method orders by mean distance
over a window, which needs the future). Per neighbour: the relative position (3 inputs) and,
for the 5-input variant, the magnitudes of the relative velocity and acceleration. A presence
bit per neighbour slot says whether the slot is filled (fewer than k+1 points in the frame),
and the point's own aligned position is appended: after pelvis alignment it is the strongest
single cue of which marker a point is. Features are scaled by training statistics
(`Normaliser`), so the network sees inputs of order one.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from qtm_live.kernels.features import knn_features
from qtm_live.kernels.kinematics import kinematics_update
from qtm_live.labeller.slots import Slots


def n_features(k: int, five_input: bool) -> int:
    """Length of one frame's feature vector."""
    per = 5 if five_input else 3
    return k * per + k + 3


@dataclass
class Normaliser:
    """Scales of the inputs, measured on the training data (stored in the checkpoint)."""

    pos_scale: float = 500.0  # mm: mean |relative position| component
    vel_scale: float = 500.0  # mm/s: mean relative speed
    acc_scale: float = 5000.0  # mm/s^2: mean relative acceleration
    own_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)  # mm, own aligned position
    own_scale: tuple[float, float, float] = (300.0, 300.0, 500.0)

    def as_dict(self) -> dict:
        return {
            "pos_scale": float(self.pos_scale),
            "vel_scale": float(self.vel_scale),
            "acc_scale": float(self.acc_scale),
            "own_mean": [float(v) for v in self.own_mean],
            "own_scale": [float(v) for v in self.own_scale],
        }

    @classmethod
    def from_dict(cls, d: dict) -> Normaliser:
        return cls(
            pos_scale=float(d["pos_scale"]),
            vel_scale=float(d["vel_scale"]),
            acc_scale=float(d["acc_scale"]),
            own_mean=tuple(float(v) for v in d["own_mean"]),  # type: ignore[arg-type]
            own_scale=tuple(float(v) for v in d["own_scale"]),  # type: ignore[arg-type]
        )


def frame_features(
    pos: np.ndarray,
    vel: np.ndarray | None,
    acc: np.ndarray | None,
    k: int,
    norm: Normaliser,
    five_input: bool,
) -> np.ndarray:
    """Features of every point of one frame: (n, n_features(k, five_input)) float32.

    pos (n, 3) aligned positions in mm; vel, acc (n, 3) per-point velocity (mm/s) and
    acceleration (mm/s^2) in the aligned frame (ignored by the 3-input variant).
    """
    pos = np.ascontiguousarray(pos, dtype=np.float32)
    if five_input:
        assert vel is not None and acc is not None
        vel = np.ascontiguousarray(vel, dtype=np.float32)
        acc = np.ascontiguousarray(acc, dtype=np.float32)
    else:
        vel = acc = pos  # not read by the kernel
    scales, mean, scale = _scaling(
        (norm.pos_scale, norm.vel_scale, norm.acc_scale),
        tuple(norm.own_mean),
        tuple(norm.own_scale),
    )
    return knn_features(pos, vel, acc, k, five_input, scales, mean, scale)


@functools.lru_cache(maxsize=8)
def _scaling(
    scales: tuple[float, ...], mean: tuple[float, ...], scale: tuple[float, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The normaliser's scales as float32 arrays (numpy divides a float32 array by a Python
    float in float32, so the kernel divides by these), made once per value."""
    return tuple(np.asarray(v, dtype=np.float32) for v in (scales, mean, scale))  # type: ignore[return-value]


class KinematicsTracker:
    """Causal per-track velocity and acceleration by finite differences (the stage feeds world
    positions: the magnitudes of relative velocity and acceleration do not depend on the frame).

    A track seen for the first time (or after a gap) has zero velocity and acceleration,
    exactly as the training windows are built (`dataset.track_kinematics`).
    """

    def __init__(self) -> None:
        self.slots = Slots()
        cap = self.slots.capacity
        self.last_pos = np.zeros((cap, 3), dtype=np.float32)
        self.last_vel = np.zeros((cap, 3), dtype=np.float32)
        self.has_vel = np.zeros(cap, dtype=bool)
        self.last_frame = np.full(cap, -10, dtype=np.int64)

    def _fit(self) -> None:
        cap, n = self.slots.capacity, len(self.last_frame)
        if cap > n:
            self.last_pos = np.concatenate([self.last_pos, np.zeros((cap - n, 3), np.float32)])
            self.last_vel = np.concatenate([self.last_vel, np.zeros((cap - n, 3), np.float32)])
            self.has_vel = np.concatenate([self.has_vel, np.zeros(cap - n, bool)])
            self.last_frame = np.concatenate([self.last_frame, np.full(cap - n, -10, np.int64)])

    def update(
        self, keys: np.ndarray, pos: np.ndarray, frame_no: int, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        rows, new = self.slots.rows(keys)
        self._fit()
        return kinematics_update(
            rows,
            new,
            np.ascontiguousarray(pos, dtype=np.float32),
            frame_no,
            np.float32(dt),  # numpy divided float32 by a Python float in float32
            self.last_pos,
            self.last_vel,
            self.has_vel,
            self.last_frame,
        )

    def forget(self, keys) -> None:
        for r in self.slots.release(keys):
            self.last_frame[r] = -10
            self.has_vel[r] = False


def track_kinematics(pos: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Offline twin of `KinematicsTracker` for a whole take: pos (T, n, 3) with NaN where absent.

    Velocity at t needs samples t and t-1; acceleration needs t, t-1, t-2 (zero otherwise).
    """
    dt = 1.0 / rate
    v = np.zeros_like(pos)
    a = np.zeros_like(pos)
    if pos.shape[0] > 1:
        d = (pos[1:] - pos[:-1]) / dt
        v[1:] = np.nan_to_num(d, nan=0.0)
        ok_v = ~np.isnan(d[..., 0])
        if pos.shape[0] > 2:
            dd = (d[1:] - d[:-1]) / dt
            ok = ok_v[1:] & ok_v[:-1]
            a[2:] = np.where(ok[..., None], np.nan_to_num(dd, nan=0.0), 0.0)
    return v.astype(np.float32), a.astype(np.float32)
