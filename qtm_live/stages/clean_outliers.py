"""Cleaning, step 4 (thesis 4.3.2.2, 4.3.2.4): far outliers from the per-frame norm profile.

In each frame the distance of every usable point from a reference is compared with the
frame's profile: beyond mean + `n_sd` SD (thesis: 3) is abnormal, and the test is repeated on
what remains until nothing more is found (the thesis's repetitive anomaly detection), at most
`max_iter` times. The thesis measures norms from the lab origin (`reference: origin`); the
default here measures them from the body (the median of the long-lived points, which are
mostly markers), so the test does not weaken as the swimmer travels down the pool. The
profile's mean and SD are taken over the long-lived points when there are enough of them:
with several far outliers in one frame, an SD taken over all points is inflated by them and
hides every one (masking). A point is flagged only if it is also farther than
`min_distance_mm` from the reference, a floor no marker of the body reaches (hands in
streamline are about 1.3 m from the pelvis).
Runs after clean_static: extraneous clusters hide far outliers from the SD rule (4.3.2.2).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from qtm_live.frame import Flag, Frame
from qtm_live.kernels.outliers import far_outliers
from qtm_live.stages.base import Stage, StageParams, register_stage
from qtm_live.stitching.history import TrajectoryTable, with_removed


class CleanOutliersParams(StageParams):
    n_sd: float = Field(default=3.0, gt=0, description="abnormal beyond mean + n_sd SD (thesis: 3)")
    max_iter: int = Field(
        default=5, ge=1, description="repeat the test on the rest (thesis 4.3.2.4)"
    )
    min_distance_mm: float = Field(
        default=1800.0, ge=0, description="never flag a point nearer the reference"
    )
    reference: Literal["body", "origin"] = Field(
        default="body", description="norms from the body or the lab origin"
    )
    min_age_frames: int = Field(
        default=10, ge=1, description="points this old define the body reference"
    )
    min_points: int = Field(
        default=5, ge=3, description="fewer usable points than this: test nothing"
    )
    forget_after_s: float = Field(default=2.0, gt=0)


@register_stage
class CleanOutliers(Stage):
    name = "clean_outliers"
    Params = CleanOutliersParams

    def reset(self) -> None:
        p: CleanOutliersParams = self.params  # type: ignore[assignment]
        self.table = TrajectoryTable.forgetting_after(p.forget_after_s, self.context.rate)

    def step(self, frame: Frame) -> Frame:
        p: CleanOutliersParams = self.params  # type: ignore[assignment]
        idx = frame.usable.nonzero()[0]
        if idx.size == 0:
            return frame
        ids = frame.ids[idx]
        age = np.zeros(idx.size, np.int64)
        has_id = ids >= 0
        if np.count_nonzero(has_id):
            rows = self.table.update(frame.number, ids[has_id])  # ages only: no positions kept
            age[has_id] = self.table["count"][rows]
        if idx.size < p.min_points:
            return frame
        out, d = far_outliers(
            frame.positions.take(idx, axis=0),
            age >= p.min_age_frames,  # long-lived points: mostly markers
            p.reference == "body",
            p.min_points,
            p.n_sd,
            p.max_iter,
            p.min_distance_mm,
        )
        if not np.count_nonzero(out):
            return frame
        flagged = idx[out]
        reasons = [f"{v / 1000:.2f} m from the {p.reference}" for v in d[out].tolist()]
        return with_removed(frame, self.name, flagged, Flag.FAR_OUTLIER, reasons)
