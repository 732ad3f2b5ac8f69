"""After-publish stages in a worker process: the same job as `AfterPublishWorker` (a thread),
without sharing the live loop's GIL.

The thread version must pause while the loop labels, because its stages hold the GIL; on a
2-core machine a process runs the geometry check on the other core meanwhile, and, niced,
yields the CPU to the labeller when the machine is busy. The price is the crossing: each
published frame is sent as plain arrays (about 2 kB pickled) and each frame's votes come back
(about 5 kB), some 0.1 ms each way of the live process's time on this machine (issue 18).

The parent keeps a bounded queue of frames not yet sent: at most two frames are in the child
at once (one checked, one waiting), the rest wait here and the oldest is dropped (counted)
when the queue is full. Control calls (a reset, a rate change) keep their order with the
frames and are never dropped; they also run here on the parent's copies of the monitors, so
their vote channels are cleared as in the thread version. A reader thread takes each result:
the votes go to the parent's `GeometryVotes` (which the fuse stage reads), with the geometry's
chain whenever it changed, the disagreement to `on_result`, the stage timings to the
pipeline's monitor timers.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np

from qtm_live.after_publish import drop_oldest_frame, worker_summary
from qtm_live.frame import Frame, Status
from qtm_live.log_limit import LimitedLog

log = logging.getLogger(__name__)

IN_FLIGHT = 2  # frames in the child at once: one being checked, one waiting
META_SENT = ("pelvis",)  # what the after-publish stages read of a frame's meta
_FIELDS = ("positions", "ids", "residuals", "flags", "track_ids", "labels", "confidences", "status")


def frame_message(frame: Frame) -> dict[str, Any]:
    """A published frame's measured points as plain, picklable data."""
    measured = frame.status == Status.MEASURED
    if not measured.all():
        frame = frame.select(measured)
    msg: dict[str, Any] = {name: getattr(frame, name) for name in _FIELDS}
    msg["number"], msg["timestamp_us"] = frame.number, frame.timestamp_us
    msg["meta"] = {k: _plain(frame.meta[k]) for k in META_SENT if k in frame.meta}
    return msg


def _plain(value: Any) -> Any:
    if hasattr(value, "items"):
        return {k: _plain(v) for k, v in value.items()}
    return value


class AfterPublishProcess:
    """`observe` of the pipeline's monitor stages, run in a child process (see module doc)."""

    def __init__(
        self,
        pipeline,
        on_result: Callable[[Any], None] | None = None,
        *,
        maxsize: int = 8,
        niceness: int = 10,
        name: str = "after-publish",
    ):
        if maxsize < 1:
            raise ValueError("maxsize must be at least 1")
        self.pipeline = pipeline
        self.on_result = on_result
        self.maxsize = maxsize
        self.niceness = niceness
        self.name = name
        self._pending: deque[tuple[bool, Any]] = deque()  # (is a frame, message)
        self._frames = 0  # frames in _pending
        self._in_flight = 0
        self._cond = threading.Condition()
        self._closing = False
        self._log_failed = LimitedLog(log)
        self.submitted = self.processed = self.dropped = self.failed = 0
        self._process = None
        self._conn = None
        self._reader: threading.Thread | None = None

    # -- the caller's side -----------------------------------------------------------------
    def start(self) -> AfterPublishProcess:
        ctx = multiprocessing.get_context("spawn")
        ours, theirs = ctx.Pipe()
        specs = [
            (type(s).__module__, s.name, s.params.model_dump(), _context(s.context))
            for s in self.pipeline.monitors
        ]
        self._process = ctx.Process(
            target=_child_main, args=(specs, theirs, self.niceness), name=self.name, daemon=True
        )
        self._process.start()
        theirs.close()
        self._conn = ours
        self._reader = threading.Thread(target=self._read, name=f"{self.name}-reader", daemon=True)
        self._reader.start()
        return self

    def submit(self, frame: Frame) -> None:
        """Queue a published frame; never blocks. The oldest waiting frame goes when full."""
        msg = ("frame", frame_message(frame))
        with self._cond:
            self.submitted += 1
            if self._closing:
                self.dropped += 1
                return
            if self._frames >= self.maxsize:
                self._drop_oldest_frame()
            self._pending.append((True, msg))
            self._frames += 1
            self._pump()

    def call(self, fn: Callable[..., Any], *args: Any) -> None:
        """A reset or rate change of the monitors: here at once (their vote channels), in the
        child after everything queued so far."""
        fn(*args)
        kind = "rate" if args else "reset"
        with self._cond:
            self._pending.append((False, (kind, *args)))
            self._pump()

    def pause(self) -> None:
        """Nothing to do: the child shares no GIL with the loop (it is niced instead)."""

    def resume(self) -> None:
        pass

    @property
    def waiting(self) -> int:
        return self._frames

    def wait_idle(self, timeout: float | None = None) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: not self._pending and not self._in_flight, timeout)

    def close(self, timeout: float = 2.0) -> None:
        with self._cond:
            self._closing = True
            self._pending.clear()
            self._frames = 0
        if self._conn is not None:
            try:
                self._conn.send(("stop",))
            except (OSError, ValueError):
                pass
        if self._process is not None:
            self._process.join(timeout)
            if self._process.is_alive():
                self._process.terminate()
                self._process.join(timeout)
        if self._reader is not None:
            self._reader.join(timeout)
        if self._conn is not None:
            self._conn.close()

    def summary(self) -> dict[str, int]:
        return worker_summary(self)

    # -- between the two -------------------------------------------------------------------
    def _drop_oldest_frame(self) -> None:
        if drop_oldest_frame(self._pending):
            self._frames -= 1
            self.dropped += 1

    def _pump(self) -> None:
        """Send what may go now (under the lock): control calls at once, frames while fewer
        than IN_FLIGHT are in the child."""
        while self._pending and not self._closing:
            is_frame, msg = self._pending[0]
            if is_frame and self._in_flight >= IN_FLIGHT:
                return
            self._pending.popleft()
            if is_frame:
                self._frames -= 1
                self._in_flight += 1
            try:
                self._conn.send(msg)
            except (OSError, ValueError):
                self._closing = True
                return

    def _read(self) -> None:
        monitors = self.pipeline.monitors
        timers = list(self.pipeline.monitor_timers.values())
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            _, number, votes, chains, disagreement, durations, error = msg
            try:
                for i, chain in chains:  # before the votes made with it
                    monitors[i].votes.set_chain(chain)
                for i, snap_frame, keys, rows in votes:
                    from qtm_live.fusion.votes import VoteSnapshot

                    monitors[i].votes.publish(VoteSnapshot.build(snap_frame, keys, rows))
                for timer, ns in zip(timers, durations):
                    timer.add(ns)
                if error is not None:
                    self.failed += 1
                    self._log_failed.error(
                        "after-publish stage failed (frame %s): %s", number, error
                    )
                else:
                    self.processed += 1
                    if self.on_result is not None and disagreement is not None:
                        self.on_result(SimpleNamespace(meta={"disagreement": disagreement}))
            except Exception:  # noqa: BLE001 - a bad result must not stop the reader
                self.failed += 1
                self._log_failed.exception("after-publish result of frame %s", number)
            with self._cond:
                self._in_flight -= 1
                self._pump()
                self._cond.notify_all()
        with self._cond:
            if not self._closing:  # the child died: what it had and what waits is lost
                log.error("%s: the worker process ended; frames are no longer checked", self.name)
                self.failed += self._in_flight
                self.dropped += self._frames
                self._closing = True
            self._pending.clear()
            self._frames = self._in_flight = 0
            self._cond.notify_all()


