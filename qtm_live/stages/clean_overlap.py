"""Cleaning, step 2 (thesis 4.3.1.3): two points closer than the smallest marker are one.

Any two usable points closer than `min_distance_mm` (6 mm; the smallest Qualisys marker is
6.5 mm) cannot both be markers. The better one is kept: the longer tracklet (more frames
seen under its trajectory id), then the lower residual; the other is flagged OVERLAP.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from qtm_live.frame import Flag, Frame
from qtm_live.kernels.overlap import overlap_drops
from qtm_live.stages.base import Stage, StageParams, register_stage
from qtm_live.stitching.history import TrajectoryTable, with_removed


class CleanOverlapParams(StageParams):
    min_distance_mm: float = Field(
        default=6.0, gt=0, description="closer than this = the same point"
    )
    forget_after_s: float = Field(
        default=2.0, gt=0, description="drop a trajectory's age after this long unseen"
    )


@register_stage
class CleanOverlap(Stage):
    name = "clean_overlap"
    Params = CleanOverlapParams

    def reset(self) -> None:
        p: CleanOverlapParams = self.params  # type: ignore[assignment]
        self.table = TrajectoryTable.forgetting_after(p.forget_after_s, self.context.rate)

    def step(self, frame: Frame) -> Frame:
        usable = frame.usable.nonzero()[0]
        ids = frame.ids[usable]
        has_id = ids >= 0
        age = np.zeros(usable.size, np.int64)
        if np.count_nonzero(has_id):
            rows = self.table.update(frame.number, ids[has_id])  # ages only: no positions kept
            age[has_id] = self.table["count"][rows]
        if usable.size < 2:
            return frame
        drop = overlap_drops(
            frame.positions.take(usable, axis=0),
            frame.residuals[usable],
            age,
            self.params.min_distance_mm**2,  # type: ignore[attr-defined]
        )
        if drop.size == 0:
            return frame
        reasons = [f"closer than {self.params.min_distance_mm:.1f} mm to a better point"] * len(
            drop
        )  # type: ignore[attr-defined]
        return with_removed(frame, self.name, usable[drop], Flag.OVERLAP, reasons)
