"""The frame of a marker triangle (the pelvis SPINE / LWAIST / RWAIST), the one place it is made.

Axes (columns of a 3x3, world coordinates): y from the right to the left waist, x from the apex
(SPINE) towards the waist midpoint made perpendicular to y (forward), z = x cross y (up in the
marker set's T-pose; the triangle's normal, opposite to cross(LWAIST - SPINE, RWAIST - SPINE)).
A triangle whose waist line, or whose apex's offset from it, is shorter than `MIN_LENGTH`
(collinear or coincident points, or NaN input) has no frame: all its axes are NaN.

Transforms are 4x4 float64 matrices mapping world to frame coordinates (p_frame = T @ [p, 1]).
The loops are compiled (qtm_live/kernels/triangle.py): the live stages make one triangle's frame
several times a frame, where numpy's per-call cost would be most of the time.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from qtm_live.kernels import triangle as _k

MIN_LENGTH = 1e-6  # in the input's unit (mm): shorter sides make no frame


def _corners(*points: ArrayLike) -> list[np.ndarray]:
    return [np.asarray(p, dtype=np.float64) for p in points]


def _batch(arrays: list[np.ndarray]) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """The common (..., 3) shape of the corners and each as a C-contiguous (N, 3) array."""
    if any(a.shape != arrays[0].shape for a in arrays):
        arrays = np.broadcast_arrays(*arrays)
    shape = arrays[0].shape
    if shape[-1:] != (3,):
        raise ValueError(f"triangle corners must be (..., 3) positions, not shape {shape}")
    return shape[:-1], [np.ascontiguousarray(a).reshape(-1, 3) for a in arrays]


def _per_triangle(one, many, tail: tuple[int, int], apex, left, right) -> np.ndarray:
    """`one(a, l, r, MIN_LENGTH)` for a single triangle, else `many` over the batch into a
    (..., *tail) array."""
    a, lt, rt = corners = _corners(apex, left, right)
    if a.shape == lt.shape == rt.shape == (3,):
        return one(a, lt, rt, MIN_LENGTH)
    lead, (a, lt, rt) = _batch(corners)
    out = np.empty((*lead, *tail))
    many(a, lt, rt, MIN_LENGTH, out.reshape(-1, *tail))
    return out


def triangle_axes(apex: ArrayLike, left: ArrayLike, right: ArrayLike) -> np.ndarray:
    """(..., 3, 3) axes (columns x, y, z) of the triangle(s) with corners (..., 3); NaN where
    degenerate (see the module docstring)."""
    return _per_triangle(_k.one_triangle_axes, _k.triangle_axes, (3, 3), apex, left, right)


def world_to_frame(axes: ArrayLike, origin: ArrayLike) -> np.ndarray:
    """(..., 4, 4) transform from world to the frame with these axes (..., 3, 3) (columns,
    orthonormal) and origin (..., 3)."""
    axes = np.asarray(axes, dtype=np.float64)
    o = np.asarray(origin, dtype=np.float64)
    if axes.shape == (3, 3) and o.shape == (3,):
        return _k.one_world_to_frame(axes, o)
    lead = axes.shape[:-2]
    o = np.ascontiguousarray(np.broadcast_to(o, (*lead, 3))).reshape(-1, 3)
    out = np.empty((*lead, 4, 4))
    _k.world_to_frame(np.ascontiguousarray(axes).reshape(-1, 3, 3), o, out.reshape(-1, 4, 4))
    return out


def waist_frame(apex: ArrayLike, left: ArrayLike, right: ArrayLike) -> np.ndarray:
    """(..., 4, 4) world -> the triangle's frame with its origin at the waist midpoint (the
    frame the LSTM labeller sees its points in); NaN where the triangle is degenerate."""
    return _per_triangle(_k.one_waist_frame, _k.waist_frames, (4, 4), apex, left, right)


def apply(t: np.ndarray, points: ArrayLike) -> np.ndarray:
    """(n, 3) float64 points in the frame of transform t (4, 4); points (n, 3) in the world."""
    return np.asarray(points) @ t[:3, :3].T + t[:3, 3]