def _context(context):
    """The stage context without its extras (a loaded model the monitors do not use)."""
    return replace(context, extras={})


# -- the child's side -------------------------------------------------------------------------


def _child_main(specs, conn, niceness: int) -> None:
    import importlib

    from qtm_live.fusion.votes import GeometryVotes
    from qtm_live.stages.base import STAGES

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops us in order
    if niceness:
        os.nice(niceness)  # the labeller first when the machine is busy
    stages = []
    for module, name, params, ctx in specs:
        importlib.import_module(module)  # only the monitors' modules: not torch's labeller
        cls = STAGES[name]
        stages.append(cls(cls.Params.model_validate(params), context=ctx))
    sent_chains: dict[int, Any] = {}  # the chain each vote channel's reader has (by stage)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        kind = msg[0]
        if kind == "stop":
            return
        if kind == "reset":
            for s in stages:
                s.reset()
            continue
        if kind == "rate":
            for s in stages:
                s.on_rate_change(msg[1])
            continue
        data = msg[1]
        number = data.pop("number")
        frame = Frame(number, data.pop("timestamp_us"), **data)
        durations, error = [], None
        try:
            for s in stages:
                t0 = time.perf_counter_ns()
                frame = s.step(frame)
                durations.append(time.perf_counter_ns() - t0)
        except Exception as exc:  # noqa: BLE001 - reported to the parent, the child goes on
            error = f"{type(exc).__name__}: {exc}"
        votes, chains = [], []
        for i, s in enumerate(stages):
            channel = getattr(s, "votes", None)
            if isinstance(channel, GeometryVotes):
                snap = channel.at(number, 0)
                if snap is not None and snap.frame == number:
                    votes.append((i, snap.frame, snap.keys, np.asarray(snap.votes[:-1])))
                # a new chain (reset, subject sized, calibration switched; ~5 kB): the fuse
                # stage asks the parent's channel for the chain the geometry labels with
                if i not in sent_chains or channel.chain is not sent_chains[i]:
                    sent_chains[i] = channel.chain
                    chains.append((i, channel.chain))
        dis = frame.meta.get("disagreement") if error is None else None
        try:
            msg = ("result", number, votes, chains, _plain(dis) if dis else None, durations, error)
            conn.send(msg)
        except (OSError, ValueError):
            return
