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

from dataclasses import dataclass

import numpy as np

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
    n = pos.shape[0]
    nf = n_features(k, five_input)
    out = np.zeros((n, nf), dtype=np.float32)
    if n == 0:
        return out
    pos = np.asarray(pos, dtype=np.float32)
    # squared distances coordinate by coordinate on (n, n) planes: numpy's broadcasting over
    # a trailing axis of length 3 is slow, and only the k nearest pairs need the vectors
    pt = np.ascontiguousarray(pos.T)
    d2 = np.zeros((n, n), dtype=np.float32)
    for c in range(3):
        dc = pt[c][None, :] - pt[c][:, None]
        dc *= dc
        d2 += dc
    np.fill_diagonal(d2, np.inf)
    m = min(k, n - 1)
    if m > 0:
        if m < n - 1:
            idx = np.argpartition(d2, m - 1, axis=1)[:, :m]
            order = np.argsort(np.take_along_axis(d2, idx, axis=1), axis=1)
            idx = np.take_along_axis(idx, order, axis=1)
        else:
            idx = np.argsort(d2, axis=1)[:, :m]
        r = pos[idx] - pos[:, None, :]  # (n, m, 3): p_j - p_i for the neighbours j of i
        r /= norm.pos_scale
        out[:, : 3 * m] = r.reshape(n, 3 * m)
        col = 3 * k
        if five_input:
            assert vel is not None and acc is not None
            out[:, col : col + m] = _rel_norm(vel, idx) / norm.vel_scale
            out[:, col + k : col + k + m] = _rel_norm(acc, idx) / norm.acc_scale
            col += 2 * k
        out[:, col : col + m] = 1.0
    own = (pos - np.asarray(norm.own_mean, dtype=np.float32)) / np.asarray(norm.own_scale, dtype=np.float32)
    out[:, -3:] = own
    return out


def _rel_norm(v: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """|v_j - v_i| for the neighbours j = idx[i] of every i: (n, m)."""
    d = v[idx] - v[:, None, :]
    return np.sqrt(np.einsum("ijk,ijk->ij", d, d))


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

    def update(self, keys: np.ndarray, pos: np.ndarray, frame_no: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        rows, new = self.slots.rows(keys)
        self._fit()
        pos = np.asarray(pos, dtype=np.float32)
        cont = (~new) & (self.last_frame[rows] == frame_no - 1)
        vel = np.zeros((len(keys), 3), dtype=np.float32)
        acc = np.zeros((len(keys), 3), dtype=np.float32)
        vel[cont] = (pos[cont] - self.last_pos[rows[cont]]) / dt
        both = cont & self.has_vel[rows]
        acc[both] = (vel[both] - self.last_vel[rows[both]]) / dt
        self.last_vel[rows] = vel
        self.has_vel[rows] = cont
        self.last_pos[rows] = pos
        self.last_frame[rows] = frame_no
        return vel, acc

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


def body_frame(spine: np.ndarray, lwaist: np.ndarray, rwaist: np.ndarray) -> np.ndarray:
    """World -> pelvis body frame (4x4 float64): origin at the waist midpoint, +y to the
    left waist, +x forward (away from SPINE, orthogonal to y), +z = x cross y (up in T-pose).

    Used to build training data and as a fallback when the frame carries pelvis points but
    no transform. Returns None-equivalent NaN matrix if the triangle is degenerate.
    """
    mid = 0.5 * (lwaist + rwaist)
    y = lwaist - rwaist
    ny = np.linalg.norm(y)
    fwd = mid - spine
    if ny < 1e-6:
        return np.full((4, 4), np.nan)
    y = y / ny
    x = fwd - np.dot(fwd, y) * y
    nx = np.linalg.norm(x)
    if nx < 1e-6:
        return np.full((4, 4), np.nan)
    x = x / nx
    r = np.empty((3, 3))  # rows: body axes in world coordinates
    r[0] = x
    r[1] = y
    # z = x cross y, written out: np.cross's argument handling costs more than the product
    # on one 3-vector (same products and differences, so the same bits)
    r[2, 0] = x[1] * y[2] - x[2] * y[1]
    r[2, 1] = x[2] * y[0] - x[0] * y[2]
    r[2, 2] = x[0] * y[1] - x[1] * y[0]
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = -r @ mid
    return t


def body_frames(spine: np.ndarray, lwaist: np.ndarray, rwaist: np.ndarray) -> np.ndarray:
    """Vectorised `body_frame` over (T, 3) inputs: (T, 4, 4), NaN where undefined."""
    mid = 0.5 * (lwaist + rwaist)
    y = lwaist - rwaist
    y = y / np.linalg.norm(y, axis=1, keepdims=True)
    fwd = mid - spine
    x = fwd - np.sum(fwd * y, axis=1, keepdims=True) * y
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    z = np.cross(x, y)
    r = np.stack([x, y, z], axis=1)
    t = np.zeros((len(spine), 4, 4))
    t[:, :3, :3] = r
    t[:, :3, 3] = -np.einsum("tij,tj->ti", r, mid)
    t[:, 3, 3] = 1.0
    return t


def apply_transform(t: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (..., 3) positions."""
    return (pos @ t[:3, :3].T + t[:3, 3]).astype(np.float32)
