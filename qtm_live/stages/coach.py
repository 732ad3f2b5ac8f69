"""`coach`: detect each pass of the swimmer through the volume and report its coaching figures.

Output only, at the end of the pipeline (after gapfill): the frame's points are not changed.
Per frame it copies the positions of the few labelled markers the figures need
(qtm_live.coaching.ROLES) into a buffer preallocated for the longest pass, and feeds the pass
detector (qtm_live/coaching/passes.py has the rule). When a pass starts the frame carries a
`SessionEvent("pass_started")`; when it ends, the pass's figures are computed once from the
buffer (qtm_live/coaching/figures.py) and the frame carries `SessionEvent("pass", end_frame,
{figures...})`. A pass still open when the take ends is reported by `end_take()`.

The figures take 10-15 ms, more than a frame's budget: in a pipeline that runs work after
publishing (`Pipeline.after_publish`, the live runtime's after-publish thread) they are
computed there, from a copy of the pass's samples, and the event comes with a later frame
(its `frame` still the pass's end frame); otherwise here, on the frame that ended the pass.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np
from pydantic import Field

from qtm_live.coaching.figures import PELVIS_ROLES, ROLES, PassSamples, pass_figures
from qtm_live.coaching.passes import PassDetector, PassEnded, PassRule, PassStarted
from qtm_live.frame import Frame
from qtm_live.session import SessionEvent, with_events
from qtm_live.stages.base import Stage, StageParams, register_stage


class CoachParams(StageParams):
    enter_s: float = Field(
        default=0.3, gt=0, description="pelvis seen in every frame this long: a pass starts"
    )
    leave_s: float = Field(
        default=0.5, gt=0, description="pelvis lost for longer than this: the pass ends"
    )
    min_pass_s: float = Field(
        default=2.0, gt=0, description="shorter passes are dropped (about one stroke cycle)"
    )
    max_pass_s: float = Field(
        default=60.0, gt=0, le=600, description="a longer pass is cut here (bounded buffer)"
    )
    min_pelvis_markers: int = Field(
        default=2, ge=1, le=3, description="labelled pelvis markers that count as 'pelvis seen'"
    )


@register_stage
class Coach(Stage):
    name = "coach"
    Params = CoachParams
    pipeline: Any = None  # the Pipeline it runs in (bind_pipeline), None standalone

    def reset(self) -> None:
        p: CoachParams = self.params  # type: ignore[assignment]
        rate = self.context.rate
        self.rule = PassRule.from_seconds(rate, p.enter_s, p.leave_s, p.min_pass_s, p.max_pass_s)
        self.detector = PassDetector(self.rule)
        index = self.context.markerset.index
        m = self.context.markerset.n_markers
        # label -> slot in ROLES (-1: not needed), indexed by the int16 label's bits as uint16
        # (one lookup, no clipping: -1 is 65535, and every other value has an entry).
        self._slot = np.full(2**16, -1, np.int8)
        for k, role in enumerate(ROLES):
            if role in index and index[role] < m:
                self._slot[index[role]] = k
        self._row = np.full((len(ROLES), 3), np.nan, np.float32)
        self._buf = np.full((self.rule.max_frames, len(ROLES), 3), np.nan, np.float32)
        self._buf_start: int | None = None  # first frame of what the buffer holds
        self._used = 0  # rows written since the buffer was last cleared
        self.passes = 0  # passes reported in this stream

    def bind_pipeline(self, pipeline) -> None:
        """The pipeline this stage runs in: its pass figures may be computed after publishing."""
        self.pipeline = pipeline

    def step(self, frame: Frame) -> Frame:
        row = self._roles_of(frame)
        seen = int(np.count_nonzero(np.isfinite(row[:PELVIS_ROLES, 0])))
        changes = self.detector.update(frame.number, seen >= self.params.min_pelvis_markers)  # type: ignore[attr-defined]
        events = [self._event(c) for c in changes]
        self._buffer(frame.number, row)
        events = [e for e in events if e is not None]
        return with_events(frame, *events) if events else frame

    def end_take(self) -> list[SessionEvent]:
        """The take ended: report the pass in progress (if long enough); state starts over."""
        # (computed here: the caller publishes them now, before a next take's frames)
        events = [self._event(c, defer=False) for c in self.detector.end_take()]
        self.reset()
        return [e for e in events if e is not None]

    # -- parts -----------------------------------------------------------------------------
    def _roles_of(self, frame: Frame) -> np.ndarray:
        """(len(ROLES), 3) positions of the needed labelled markers in this frame, NaN unseen
        (measured or bridged by gapfill; a label given twice: the last point)."""
        slot = self._slot[frame.labels.view(np.uint16)]
        keep = slot >= 0
        row = self._row
        row.fill(np.nan)
        row[slot[keep]] = frame.positions[keep]
        return row

    def _buffer(self, number: int, row: np.ndarray) -> None:
        det = self.detector
        if not det.collecting:
            self._clear()
            return
        if self._buf_start != det.start:  # a new candidate pass: forget the old one's rows
            self._clear()
            self._buf_start = det.start
        k = number - det.start
        if k < self._buf.shape[0]:
            self._buf[k] = row
            self._used = max(self._used, k + 1)

    def _clear(self) -> None:
        if self._used:
            self._buf[: self._used] = np.nan
            self._used = 0
        self._buf_start = None

    def _event(self, change: PassStarted | PassEnded, defer: bool = True) -> SessionEvent | None:
        if isinstance(change, PassStarted):
            return SessionEvent(
                "pass_started",
                change.start_frame,
                {"pass": self.passes + 1, "start_frame": change.start_frame},
            )
        if not change.reported or self._buf_start != change.start_frame:
            return None
        n = change.end_frame - change.start_frame + 1
        samples = PassSamples(change.start_frame, self.context.rate, self._buf[:n].copy())
        self.passes += 1
        job = partial(_pass_event, samples, self.passes, change)
        if defer and self.pipeline is not None and self.pipeline.after_publish(job):
            return None
        return job()[0]


def _pass_event(samples: PassSamples, number: int, change: PassEnded) -> list[SessionEvent]:
    """The "pass" event of pass `number` (the figures: 10-15 ms)."""
    data = {"pass": number, "reason": change.reason, **pass_figures(samples).as_dict()}
    return [SessionEvent("pass", change.end_frame, data)]
