"""The consumer side of the live loop: queue -> pipeline -> sinks, with stats once a second.

The source (network) only enqueues; this task takes frames off the queue, runs the causal
pipeline, hands the output to every sink and publishes a Stats record every interval. One bad
frame is logged and counted, never allowed to stop the loop.

Off the latency path: the after-publish stages (a cross-check) run on a worker thread fed by a
bounded queue that drops its oldest frame when behind (qtm_live/after_publish.py). The worker
runs while this loop waits for frames and is paused while it has frames to label. Or, with
after_publish="process", in a worker process (qtm_live/after_publish_process.py).

Bounded lag: when the loop falls behind the source, a frame that would be published more
than `max_lag_ms` after its receipt (its wait so far plus the pipeline's recent cost per
frame), or that has more than `max_waiting_frames` frames queued behind it, is shed (not
labelled; the newest frame is always labelled) and counted. The stages see a shed frame as a
gap in the frame numbers. Frames of a lossless source are never shed. `input_fps` counts every
frame taken off the queue, shed or not (what the source delivers).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import Literal

import numpy as np

from qtm_live.after_publish import AfterPublishWorker
from qtm_live.corrections import CorrectionDesk
from qtm_live.frame import Frame
from qtm_live.frame_queue import DropOldestQueue
from qtm_live.log_limit import LimitedLog
from qtm_live.markerset import MarkerSet
from qtm_live.pipeline import Pipeline
from qtm_live.session import Revision, SessionEvent, SessionInfo, Sink, Stats
from qtm_live.source_events import SessionStarted, SourceFinished, TakeEnded, TakeStarted

log = logging.getLogger(__name__)


class RateMeter:
    """Events per second over the last few seconds."""

    def __init__(self, horizon_s: float = 2.0):
        self.horizon_ns = int(horizon_s * 1e9)
        self.times: deque[int] = deque()

    def tick(self, now_ns: int) -> None:
        self.times.append(now_ns)

    def rate(self, now_ns: int) -> float:
        while self.times and now_ns - self.times[0] > self.horizon_ns:
            self.times.popleft()
        return len(self.times) / (self.horizon_ns / 1e9)


class Runtime:
    def __init__(
        self,
        pipeline: Pipeline,
        sinks: Iterable[Sink],
        markerset: MarkerSet,
        *,
        stats_interval: float = 1.0,
        source_state: Callable[[], str] = lambda: "unknown",
        source_drops: Callable[[], dict[str, int]] = dict,
        on_stats: Callable[[Stats], None] | None = None,
        on_decoded: Callable[[Frame], None] | None = None,
        on_received: Iterable[Callable[[Frame], None]] = (),
        after_item: Callable[[], None] | None = None,
        latency_window: int = 2000,
        after_publish: Literal["thread", "process", "inline"] = "thread",
        after_publish_queue: int = 8,
        max_lag_ms: float | None = None,
        max_waiting_frames: int | None = None,
        corrections: CorrectionDesk | None = None,
    ):
        self.pipeline = pipeline
        self.sinks = list(sinks)
        self.markerset = markerset
        self.stats_interval = stats_interval
        self.source_state = source_state
        self.source_drops = source_drops
        self.on_stats = on_stats
        self.on_decoded = on_decoded
        # Taps on every frame as received, before shedding and the pipeline (the recorder).
        self.on_received: list[Callable[[Frame], None]] = list(on_received)
        self.after_item = after_item
        self.after_publish = after_publish
        self.after_publish_queue = after_publish_queue
        self.worker: AfterPublishWorker | None = None  # while run() runs, with monitors
        self.max_lag_ms = max_lag_ms
        self.max_waiting_frames = max_waiting_frames
        self.corrections = corrections  # operator corrections, applied before a frame
        self.frames_shed = 0
        self.step_estimate_ns = 0.0  # the pipeline's recent cost per frame (moving average)
        self._shed_reported = 0  # frames_shed when the last "skipped" event went out
        self.decode_errors = 0
        # what can fail on every frame is logged at most once a second, with a count
        self._log_decode_failed = LimitedLog(log)
        self._log_frame_failed = LimitedLog(log)
        self._log_monitor_failed = LimitedLog(log)
        self._log_sink_failed = LimitedLog(log)
        self.session: SessionInfo | None = None
        self.frames_in = RateMeter()
        self.frames_out = RateMeter()
        self.latencies_ns: deque[int] = deque(maxlen=latency_window)
        self.disagreements: deque[float] = deque(maxlen=latency_window)
        self.frames_failed = 0
        self.frames_done = 0
        self.takes_ended = 0
        self.last_error: str | None = None

    # -- items ---------------------------------------------------------------------------
    def end_take(self) -> None:
        """The take ended or starts over: publish what the stages still held (a pass)."""
        try:
            events = self.pipeline.end_take()
        except Exception:  # noqa: BLE001 - a failing stage must not stop the live loop
            self._log_frame_failed.exception("a stage failed at the end of the take")
            return
        for event in events:
            self.publish_event(event)

    def start_over(self, rate: float | None = None) -> None:
        """A new session or take: the pipeline starts its stages over (Pipeline.start_over,
        given the new `rate` if it changed); what they still held is published."""
        try:
            events = self.pipeline.start_over(rate)
        except Exception:  # noqa: BLE001 - a failing stage must not stop the live loop
            self._log_frame_failed.exception("a stage failed at the end of the take")
            return
        for event in events:
            self.publish_event(event)

    def handle_session(self, ev: SessionStarted) -> None:
        rate_changed = self.session is None or abs(self.session.rate - ev.rate) > 1e-9
        self.start_over(ev.rate if rate_changed else None)
        self.session = SessionInfo(
            markerset=self.markerset,
            rate=ev.rate,
            source=ev.source,
            axis_up=ev.axis_up,
            session_id=ev.session_id,
            source_labels=ev.labels,
            subject={"calibration": self.pipeline.calibration_status()},
        )
        log.info("session %d: %s at %.1f Hz", ev.session_id, ev.source, ev.rate)
        for sink in self.sinks:
            self._safe(sink.on_session, self.session)
        self.publish_event(
            SessionEvent(
                "session",
                data={
                    "session_id": ev.session_id,
                    "source": ev.source,
                    "rate": ev.rate,
                    "rate_changed": rate_changed,
                },
            )
        )

    def publish_event(self, event: SessionEvent) -> None:
        """Hand a session event (from the runtime or a stage) to every sink."""
        for sink in self.sinks:
            self._safe(sink.on_event, event)

    def handle_frame(self, frame: Frame, *, counted_in: bool = False) -> Frame | None:
        now = time.perf_counter_ns()
        if not counted_in:
            self.frames_in.tick(now)
        if frame.received_ns == 0:
            frame = replace(frame, received_ns=now)
        desk = self.corrections
        if desk is not None and desk.pending:
            self.apply_corrections(frame.number)
        try:
            out = self.pipeline.step(frame)
        except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the live loop
            self.frames_failed += 1
            self.last_error = f"frame {frame.number}: {type(exc).__name__}: {exc}"
            self._log_frame_failed.exception(
                "pipeline failed on frame %d; frame skipped", frame.number
            )
            return None
        self.frames_done += 1
        if desk is not None:
            desk.seen(out)
        self.frames_out.tick(out.emitted_ns)
        self.step_estimate_ns += 0.1 * ((out.emitted_ns - now) - self.step_estimate_ns)
        self.latencies_ns.append(out.emitted_ns - out.received_ns)
        for sink in self.sinks:
            self._safe(sink.on_frame, out)
        for rev in out.meta.get("revisions", ()) or ():
            if isinstance(rev, Revision):
                for sink in self.sinks:
                    self._safe(sink.on_revision, rev)
        for event in out.meta.get("events", ()) or ():  # stages' events, e.g. a calibration
            if isinstance(event, SessionEvent):
                self.publish_event(event)
        if not self.pipeline.monitors:
            self._note_disagreement(out)
        return out

    def apply_corrections(self, number: int) -> None:
        """Apply the operator's queued corrections from frame `number` on (a frame boundary)
        and publish each applied one: its revisions and a "correction" event."""
        assert self.corrections is not None
        try:
            outcomes = self.corrections.apply_pending(number)
        except Exception:  # noqa: BLE001 - a bad correction must not stop the live loop
            self._log_frame_failed.exception("applying corrections before frame %d", number)
            return
        for outcome in outcomes:
            if not outcome.applied:
                continue
            for rev in outcome.revisions:
                for sink in self.sinks:
                    self._safe(sink.on_revision, rev)
            if outcome.event is not None:
                self.publish_event(outcome.event)

    def shed(self, frame: Frame, queue: DropOldestQueue) -> bool:
        """Whether to skip `frame` (just taken off `queue`) to catch up: only when a newer
        frame waits behind it, and labelling it would publish it later than max_lag_ms after
        its receipt, or too many frames wait."""
        if not queue.last_droppable:
            return False  # a lossless source's frame, or a control item
        waiting = queue.frames_waiting
        if waiting == 0:
            return False  # the newest frame is always labelled
        if self.max_waiting_frames is not None and waiting > self.max_waiting_frames:
            return True
        if self.max_lag_ms is not None and frame.received_ns > 0:
            waited = time.perf_counter_ns() - frame.received_ns
            return waited + self.step_estimate_ns > self.max_lag_ms * 1e6
        return False

    def observe(self, out: Frame) -> None:
        """Run the monitor stages on a frame already handed to the sinks (on this thread)."""
        try:
            watched = self.pipeline.observe(out)
        except Exception:  # noqa: BLE001 - a failing monitor must not stop labelling
            self._log_monitor_failed.exception("monitor stage failed on frame %d", out.number)
            return
        if watched is not None:
            self._note_disagreement(watched)

    def _note_disagreement(self, frame: Frame) -> None:
        dis = frame.meta.get("disagreement")
        if isinstance(dis, dict) and "fraction" in dis:
            self.disagreements.append(float(dis["fraction"]))

    def _safe(self, fn, arg) -> None:
        try:
            fn(arg)
        except Exception:  # noqa: BLE001 - a broken sink must not take the pipeline down
            self._log_sink_failed.exception("sink %r failed", fn)

    # -- stats ---------------------------------------------------------------------------
    def stats(self) -> Stats:
        now = time.perf_counter_ns()
        lat = np.fromiter(self.latencies_ns, dtype=np.int64) / 1e6 if self.latencies_ns else None
        latency = (
            {"median_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99))}
            if lat is not None
            else {}
        )
        drops = dict(self.source_drops())
        drops["pipeline_errors"] = self.frames_failed
        drops["decode_errors"] = self.decode_errors
        drops["shed"] = self.frames_shed
        dis_window = tuple(self.disagreements)  # one copy: the worker thread appends to it
        dis = float(np.mean(dis_window)) if dis_window else None
        extra = {
            "frames": self.frames_done,
            "delay_frames": self.pipeline.delay_frames,
            "shed": self.frames_shed,
        }
        if self.worker is not None:
            extra["after_publish"] = self.worker.summary()
        calibration = self.pipeline.calibration_status()
        if calibration is not None:  # defaults, collecting, self-calibrated or given
            extra["calibration"] = calibration
        return Stats(
            input_fps=self.frames_in.rate(now),
            output_fps=self.frames_out.rate(now),
            stages=self.pipeline.timing_summary(),
            dropped_frames=drops,
            source_state=self.source_state(),
            latency_ms=latency,
            disagreement_rate=dis,
            extra=extra,
        )

    def publish_stats(self) -> Stats:
        if self.frames_shed > self._shed_reported:  # one event per interval, not per frame
            self.publish_event(
                SessionEvent(
                    "skipped",
                    data={
                        "frames": self.frames_shed - self._shed_reported,
                        "total": self.frames_shed,
                    },
                )
            )
            self._shed_reported = self.frames_shed
        st = self.stats()
        for sink in self.sinks:
            self._safe(sink.on_stats, st)
        if self.on_stats is not None:
            self._safe(self.on_stats, st)
        return st

    # -- loop ----------------------------------------------------------------------------
    async def run(self, queue: DropOldestQueue, *, stop_on_take_end: bool = False) -> str:
        """Consume until the source finishes (or a take ends, if asked). Returns the reason."""
        stats_task = asyncio.create_task(self._stats_loop())
        self._start_worker()
        try:
            while True:
                if self.worker is not None and not len(queue):
                    self.worker.resume()  # nothing to label: the after-publish stages may run
                item = await queue.get()
                if self.worker is not None:
                    self.worker.pause()
                if self.after_item is not None:
                    self.after_item()
                if hasattr(item, "to_frame"):  # a raw packet from the network source
                    item = self._decode(item)
                    if item is None:
                        continue
                if isinstance(item, Frame):
                    for tap in self.on_received:
                        self._safe(tap, item)
                    self.frames_in.tick(time.perf_counter_ns())
                    if self.shed(item, queue):
                        self.frames_shed += 1
                        continue
                    out = self.handle_frame(item, counted_in=True)
                    if out is None:
                        continue
                    # Let the sinks' writers send this frame, and the source read (and stamp)
                    # what has arrived, before the after-publish stages get it.
                    await asyncio.sleep(0)
                    if self.worker is not None:
                        self.worker.submit(out)
                    elif self.pipeline.monitors:
                        self.observe(out)
                elif isinstance(item, SessionStarted):
                    self.handle_session(item)
                elif isinstance(item, TakeEnded):
                    self.takes_ended += 1
                    log.info("take ended: %s", item.reason)
                    self.end_take()
                    self.publish_event(SessionEvent("take_ended", data={"reason": item.reason}))
                    if stop_on_take_end:
                        return f"take ended ({item.reason})"
                elif isinstance(item, TakeStarted):
                    log.info("take started again (%s): the pipeline starts over", item.reason)
                    self.start_over()
                    self.publish_event(SessionEvent("take_started", data={"reason": item.reason}))
                elif isinstance(item, SourceFinished):
                    self.end_take()
                    return item.reason
        finally:
            stats_task.cancel()
            self._stop_worker()
            self.publish_stats()

    def _start_worker(self) -> None:
        if not self.pipeline.monitors or self.after_publish == "inline":
            return
        if self.after_publish == "process":
            from qtm_live.after_publish_process import AfterPublishProcess

            self.worker = AfterPublishProcess(
                self.pipeline, self._note_disagreement, maxsize=self.after_publish_queue
            ).start()
        else:
            self.worker = AfterPublishWorker(
                self.pipeline.observe, self._note_disagreement, maxsize=self.after_publish_queue
            ).start()
            # the stages' own work after publishing (pass figures) on the same thread, never
            # dropped (the process worker's child has no copy of the published stages)
            self.pipeline.run_jobs_on(self.worker.call)
        self.pipeline.run_monitors_on(self.worker.call)

    def _stop_worker(self) -> None:
        if self.worker is not None:
            self.pipeline.run_monitors_on(None)
            self.pipeline.run_jobs_on(None)
            self.worker.close()
            for event in self.pipeline.job_events():  # a pass that ended just before the stop
                self.publish_event(event)

    def _decode(self, raw) -> Frame | None:
        try:
            frame = raw.to_frame()
        except Exception as exc:  # noqa: BLE001 - a malformed packet is counted, not fatal
            self.decode_errors += 1
            self.last_error = f"undecodable packet: {exc}"
            self._log_decode_failed.warning("dropped an undecodable data packet: %s", exc)
            return None
        if self.on_decoded is not None:
            self.on_decoded(frame)
        return frame

    async def _stats_loop(self) -> None:
        while True:
            await asyncio.sleep(self.stats_interval)
            self.publish_stats()
