"""Masked mean and standard deviation over axis 0, number for number what np.nanmean and
np.nanstd give, without their per-call cost (argument checks, a copy, a NaN mask, warnings:
about 20 us a call, several calls a frame on the pelvis stage's hot path).

The operations are numpy's own (nanfunctions: zero where masked, sum over the axis, divide by
the count; for the SD subtract the mean, zero where masked, square, sum, divide, square root),
in the same order on arrays of the same shape, so the results are bitwise the same; the
pelvis golden check and tests/pelvis/test_pelvis_fast.py compare them.
"""

from __future__ import annotations

import numpy as np


def masked_mean0(values: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """np.nanmean(np.where(seen, values, nan), axis=0); NaN where nothing is seen."""
    arr = np.where(seen, values, 0.0)
    cnt = np.add.reduce(seen, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sum(arr, axis=0) / cnt


def masked_std0(values: np.ndarray, seen: np.ndarray, cnt: np.ndarray | None = None) -> np.ndarray:
    """np.nanstd(np.where(seen, values, nan), axis=0); NaN where nothing is seen. `seen` may
    be broadcast against `values` (e.g. (F, m, 1) for (F, m, 3)); `cnt`, the count of seen
    along axis 0 in the shape that broadcasts against the result, when the caller has it."""
    arr = np.where(seen, values, 0.0)
    if cnt is None:
        cnt = np.add.reduce(np.broadcast_to(seen, values.shape), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        avg = np.add.reduce(arr, axis=0) / cnt
        dev = np.where(seen, arr - avg, 0.0)
        return np.sqrt(np.add.reduce(dev * dev, axis=0) / cnt)


# Sums over a last axis of 3 (x, y, z): numpy adds the three in order, (x + y) + z, whatever the
# strides, so writing the sum out over the coordinate planes gives the same numbers. It is much
# cheaper: a reduction over an axis of 3 runs its inner loop once per output element.
def dot3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """np.sum(u * v, axis=-1) for (..., 3) arrays."""
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross(a, b) for broadcastable (..., 3) arrays: the same products, in its order."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def norm3(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm(v, axis=-1) for a (..., 3) array."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def dist3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.linalg.norm(a - b, axis=-1) for broadcastable (..., 3) arrays, without making a - b."""
    dx = a[..., 0] - b[..., 0]
    dy = a[..., 1] - b[..., 1]
    dz = a[..., 2] - b[..., 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)


def mean_last(x: np.ndarray) -> np.ndarray:
    """x.mean(axis=-1): np.mean is add.reduce divided by the count, without its wrapper."""
    return np.add.reduce(x, axis=-1) / x.shape[-1]
