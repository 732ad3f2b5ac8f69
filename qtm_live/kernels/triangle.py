"""The frame of a marker triangle (qtm_live.triangle_frame) as plain loops over triangles.

float64 throughout; sums of three products are taken left to right, as the float code and
numpy's reductions over a last axis of 3 took them. The `one_*` kernels take one triangle
(the live stages' case) and skip the batch's reshaping.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _axes(apex, left, right, min_len, out) -> None:
    """out (3, 3): the axes (columns x, y, z) of one triangle, all NaN when the waist line or
    the apex's offset from it is shorter than min_len (or NaN)."""
    sx, sy, sz = apex[0], apex[1], apex[2]
    lx, ly, lz = left[0], left[1], left[2]
    rx, ry, rz = right[0], right[1], right[2]
    yx, yy, yz = lx - rx, ly - ry, lz - rz
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    if not n >= min_len:
        out[:, :] = np.nan
        return
    yx, yy, yz = yx / n, yy / n, yz / n
    fx, fy, fz = 0.5 * (lx + rx) - sx, 0.5 * (ly + ry) - sy, 0.5 * (lz + rz) - sz
    d = fx * yx + fy * yy + fz * yz
    xx, xy, xz = fx - d * yx, fy - d * yy, fz - d * yz
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    if not n >= min_len:
        out[:, :] = np.nan
        return
    xx, xy, xz = xx / n, xy / n, xz / n
    out[0, 0], out[1, 0], out[2, 0] = xx, xy, xz
    out[0, 1], out[1, 1], out[2, 1] = yx, yy, yz
    out[0, 2] = xy * yz - xz * yy
    out[1, 2] = xz * yx - xx * yz
    out[2, 2] = xx * yy - xy * yx


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _transform(axes, o0, o1, o2, out) -> None:
    """out (4, 4): world -> the frame with these axes (3, 3) and origin (o0, o1, o2)."""
    for r in range(3):
        a0, a1, a2 = axes[0, r], axes[1, r], axes[2, r]
        out[r, 0], out[r, 1], out[r, 2] = a0, a1, a2
        out[r, 3] = -(a0 * o0 + a1 * o1 + a2 * o2)
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


@njit(cache=True, nogil=True, error_model="numpy")
def triangle_axes(apex, left, right, min_len, out) -> None:
    """out[i] (3, 3): the axes of triangle i of the (N, 3) corners."""
    for i in range(apex.shape[0]):
        _axes(apex[i], left[i], right[i], min_len, out[i])


@njit(cache=True, nogil=True, error_model="numpy")
def world_to_frame(axes, origin, out) -> None:
    """out[i] (4, 4): world -> frame i, rotation axes[i].T, translation -(axes[i].T @ origin[i])."""
    for i in range(axes.shape[0]):
        _transform(axes[i], origin[i, 0], origin[i, 1], origin[i, 2], out[i])


@njit(cache=True, nogil=True, error_model="numpy")
def waist_frames(apex, left, right, min_len, out) -> None:
    """out[i] (4, 4): world -> the frame of triangle i with its origin at the waist midpoint."""
    axes = np.empty((3, 3))
    for i in range(apex.shape[0]):
        _axes(apex[i], left[i], right[i], min_len, axes)
        m0 = 0.5 * (left[i, 0] + right[i, 0])
        m1 = 0.5 * (left[i, 1] + right[i, 1])
        m2 = 0.5 * (left[i, 2] + right[i, 2])
        _transform(axes, m0, m1, m2, out[i])


@njit(cache=True, nogil=True, error_model="numpy")
def one_triangle_axes(apex, left, right, min_len):
    """(3, 3) axes of one triangle given as three (3,) corners."""
    out = np.empty((3, 3))
    _axes(apex, left, right, min_len, out)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def one_world_to_frame(axes, origin):
    """(4, 4) world -> the frame with axes (3, 3) and origin (3,)."""
    out = np.empty((4, 4))
    _transform(axes, origin[0], origin[1], origin[2], out)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def one_waist_frame(apex, left, right, min_len):
    """(4, 4) `waist_frames` of one triangle given as three (3,) corners."""
    axes = np.empty((3, 3))
    _axes(apex, left, right, min_len, axes)
    out = np.empty((4, 4))
    m0, m1, m2 = 0.5 * (left[0] + right[0]), 0.5 * (left[1] + right[1]), 0.5 * (left[2] + right[2])
    _transform(axes, m0, m1, m2, out)
    return out


def warm_up() -> None:
    p, p1 = np.zeros((1, 3)), np.zeros(3)
    axes = np.empty((1, 3, 3))
    triangle_axes(p, p, p, 1e-6, axes)
    world_to_frame(axes, p, np.empty((1, 4, 4)))
    waist_frames(p, p, p, 1e-6, np.empty((1, 4, 4)))
    one_world_to_frame(one_triangle_axes(p1, p1, p1, 1e-6), p1)
    one_waist_frame(p1, p1, p1, 1e-6)
