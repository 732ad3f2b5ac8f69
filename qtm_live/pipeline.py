"""The pipeline: a plain loop over stages built from config, with per-stage timing.

Config (configs/pipeline.yaml):

    stages:
      - stage: passthrough          # a registered stage name
        params: {}                  # that stage's Params (unknown keys rejected)
        after_publish: false        # true: a monitor that runs after the frame is published
        evidence_from: label_geometry  # (fuse) take that stage's votes (Stage.connect)
        feedback_from: label_lstm   # (stitch) that later stage's labels, for the next frames

A monitor stage (a cross-check, say) never changes what is published, so it runs after the
sinks have the frame, off the latency path; it sees the published frame's measured points.
Offline (qtm_live.offline) a caller runs `observe` right after `step`, in order; the live
runtime hands the monitors to a worker thread (`run_monitors_on`, qtm_live/after_publish.py),
and then their resets and rate changes are queued to it in order with the frames.

The operator's corrections (qtm_live.corrections) are one `OperatorPins` the pipeline owns
(`Pipeline.operator_pins`) and hands to every stage it runs (`Stage.use_operator_pins`); the
runtime's correction desk changes that same object, and the stages that decide a track's
label (label_lstm, fuse) impose it.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from qtm_live.config_io import load_yaml_model
from qtm_live.corrections import OperatorPins
from qtm_live.errors import ConfigError
from qtm_live.frame import Frame, Status
from qtm_live.session import SessionEvent, with_events
from qtm_live.stages.base import Stage, StageContext, build_stage
from qtm_live.stitching.feedback import StitchFeedback

DEFAULT_PIPELINE = Path(__file__).resolve().parent.parent / "configs" / "pipeline.yaml"


class StageEntry(BaseModel):
    model_config = ConfigDict(extra="forbid")
    stage: str
    params: dict[str, Any] = Field(default_factory=dict)
    enabled: bool = True
    after_publish: bool = False
    # the stage (by name) whose evidence this one takes: Pipeline.from_config hands it over
    evidence_from: str | None = None
    # the later stage (by name) whose labels of each frame this one takes for the next frames
    # (the labeller's labels back to the stitcher): Pipeline.from_config wires them
    feedback_from: str | None = None


class PipelineConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    stages: list[StageEntry] = Field(default_factory=lambda: [StageEntry(stage="passthrough")])
    queue_size: int = Field(default=256, ge=1)
    timing_window: int = Field(default=2000, ge=10)


def load_pipeline_config(path: str | Path | None = None) -> PipelineConfig:
    return load_yaml_model(path or DEFAULT_PIPELINE, PipelineConfig)


class StageTimer:
    """Rolling per-stage durations (ns) over a bounded window, for median and p99."""

    def __init__(self, window: int):
        self.samples: deque[int] = deque(maxlen=window)

    def add(self, ns: int) -> None:
        self.samples.append(ns)

    def summary_ms(self) -> dict[str, float]:
        samples = tuple(self.samples)  # one copy: a worker thread may be adding to the window
        if not samples:
            return {"median_ms": 0.0, "p99_ms": 0.0, "n": 0}
        a = np.array(samples, dtype=np.int64) / 1e6
        return {
            "median_ms": float(np.median(a)),
            "p99_ms": float(np.percentile(a, 99)),
            "n": int(a.size),
        }


class Pipeline:
    """Runs frames through stages in order; times each stage."""

    monitors_feed_labels = False  # a stage before publishing takes a monitor's evidence

    def __init__(
        self, stages: list[Stage], timing_window: int = 2000, monitors: list[Stage] | None = None
    ):
        self.stages = stages
        self.monitors = list(monitors or [])
        self.timers = {self._key(i, s): StageTimer(timing_window) for i, s in enumerate(stages)}
        n = len(stages)
        self.monitor_timers = {
            self._key(n + i, s) + " (after publish)": StageTimer(timing_window)
            for i, s in enumerate(self.monitors)
        }
        self.frames_processed = 0
        self._last_number: int | None = None  # the last frame number stepped (see step)
        # Where the monitors' resets and rate changes run: here, or queued to their worker.
        self._monitor_calls: Callable[..., None] | None = None
        self.context: StageContext | None = None  # set by from_config
        # A calibration switch waiting for the next frame (see switch_calibration).
        self._pending_calibration: tuple[Any, list[Callable[[], None]], dict] | None = None
        self.calibration_switches: list[int] = []  # frame numbers that switched calibration
        self.last_switch_ms: float | None = None  # what the last switch cost this thread
        # Where a stage's work after publishing runs (see `after_publish`): None, in the stage.
        self._job_calls: Callable[..., None] | None = None
        self._job_events: deque[SessionEvent] = deque()  # their events, for the next frame
        # The operator's pins, for the correction desk (qtm_live/commands/_live.py): handed
        # here, so a pipeline built from stages takes corrections as one from config does.
        self.operator_pins = OperatorPins()
        for s in (*self.stages, *self.monitors):
            s.use_operator_pins(self.operator_pins)

    @staticmethod
    def _key(i: int, stage: Stage) -> str:
        return f"{i}:{stage.name}"

    @classmethod
    def from_config(cls, config: PipelineConfig, context: StageContext) -> Pipeline:
        built = [
            (e, build_stage(e.stage, e.params, context, where=f"stages.{i}: "))
            for i, e in enumerate(config.stages)
            if e.enabled
        ]
        stages = [s for e, s in built if not e.after_publish]
        monitors = [s for e, s in built if e.after_publish]
        pipe = cls(stages, timing_window=config.timing_window, monitors=monitors)
        # Evidence one stage hands another (the geometry's votes to the fuse stage), wired
        # here where it shows in the config; a monitor feeding a published stage means the
        # monitors change what is published, so offline runs must run them (qtm_live.offline).
        # (The operator's pins went to every stage in __init__: see `operator_pins`.)
        for i, e in enumerate(config.stages):
            if e.enabled and e.evidence_from is not None:
                source = next((s for f, s in built if f.stage == e.evidence_from), None)
                if source is None:
                    raise ConfigError(
                        f"stages.{i}: evidence_from {e.evidence_from!r}: no enabled stage of that name"
                    )
                consumer = next(s for f, s in built if f is e)
                consumer.connect(source)
                pipe.monitors_feed_labels |= source in monitors and not e.after_publish
        for i, e in enumerate(config.stages):
            if e.enabled and e.feedback_from is not None:
                consumer = next(s for f, s in built if f is e)
                source = _feedback_source(i, e, consumer, stages)
                consumer.connect_feedback(source)
        pipe.context = context
        for _, s in built:  # a stage that steers the pipeline (self_calibrate) gets it
            if hasattr(s, "bind_pipeline"):
                s.bind_pipeline(pipe)
            pipe.monitors_feed_labels |= s in monitors and getattr(s, "changes_published", False)
        return pipe

    def label_feedback(self) -> StitchFeedback | None:
        """The stitcher's memory of each track's label (what `feedback_from` feeds), for the
        operator's corrections; None without a stitch stage."""
        for s in self.stages:
            fb = getattr(s, "feedback", None)
            if isinstance(fb, StitchFeedback):
                return fb
        return None

    @property
    def delay_frames(self) -> int:
        """Total look-ahead of the pipeline: counts in every latency figure."""
        return sum(s.delay_frames for s in self.stages)

    def reset(self) -> None:
        for s in self.stages:
            s.reset()
        self._to_monitors(self._reset_monitors)
        self.frames_processed = 0
        self._last_number = None

    def on_rate_change(self, rate: float) -> None:
        for s in self.stages:
            s.on_rate_change(rate)
        self._to_monitors(self._monitors_rate_change, rate)

    def run_monitors_on(self, call: Callable[..., None] | None) -> None:
        """Route the monitors' resets and rate changes through `call(fn, *args)` (a worker
        thread's queue, where their frames go too), or back to this thread with None."""
        self._monitor_calls = call

    def run_jobs_on(self, call: Callable[..., None] | None) -> None:
        """Run the stages' work after publishing (`after_publish`) through `call(fn, *args)`
        (the after-publish thread's queue, where it is never dropped), or in the stage that
        asks, as a pipeline does by default (offline, tests), with None."""
        self._job_calls = call

    def after_publish(self, job: Callable[[], list[SessionEvent]]) -> bool:
        """Hand a stage's work that may wait until its frame is published (the coach stage's
        pass figures): whether it was taken. When taken, the events `job` returns are carried
        by the first frame stepped after it ran; when not, the stage runs it itself."""
        if self._job_calls is None:
            return False
        self._job_calls(self._run_job, job)
        return True

    def _run_job(self, job: Callable[[], list[SessionEvent]]) -> None:
        self._job_events.extend(job())

    def job_events(self) -> list[SessionEvent]:
        """The events of the jobs that ran since the last call (taken: each is returned once).
        `step` puts them on its frame; the runtime takes the last ones when it stops."""
        jobs = self._job_events  # appended by the after-publish thread: popleft is atomic
        return [jobs.popleft() for _ in range(len(jobs))]

    def _to_monitors(self, fn: Callable[..., None], *args: Any) -> None:
        if self._monitor_calls is None:
            fn(*args)
        else:
            self._monitor_calls(fn, *args)

    def _reset_monitors(self) -> None:
        for s in self.monitors:
            s.reset()

    def _monitors_rate_change(self, rate: float) -> None:
        for s in self.monitors:
            s.on_rate_change(rate)

    def start_over(self, rate: float | None = None) -> list[SessionEvent]:
        """A new stream begins: the one place that starts the stages over (see the rule in
        qtm_live/stages/base.py). Returns what the old stream's stages still held (end_take,
        e.g. a pass in progress), then resets every stage and monitor, or, given the new
        stream's `rate`, hands them the rate (which resets them too). The stages are reset
        even when one fails at end_take (the error is raised after)."""
        try:
            return self.end_take()
        finally:
            if rate is None:
                self.reset()
            else:
                self.on_rate_change(rate)
                self.frames_processed = 0
                self._last_number = None

    def step(self, frame: Frame) -> Frame:
        # Frame numbers going backwards mean a new stream (a replay looped, a take restarted):
        # every stage starts over, also those whose state looks at track ids rather than
        # frame numbers (pelvis, labeller), or the old stream's state mislabels the new one.
        ended: list[SessionEvent] = []
        if self._last_number is not None and frame.number <= self._last_number:
            ended = self.start_over()
        self._last_number = frame.number
        clock = time.perf_counter_ns
        switched = self._apply_pending_calibration()
        for (key, timer), stage in zip(self.timers.items(), self.stages):
            t0 = clock()
            frame = stage.step(frame)
            timer.add(clock() - t0)
        self.frames_processed += 1
        if ended:
            frame = with_events(frame, *ended)
        if self._job_events:
            frame = with_events(frame, *self.job_events())
        if switched is not None:
            self.calibration_switches.append(frame.number)
            frame = with_events(frame, SessionEvent("calibration", frame.number, switched))
        return frame.evolve(emitted_ns=clock())

    def end_take(self) -> list[SessionEvent]:
        """The take ended: every stage's pending events (Stage.end_take), in stage order."""
        return [e for s in self.stages for e in s.end_take()]

    # -- calibration switch (qtm_live/stages/self_calibrate.py) --------------------------------
    def switch_calibration(self, calibration: Any, data: dict | None = None) -> None:
        """Switch every stage to `calibration` without resetting any state: each stage that
        has `prepare_calibration` makes its new references now (the caller's thread: the
        after-publish worker live); the monitors take theirs at once (called from a monitor,
        that is between two of their frames), the published stages at the start of the next
        `step`, whose output carries `SessionEvent("calibration", frame, data)`."""
        live = [s.prepare_calibration(calibration) for s in self.stages if _calibrates(s)]
        for s in self.monitors:
            if _calibrates(s):
                s.prepare_calibration(calibration)()
        self._pending_calibration = (calibration, live, dict(data or {}))

    def _apply_pending_calibration(self) -> dict | None:
        pending = self._pending_calibration
        if pending is None:
            return None
        self._pending_calibration = None
        calibration, applies, data = pending
        t0 = time.perf_counter_ns()
        for apply in applies:
            apply()
        if self.context is not None:  # later resets (a new take) start from it too
            self.context.calibration = calibration
        data["switch_ms"] = self.last_switch_ms = round((time.perf_counter_ns() - t0) / 1e6, 3)
        return data

    def calibration_status(self) -> dict[str, Any] | None:
        """For the stats: the self-calibration's state, else whether a calibration was given."""
        for s in (*self.stages, *self.monitors):
            status = getattr(s, "status", None)
            if status is not None and s.name == "self_calibrate":
                return status()
        if self.context is None:
            return None
        return {"state": "given" if self.context.calibration is not None else "defaults"}

    def observe(self, frame: Frame) -> Frame | None:
        """Run the monitor stages on a published frame's measured points (None if there are none)."""
        if not self.monitors:
            return None
        frame = frame.select(frame.status == Status.MEASURED)
        clock = time.perf_counter_ns
        for timer, stage in zip(self.monitor_timers.values(), self.monitors):
            t0 = clock()
            frame = stage.step(frame)
            timer.add(clock() - t0)
        return frame

    def timing_summary(self) -> dict[str, dict[str, float]]:
        out = {key: t.summary_ms() for key, t in self.timers.items()}
        out.update({key: t.summary_ms() for key, t in self.monitor_timers.items()})
        return out


def _feedback_source(i: int, entry: StageEntry, consumer: Stage, stages: list[Stage]) -> Stage:
    """The published stage after `consumer` named by `entry.feedback_from` (else ConfigError):
    feedback runs on the latency path, from a later stage to an earlier one."""
    where = f"stages.{i}: feedback_from {entry.feedback_from!r}"
    if consumer not in stages:
        raise ConfigError(f"{where}: an after_publish stage takes no feedback")
    source = next((s for s in stages if s.name == entry.feedback_from), None)
    if source is None:
        raise ConfigError(f"{where}: no enabled stage of that name before publishing")
    if stages.index(source) <= stages.index(consumer):
        raise ConfigError(f"{where}: that stage runs before {entry.stage}, not after it")
    return source


def _calibrates(stage: Stage) -> bool:
    return callable(getattr(stage, "prepare_calibration", None))
