"""Cleaning, step 5 (thesis 4.3.2.3-4.3.2.4): short-lived points that move abnormally.

Near outliers survive the norm test because they sit close to the body; they betray
themselves by moving in a way no body part can. Each trajectory keeps running means of its
speed, acceleration and jerk magnitudes (finite differences of its last four consecutive
positions); in every frame the trajectories whose mean is beyond mean + `n_sd` SD of the
frame's established trajectories (those past the fill guard; all of them when there are too
few; repeated on the rest, as in 4.3.2.4) and beyond a biomechanical floor are abnormal.
Taking the profile over the established trajectories matters: among n points one outlier can
never be more than (n - 1) / sqrt(n) SD from their mean, under 3 SD for n <= 10.

The fill-level guard (4.3.2.3): a passive marker's short tracklet can look like noise, so only
trajectories with a fill level below `fill_level` (thesis: 1 %) may be flagged. Live, fill
level is measured against a reference window of `fill_window_s` (default 30 s, so 1 % = 30
frames at 100 Hz): a trajectory older than that is never flagged for motion. A flag is sticky
for the rest of that trajectory: an outlier does not become a marker by living longer.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from qtm_live.frame import Flag, Frame
from qtm_live.kernels.motion import abnormal_motion, motion_means
from qtm_live.stages.base import Stage, StageParams, register_stage
from qtm_live.stitching.history import TrajectoryTable, with_removed

_NAMES = ("velocity", "acceleration", "jerk")
_REASONS = tuple(f"abnormal {name}" for name in _NAMES)


class CleanMotionParams(StageParams):
    n_sd: float = Field(default=3.0, gt=0, description="abnormal beyond mean + n_sd SD (thesis: 3)")
    max_iter: int = Field(default=3, ge=1, description="repeat on the rest (thesis 4.3.2.4)")
    fill_level: float = Field(
        default=0.01, gt=0, le=1, description="only trajectories below this fill may be flagged"
    )
    fill_window_s: float = Field(
        default=30.0, gt=0, description="fill level is measured against this window"
    )
    min_speed_mm_s: float = Field(
        default=6000.0, ge=0, description="floor: mean speed a body marker never has"
    )
    min_accel_mm_s2: float = Field(
        default=1.5e5, ge=0, description="floor: mean |acceleration| (150 m/s^2)"
    )
    min_jerk_mm_s3: float = Field(default=3.0e7, ge=0, description="floor: mean |jerk|")
    min_population: int = Field(default=5, ge=3, description="need this many trajectories to judge")
    forget_after_s: float = Field(default=2.0, gt=0)


@register_stage
class CleanMotion(Stage):
    name = "clean_motion"
    Params = CleanMotionParams

    def reset(self) -> None:
        p: CleanMotionParams = self.params  # type: ignore[assignment]
        rate = self.context.rate
        # Derivatives are taken over a fixed ~10 ms step whatever the rate: finite differences
        # of measurement jitter grow with rate^k (k = 1, 2, 3), so at 200 Hz single-frame
        # jerk of a still marker would already reach the floors.
        self._stride = max(1, round(rate / 100.0))
        self.table = TrajectoryTable.forgetting_after(
            p.forget_after_s, rate, history=3 * self._stride + 1
        )
        self.table.add_column("sums", np.float64, (3,), 0.0)
        self.table.add_column("counts", np.int64, (3,), 0)
        self.table.add_column("abnormal", np.bool_, (), False)
        self.table.add_column("why", np.int8, (), -1)
        self._fill_frames = max(1, round(p.fill_level * p.fill_window_s * rate))
        self._floors = np.array([p.min_speed_mm_s, p.min_accel_mm_s2, p.min_jerk_mm_s3])
        inv = rate / self._stride  # 1 / dt of the differences
        self._scales = np.array([inv, inv**2, inv**3])

    def step(self, frame: Frame) -> Frame:
        number = frame.number
        idx = (frame.usable & (frame.ids >= 0)).nonzero()[0]
        if idx.size == 0:
            return frame
        t = self.table
        rows = t.update(number, frame.ids[idx], frame.positions.take(idx, axis=0))
        means, young, bad, test = motion_means(
            rows,
            number,
            self._stride,
            self._scales,
            self._floors,
            self._fill_frames,
            t["hist"],
            t["hist_frame"],
            t["sums"],
            t["counts"],
            t["count"],
            t["abnormal"],
        )
        # A trajectory is flagged only above the floors: test the profile only when one is.
        if test:
            p: CleanMotionParams = self.params  # type: ignore[assignment]
            newly, why = abnormal_motion(
                means, ~young, p.n_sd, p.max_iter, p.min_population, self._floors
            )
            newly &= young & ~bad
            if np.count_nonzero(newly):
                t["abnormal"][rows[newly]] = True
                t["why"][rows[newly]] = why[newly]
                bad = bad | newly
        if not np.count_nonzero(bad):
            return frame
        flagged = idx[bad]
        reasons = [_REASONS[w] for w in t["why"][rows[bad]].tolist()]
        return with_removed(frame, self.name, flagged, Flag.ABNORMAL_MOTION, reasons)
