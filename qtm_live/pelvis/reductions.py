"""Masked mean and standard deviation over axis 0, number for number what np.nanmean and
np.nanstd give, without their per-call cost (argument checks, a copy, a NaN mask, warnings:
about 20 us a call, several calls a frame on the pelvis stage's hot path).

The operations are numpy's own (nanfunctions: zero where masked, sum over the axis, divide by
the count; for the SD subtract the mean, zero where masked, square, sum, divide, square root),
in the same order on arrays of the same shape, so the results are bitwise the same; the
pelvis golden check and tests/test_pelvis_fast.py compare them.
"""

from __future__ import annotations

import numpy as np


def masked_mean0(values: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """np.nanmean(np.where(seen, values, nan), axis=0); NaN where nothing is seen."""
    arr = np.where(seen, values, 0.0)
    cnt = np.count_nonzero(seen, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sum(arr, axis=0) / cnt


def masked_std0(values: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """np.nanstd(np.where(seen, values, nan), axis=0); NaN where nothing is seen."""
    arr = np.where(seen, values, 0.0)
    cnt = np.count_nonzero(seen, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        avg = np.sum(arr, axis=0) / cnt
        dev = np.where(seen, arr - avg, 0.0)
        return np.sqrt(np.sum(dev * dev, axis=0) / cnt)
