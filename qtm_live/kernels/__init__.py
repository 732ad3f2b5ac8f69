"""Compiled kernels (numba, cached on disk) for the per-frame numeric work on small arrays.

A frame has tens of points; at that size numpy's per-call overhead, not the arithmetic, is
the cost, so these are plain loops compiled once. A kernel that replaced numpy code does
its float32 operations in the same order, and its test compares the two bit for bit
(tests/kernels/); the triangle frame (triangle.py) is tested against numbers worked out by
hand (tests/test_triangle_frame.py). Transcendental functions (tanh, log, exp) stay numpy
ufuncs over whole arrays (numba's libm versions differ from numpy's in the last bit), except
in the LSTM cell, whose tanh is a vectorised rational approximation (kernels/lstm.py: the
outputs match torch's LSTM to 1e-5, and the labels of the comparison takes are unchanged).

`warm_up()` compiles (first run on a machine, a few seconds) or loads (later runs, from
numba's cache next to the sources) every kernel, so the first live frame does not pay it.
"""

from __future__ import annotations

from qtm_live.kernels.evidence import assignment_gains, evidence_update
from qtm_live.kernels.features import knn_features
from qtm_live.kernels.geometry import chain_labels
from qtm_live.kernels.kinematics import kinematics_update
from qtm_live.kernels.lstm import lstm_cell, tanh32
from qtm_live.kernels.motion import abnormal_motion, motion_means
from qtm_live.kernels.nearest import nearest_capped
from qtm_live.kernels.outliers import far_outliers, pairwise_sum
from qtm_live.kernels.overlap import overlap_drops
from qtm_live.kernels.rigid import pair_screen
from qtm_live.kernels.static import stillness
from qtm_live.kernels.tables import merge_index, push_history, rows_of, touch_rows
from qtm_live.kernels.triangle import triangle_axes, world_to_frame
from qtm_live.kernels.triangles import passing_tests

__all__ = [
    "abnormal_motion",
    "assignment_gains",
    "chain_labels",
    "evidence_update",
    "far_outliers",
    "kinematics_update",
    "knn_features",
    "lstm_cell",
    "merge_index",
    "motion_means",
    "nearest_capped",
    "overlap_drops",
    "pair_screen",
    "pairwise_sum",
    "passing_tests",
    "push_history",
    "rows_of",
    "stillness",
    "tanh32",
    "touch_rows",
    "triangle_axes",
    "warm_up",
    "world_to_frame",
]


def warm_up() -> None:
    """Compile or load every kernel now (each on tiny inputs of its real types)."""
    from qtm_live.kernels import (
        evidence,
        features,
        geometry,
        kinematics,
        lstm,
        motion,
        nearest,
        outliers,
        overlap,
        rigid,
        static,
        tables,
        triangle,
        triangles,
    )

    evidence.warm_up()
    features.warm_up()
    geometry.warm_up()
    kinematics.warm_up()
    lstm.warm_up()
    motion.warm_up()
    nearest.warm_up()
    outliers.warm_up()
    overlap.warm_up()
    rigid.warm_up()
    static.warm_up()
    tables.warm_up()
    triangle.warm_up()
    triangles.warm_up()
