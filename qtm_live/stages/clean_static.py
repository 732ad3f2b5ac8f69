"""Cleaning, step 3 (thesis 4.3.2.1, 5.3.5.2): extraneous static markers.

Extraneous markers belong to stationary objects (the L-frame on the pool floor, a lane rope
fitting): always visible, never moving. The thesis finds them offline by clustering sorted
norm differences over the whole take. Live, two pieces of evidence are kept per trajectory:

- stationarity: how long the point has stayed within `static_radius_mm` of where its current
  still period began (an anchor; O(1) per point, no window buffer);
- separation: while the body moves, a still point is extraneous if no moving point is within
  `min_separation_mm`, or if it sits in a sorted-norm cluster (gaps beyond mean + 3 SD of the
  sorted norm differences, as in the thesis) made only of still points. After
  `long_static_s` of stillness while the body moves, stillness alone is enough.

"The body moves" means at least `moving_fraction` of the long-lived unflagged trajectories
moved during the last `static_s`: a whole body at rest (before the start) flags nothing. The
check runs every frame, so a flagged point that moves is unflagged at once. Flagged points get
STATIC and are still published as unlabelled.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from qtm_live.frame import Flag, Frame
from qtm_live.kernels.static import stillness
from qtm_live.stages.base import Stage, StageParams, register_stage
from qtm_live.stitching.history import TrajectoryTable, with_removed


class CleanStaticParams(StageParams):
    static_radius_mm: float = Field(
        default=10.0, gt=0, description="still = stays within this of its anchor"
    )
    static_s: float = Field(
        default=1.0, gt=0, description="stillness needed before a separated point is flagged"
    )
    long_static_s: float = Field(
        default=5.0, gt=0, description="stillness that alone flags a point while the body moves"
    )
    min_separation_mm: float = Field(
        default=600.0, gt=0, description="no moving point nearer than this = separated"
    )
    norm_gap_sd: float = Field(
        default=3.0, gt=0, description="sorted-norm gap threshold in SD (thesis: 3)"
    )
    moving_fraction: float = Field(
        default=0.5, ge=0, le=1, description="share of long-lived points that must move"
    )
    min_moving: int = Field(default=3, ge=1, description="and at least this many")
    min_age_frames: int = Field(
        default=10, ge=1, description="a trajectory counts for 'the body moves' from this age"
    )
    forget_after_s: float = Field(
        default=2.0, gt=0, description="drop a trajectory's state after this long unseen"
    )


def norm_gap_clusters(norms: np.ndarray, n_sd: float) -> np.ndarray:
    """Cluster index per point from the sorted-norm-difference rule (thesis 4.3.2.1): sort the
    norms, and cut wherever the difference to the previous norm is beyond mean + n_sd SD."""
    n = norms.size
    if n < 3:
        return np.zeros(n, np.int64)
    order = norms.argsort(kind="stable")
    diffs = np.diff(norms[order])
    sd = diffs.std()
    cut = diffs > diffs.mean() + n_sd * sd if sd > 0 else np.zeros(diffs.size, bool)
    cluster_sorted = np.concatenate([[0], np.cumsum(cut)])
    out = np.empty(n, np.int64)
    out[order] = cluster_sorted
    return out


@register_stage
class CleanStatic(Stage):
    name = "clean_static"
    Params = CleanStaticParams

    def reset(self) -> None:
        p: CleanStaticParams = self.params  # type: ignore[assignment]
        rate = self.context.rate
        self.table = TrajectoryTable.forgetting_after(p.forget_after_s, rate)
        self.table.add_column("anchor", np.float32, (3,), np.nan)
        self.table.add_column("still_since", np.int64, (), 0)
        self.table.add_column("static", np.bool_, (), False)
        self._static_frames = max(1, round(p.static_s * rate))
        self._long_frames = max(1, round(p.long_static_s * rate))

    def step(self, frame: Frame) -> Frame:
        p: CleanStaticParams = self.params  # type: ignore[assignment]
        number = frame.number
        idx = (frame.usable & (frame.ids >= 0)).nonzero()[0]
        if idx.size == 0:
            return frame
        pos = frame.positions.take(idx, axis=0)
        t = self.table
        rows = t.update(number, frame.ids[idx])  # ages and stillness: no positions kept
        still_frames, stationary, was_static, any_candidate = stillness(
            rows,
            pos,
            number,
            np.float32(p.static_radius_mm**2),
            self._static_frames,
            t["anchor"],
            t["still_since"],
            t["static"],
        )
        if any_candidate:  # a point stationary long enough, not flagged yet
            candidates = stationary & ~was_static
            long_lived = t["count"][rows] >= p.min_age_frames
            moving = long_lived & ~stationary
            n_moving = int(moving.sum())
            n_long = int((long_lived & ~was_static).sum())
            body_moves = n_moving >= max(p.min_moving, p.moving_fraction * n_long)
            if body_moves:
                cand = candidates.nonzero()[0]
                d2 = ((pos[cand, None, :] - pos[None, moving, :]) ** 2).sum(-1)
                far = d2.min(axis=1) > p.min_separation_mm**2
                norms = np.sqrt((pos.astype(np.float64) ** 2).sum(1))
                clusters = norm_gap_clusters(norms, p.norm_gap_sd)
                # A cluster is "still" when none of its members is a moving point.
                moving_clusters = np.unique(clusters[moving])
                still_cluster = ~np.isin(clusters[cand], moving_clusters)
                long_still = still_frames[cand] >= self._long_frames
                newly = cand[far | still_cluster | long_still]
                t["static"][rows[newly]] = True
        static = t["static"][rows]
        if not np.count_nonzero(static):
            return frame
        flagged = idx[static]
        secs = (still_frames[static] / self.context.rate).round(1)
        reasons = [f"still {s:.1f} s away from the moving body" for s in secs.tolist()]
        return with_removed(frame, self.name, flagged, Flag.STATIC, reasons)
