"""Failures that can repeat at frame rate are logged at most once a second, with counts
(issue 20, item 6): a stream of malformed frames logged 100 warnings a second."""

from __future__ import annotations

import logging

from qtm_live.frame_queue import DropOldestQueue
from qtm_live.log_limit import LimitedLog
from qtm_live.markerset import load_markerset
from qtm_live.pipeline import Pipeline
from qtm_live.rt.codec import ComponentType, PacketReader
from qtm_live.runtime import Runtime
from qtm_live.source import RawFrame
from qtm_live.source_events import SourceFinished
from qtm_live.stages.passthrough import PassThrough
from tests.fake_qtm import FakeQtm


async def test_a_stream_of_malformed_frames_is_one_line_a_second_and_all_counted(caplog):
    queue = DropOldestQueue(1000)
    for _ in range(300):  # a 16-byte Data header and nothing else: no 3D component
        queue.put_nowait(RawFrame(b"\0" * 16, 1, ComponentType.POINTS_3D_NO_LABELS_RESIDUAL))
    queue.put_nowait(SourceFinished("done"), droppable=False)
    runtime = Runtime(Pipeline([PassThrough()]), [], load_markerset(), stats_interval=10)
    caplog.set_level(logging.WARNING, logger="qtm_live.runtime")
    assert await runtime.run(queue) == "done"
    assert runtime.decode_errors == 300
    lines = [r.getMessage() for r in caplog.records if r.name == "qtm_live.runtime"]
    assert len(lines) == 1 and "dropped an undecodable data packet" in lines[0], lines


class _Broken(PassThrough):
    name = "test_broken"

    def step(self, frame):
        raise RuntimeError("boom")


async def test_a_stage_failing_on_every_frame_is_one_traceback_a_second(caplog):
    fake = FakeQtm()
    queue = DropOldestQueue(1000)
    for n in range(100):
        (pkt,) = PacketReader().feed(fake.frame_bytes(n + 1))
        queue.put_nowait(RawFrame(pkt.payload, 1, ComponentType.POINTS_3D_NO_LABELS_RESIDUAL))
    queue.put_nowait(SourceFinished("done"), droppable=False)
    runtime = Runtime(Pipeline([_Broken()]), [], load_markerset(), stats_interval=10)
    caplog.set_level(logging.WARNING, logger="qtm_live.runtime")
    await runtime.run(queue)
    assert runtime.frames_failed == 100
    records = [r for r in caplog.records if r.name == "qtm_live.runtime"]
    assert len(records) == 1 and records[0].exc_info is not None


def test_limited_log_counts_what_it_holds_back(caplog):
    now = [0.0]
    limited = LimitedLog(logging.getLogger("test.limited"), interval=1.0, clock=lambda: now[0])
    caplog.set_level(logging.WARNING, logger="test.limited")
    results = []
    for t in (0.0, 0.1, 0.5, 0.99, 1.2, 1.3, 2.5):
        now[0] = t
        results.append(limited.warning("bad packet %d", int(t * 10)))
    assert results == [True, False, False, False, True, False, True]
    assert [r.getMessage() for r in caplog.records] == [
        "bad packet 0",
        "bad packet 12 (and 3 more like it in the last 1.2 s)",
        "bad packet 25 (and 1 more like it in the last 1.3 s)",
    ]
