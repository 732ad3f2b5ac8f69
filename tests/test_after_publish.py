"""After-publish stages on their worker thread: the published path does not wait for them, the
worker keeps the newest frames when behind and counts what it dropped, and resets reach the
monitors in order with the frames."""

from __future__ import annotations

import asyncio
import threading

import numpy as np

from qtm_live.after_publish import AfterPublishWorker
from qtm_live.frame import Frame
from qtm_live.frame_queue import DropOldestQueue
from qtm_live.markerset import load_markerset
from qtm_live.pipeline import Pipeline
from qtm_live.runtime import Runtime
from qtm_live.source_events import SourceFinished
from qtm_live.stages.passthrough import PassThrough
from tests.test_source import CollectSink

WAIT = 10.0  # seconds: only a failing test waits this long


def _frame(n: int) -> Frame:
    return Frame(n, n * 10_000, np.zeros((3, 3), np.float32), np.arange(3))


class _GatedMonitor(PassThrough):
    """An after-publish stage that cannot finish a frame until the test opens its gate."""

    name = "test_gated_monitor"

    def reset(self) -> None:
        if not hasattr(self, "gate"):
            self.gate = threading.Event()
            self.events: list[tuple] = []
            self.started = threading.Event()
        self.events.append(("reset", threading.current_thread().name))

    def step(self, frame: Frame) -> Frame:
        self.started.set()
        assert self.gate.wait(WAIT), "the test never opened the gate"
        self.events.append(("step", frame.number, threading.current_thread().name))
        return frame.evolve(meta_update={"disagreement": {"fraction": 0.25}})


async def _until(cond, what: str) -> None:
    for _ in range(int(WAIT / 0.01)):
        if cond():
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


async def test_frames_are_published_while_the_after_publish_stage_is_still_running():
    monitor = _GatedMonitor()
    sink = CollectSink()
    runtime = Runtime(
        Pipeline([PassThrough()], monitors=[monitor]), [sink], load_markerset(), stats_interval=60
    )
    queue = DropOldestQueue(100)
    for n in range(5):
        queue.put_nowait(_frame(n))
    run = asyncio.create_task(runtime.run(queue))
    await _until(lambda: len(sink.frames) == 5, "five published frames")
    await _until(monitor.started.is_set, "the first check to start")
    # every frame is out while the cross-check of the first has not finished
    assert not any(e[0] == "step" for e in monitor.events)
    monitor.gate.set()
    await _until(
        lambda: runtime.worker is not None and runtime.worker.processed >= 1, "a checked frame"
    )
    queue.put_nowait(SourceFinished("done"), droppable=False)
    assert await asyncio.wait_for(run, WAIT) == "done"
    steps = [e for e in monitor.events if e[0] == "step"]
    assert steps and all(e[2] == "after-publish" for e in steps)  # on the worker, not the loop
    assert [e[1] for e in steps] == sorted(e[1] for e in steps)
    st = runtime.stats()
    assert st.disagreement_rate == 0.25
    assert st.extra["after_publish"]["checked"] == len(steps)


def test_the_worker_drops_the_oldest_frames_when_behind_and_counts_them():
    gate = threading.Event()
    busy = threading.Event()
    seen: list[int] = []

    def observe(frame: Frame) -> Frame:
        busy.set()
        assert gate.wait(WAIT)
        seen.append(frame.number)
        return frame

    results: list[int] = []
    worker = AfterPublishWorker(observe, lambda f: results.append(f.number), maxsize=3).start()
    try:
        worker.submit(_frame(0))
        assert busy.wait(WAIT)  # frame 0 is being checked: the worker is behind from here
        calls: list[str] = []
        for n in range(1, 11):
            worker.submit(_frame(n))
            if n == 5:
                worker.call(calls.append, "reset")  # control calls are never dropped
        assert worker.dropped == 7 and worker.waiting == 3
        gate.set()
        assert worker.wait_idle(WAIT)
    finally:
        worker.close()
    assert seen == [0, 8, 9, 10] and results == seen  # the newest three kept
    assert calls == ["reset"]
    assert worker.summary() == {"checked": 4, "dropped": 7, "failed": 0, "waiting": 0}


def test_a_paused_worker_starts_nothing_until_resumed():
    """The live loop pauses the worker while it has frames to label (they share the GIL)."""
    done: list[int] = []
    worker = AfterPublishWorker(lambda f: f, lambda f: done.append(f.number), maxsize=2).start()
    try:
        worker.pause()
        for n in range(5):
            worker.submit(_frame(n))
        assert not worker.wait_idle(0.2) and done == []
        assert worker.dropped == 3  # still bounded while paused
        worker.resume()
        assert worker.wait_idle(WAIT)
    finally:
        worker.close()
    assert done == [3, 4]


def test_a_failing_after_publish_stage_is_counted_and_the_worker_goes_on():
    def observe(frame: Frame) -> Frame:
        if frame.number == 1:
            raise RuntimeError("boom")
        return frame

    done: list[int] = []
    worker = AfterPublishWorker(observe, lambda f: done.append(f.number)).start()
    for n in range(3):
        worker.submit(_frame(n))
    assert worker.wait_idle(WAIT)
    worker.close()
    assert done == [0, 2] and worker.failed == 1


async def test_resets_reach_the_monitors_on_the_worker_in_order_with_the_frames():
    """Frame numbers going backwards start every stage over: the monitors too, between the
    last frame of the old stream and the first of the new, on their own thread."""
    monitor = _GatedMonitor()
    monitor.gate.set()
    monitor.events.clear()
    sink = CollectSink()
    runtime = Runtime(
        Pipeline([PassThrough()], monitors=[monitor]), [sink], load_markerset(), stats_interval=60
    )
    queue = DropOldestQueue(100)
    for n in (0, 1, 2, 0, 1):
        queue.put_nowait(_frame(n))
    run = asyncio.create_task(runtime.run(queue))
    await _until(lambda: len(sink.frames) == 5, "five published frames")
    await _until(lambda: runtime.worker.processed == 5, "five checked frames")
    queue.put_nowait(SourceFinished("done"), droppable=False)
    await asyncio.wait_for(run, WAIT)
    assert [e[:2] for e in monitor.events] == [
        ("step", 0),
        ("step", 1),
        ("step", 2),
        ("reset", "after-publish"),
        ("step", 0),
        ("step", 1),
    ]
