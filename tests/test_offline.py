"""Offline labelling (`qtm-live label`) runs every stage on every frame, in order, on the
calling thread: no worker, nothing dropped or shed, whatever the live runtime does."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from qtm_live.c3dio import Recording, read_c3d
from qtm_live.frame import Frame
from qtm_live.markerset import load_markerset
from qtm_live.offline import label_recording
from qtm_live.pipeline import Pipeline, load_pipeline_config
from qtm_live.stages.base import StageContext
from qtm_live.stages.passthrough import PassThrough

TAKE = Path(__file__).parent / "data" / "synth_d02_front_crawl.c3d"


class _Recording(PassThrough):
    name = "test_recording"

    def __init__(self, tag: str, log: list):
        self.tag, self.log = tag, log
        super().__init__()

    def step(self, frame: Frame) -> Frame:
        self.log.append(
            (self.tag, frame.number, threading.current_thread() is threading.main_thread())
        )
        return frame


def _rec(n_frames: int) -> Recording:
    rng = np.random.default_rng(0)
    pos = rng.normal(0, 500, (n_frames, 4, 3)).astype(np.float32)
    return Recording([f"*{i}" for i in range(4)], 100.0, pos, np.ones((n_frames, 4), np.float32))


def test_every_stage_runs_on_every_frame_in_order_monitors_last():
    log: list = []
    pipe = Pipeline(
        [_Recording("a", log), _Recording("b", log)], monitors=[_Recording("check", log)]
    )
    out = label_recording(_rec(50), pipe, load_markerset(), keep_positions=False, monitors=True)
    expected = [(tag, n, True) for n in range(1, 51) for tag in ("a", "b", "check")]
    assert log == expected and out.n_frames == 50
    assert out.extra == {"disagreement_rate": None}  # the fakes report none


def test_without_monitors_the_published_stages_alone_run():
    log: list = []
    pipe = Pipeline([_Recording("a", log)], monitors=[_Recording("check", log)])
    label_recording(_rec(10), pipe, load_markerset(), keep_positions=False)
    assert [t for t, _, _ in log] == ["a"] * 10


def test_running_the_cross_check_offline_changes_no_label():
    rec = read_c3d(TAKE).slice_frames(0, 150)
    ctx = StageContext(rate=rec.rate)
    pipe = Pipeline.from_config(load_pipeline_config(), ctx)
    plain = label_recording(rec, pipe, ctx.markerset, keep_positions=False)
    checked = label_recording(rec, pipe, ctx.markerset, keep_positions=False, monitors=True)
    assert np.array_equal(plain.label, checked.label) and np.array_equal(
        plain.confidence, checked.confidence
    )
    assert 0.0 <= checked.extra["disagreement_rate"] < 0.5
