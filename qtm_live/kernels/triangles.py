"""The pelvis candidates' shape tests (pelvis/candidates._passing, thesis algorithm 4 step 3)
as one loop over the triangles: angle SDs, the isosceles test, the table 4-2 comparison with
the reference, the tight match of a short history, and each triangle's cost.

The same float64 operations in the same order as the numpy code it replaced (differences,
absolute values, comparisons, the cost summed left to right; a NaN min or max stays NaN, as
numpy's minimum and maximum), so the same triangles pass with the same costs.
tests/kernels/test_triangles_kernel.py compares them with that numpy code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _min(a: float, b: float) -> float:
    if math.isnan(a) or math.isnan(b):
        return np.nan
    return min(a, b)


@njit(cache=True, nogil=True)
def _max(a: float, b: float) -> float:
    if math.isnan(a) or math.isnan(b):
        return np.nan
    return max(a, b)


@njit(cache=True, nogil=True)
def passing_tests(
    ang_mean: np.ndarray,
    ang_sd: np.ndarray,
    sides: np.ndarray,
    size: np.ndarray,
    n_common: np.ndarray,
    spine: np.ndarray,
    reference: np.ndarray,
    tolerances: np.ndarray,
    spine_dominant: bool,
    min_common: int,
    fast: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(passes, cost) per triangle with the spine at vertex spine[t].
    reference: spine-waist and waist lengths, spine and mean waist angle; tolerances: angle
    SD, side, waist angle, spine angle; fast: empty (no short cut), or its side and angle
    tolerances and the reference's shorter and longer spine-waist length and waist angle."""
    sw, ww, m_sp, m_w = reference[0], reference[1], reference[2], reference[3]
    sd_angle, side, waist, spine_angle = tolerances[0], tolerances[1], tolerances[2], tolerances[3]
    n = ang_mean.shape[0]
    good = np.empty(n, dtype=np.bool_)
    cost = np.empty(n)
    for t in range(n):
        s = spine[t]
        w1 = 1 if s == 0 else 0  # the two other vertices, in order
        w2 = 1 if s == 2 else 2
        th_sp, th_w1, th_w2 = ang_mean[t, s], ang_mean[t, w1], ang_mean[t, w2]
        d1, d2, dw = sides[t, s, 0], sides[t, s, 1], sides[t, s, 2]
        k = size[t, s]
        sw_k, ww_k = sw * k, ww * k
        ok = ang_sd[t, 0] < sd_angle and ang_sd[t, 1] < sd_angle and ang_sd[t, 2] < sd_angle
        iso = abs(d1 - d2) < side and abs(th_w1 - th_w2) < waist
        if spine_dominant:
            ok = ok and th_sp > th_w1 + th_w2
        ok = ok and abs(th_sp - m_sp) < spine_angle
        ok = ok and abs(th_w1 - m_w) < waist and abs(th_w2 - m_w) < waist
        ok = ok and abs(d1 - sw_k) < side and abs(d2 - sw_k) < side and abs(dw - ww_k) < side
        tight = False
        if fast.shape[0]:
            f_side, f_angle, lo_ref, hi_ref, w_lo_ref, w_hi_ref = (
                fast[0],
                fast[1],
                fast[2],
                fast[3],
                fast[4],
                fast[5],
            )
            tight = (
                abs(_min(d1, d2) - lo_ref * k) < f_side
                and abs(_max(d1, d2) - hi_ref * k) < f_side
                and abs(dw - ww_k) < f_side
                and abs(th_sp - m_sp) < f_angle
                and abs(_min(th_w1, th_w2) - w_lo_ref) < f_angle
                and abs(_max(th_w1, th_w2) - w_hi_ref) < f_angle
            )
        good[t] = ok and (tight if n_common[t] < min_common else (iso or tight))
        cost[t] = (
            (abs(d1 - sw_k) + abs(d2 - sw_k) + abs(dw - ww_k)) / side
            + abs(th_sp - m_sp) / spine_angle
            + (abs(th_w1 - m_w) + abs(th_w2 - m_w)) / waist
        )
    return good, cost


def warm_up() -> None:
    z = np.zeros((1, 3))
    passing_tests(
        z,
        z,
        np.zeros((1, 3, 3)),
        z,
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
        np.ones(4),
        np.ones(4),
        False,
        10,
        np.zeros(0),
    )
