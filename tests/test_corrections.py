"""Operator corrections without sockets: the pins (qtm_live.corrections.OperatorPins), the desk
that applies a correction against the last published frame, and the live pipeline keeping a
corrected identity through the stitcher's later joins (runtime -> stages, as `run` wires it)."""

from __future__ import annotations

import numpy as np
import pytest

from qtm_live.c3dio import read_c3d, recording_frames
from qtm_live.corrections import (
    Correction,
    CorrectionDesk,
    CorrectionInbox,
    OperatorPins,
    Outcome,
)
from qtm_live.frame import Flag, Frame, Status
from qtm_live.markerset import load_markerset
from qtm_live.pipeline import Pipeline, PipelineConfig, StageEntry, load_pipeline_config
from qtm_live.runtime import Runtime
from qtm_live.session import Revision, SessionEvent
from qtm_live.stages.base import StageContext

MS = load_markerset()
L = MS.index


def test_pins_win_and_free_the_label_elsewhere():
    pins = OperatorPins()
    keys = np.array([10, 11, 12])
    labels = np.array([L["LKNEE"], L["RKNEE"], -1])
    conf = np.array([0.9, 0.8, 0.0], np.float32)
    pins.pin(11, L["LKNEE"])  # the operator: track 11 is LKNEE
    lab, cf = pins.enforce(keys, labels, conf)
    assert lab.tolist() == [-1, L["LKNEE"], -1]
    assert cf.tolist() == [0.0, 1.0, 0.0]
    assert labels[0] == L["LKNEE"]  # input untouched
    # A stage's own pin of that label elsewhere gives way; the pinned track gets it.
    assert pins.merge(keys, np.array([L["LKNEE"], -1, -1])).tolist() == [-1, L["LKNEE"], -1]
    # One label, one track: pinning it to another track releases the first pin.
    pins.pin(12, L["LKNEE"])
    assert pins.get(11) is None and pins.get(12) == L["LKNEE"]
    # A "no label" pin keeps its track unlabelled whatever the labeller says.
    pins.pin(10, -1)
    lab, _ = pins.enforce(keys, labels, conf)
    assert lab.tolist() == [-1, L["RKNEE"], L["LKNEE"]]
    # Only pinned tracks present in the frame act: absent ones leave the label free.
    lab, _ = pins.enforce(np.array([11]), np.array([L["LKNEE"]]), np.array([0.7], np.float32))
    assert lab.tolist() == [L["LKNEE"]]
    assert pins.explains(12, L["RKNEE"], L["LKNEE"]) and not pins.explains(12, -1, L["RHIP"])
    assert pins.release(12) and not pins.release(12)
    pins.clear()
    assert not pins and pins.enforce(keys, labels, conf)[0] is labels


def test_pins_are_bounded():
    pins = OperatorPins(max_pins=3)
    for k in range(5):
        pins.pin(k, -1)
    assert len(pins) == 3 and pins.get(0) is None and pins.get(4) == -1


def last_frame() -> Frame:
    """Four points: track 5 = LKNEE, track 6 = RKNEE, an unlabelled one without a track
    (trajectory 9), and one the cleaning flagged."""
    return Frame(
        number=100,
        timestamp_us=1_000_000,
        positions=np.zeros((4, 3), np.float32),
        ids=np.array([3, 4, 9, 12]),
        track_ids=np.array([5, 6, -1, -1]),
        labels=np.array([L["LKNEE"], L["RKNEE"], -1, -1]),
        flags=np.array([0, 0, Flag.NOT_A_MARKER, Flag.OVERLAP], np.uint16),
    )


def desk_with_frame() -> tuple[CorrectionDesk, list[Outcome]]:
    replies: list[Outcome] = []
    desk = CorrectionDesk(MS, OperatorPins(), CorrectionInbox(maxsize=4))
    desk.seen(last_frame())
    return desk, replies


def submit(desk: CorrectionDesk, replies: list, **kw) -> Outcome:
    c = Correction(**kw, by="test", reply=replies.append)
    assert desk.inbox.submit(c) is None
    (out,) = desk.apply_pending(101)
    assert replies[-1] is out
    return out


def test_assign_pins_the_track_and_frees_the_label():
    desk, replies = desk_with_frame()
    out = submit(desk, replies, action="assign", point_id=9, label="LKNEE", ref="r1")
    assert out.applied and out.from_frame == 101
    # trajectory 9 has no track: its key is -(9 + 2), as label_lstm's
    assert desk.pins.get(-11) == L["LKNEE"]
    revs = {(r.track_id, r.old_label, r.new_label, r.source) for r in out.revisions}
    assert revs == {(-11, None, "LKNEE", "operator"), (5, "LKNEE", None, "operator")}
    ev = out.event
    assert isinstance(ev, SessionEvent) and ev.kind == "correction" and ev.frame == 101
    assert ev.data["by"] == "test" and ev.data["ref"] == "r1" and ev.data["action"] == "assign"
    assert {t["track_id"] for t in ev.data["tracks"]} == {-11, 5}


def test_remove_swap_release():
    desk, replies = desk_with_frame()
    out = submit(desk, replies, action="swap", point_id=3, other_point_id=4)
    assert out.applied
    assert desk.pins.get(5) == L["RKNEE"] and desk.pins.get(6) == L["LKNEE"]
    out = submit(desk, replies, action="remove", point_id=3)
    assert out.applied and desk.pins.get(5) == -1
    assert [(r.old_label, r.new_label) for r in out.revisions] == [("LKNEE", None)]
    out = submit(desk, replies, action="release", point_id=4)
    assert out.applied and desk.pins.get(6) is None and desk.pins.get(5) == -1
    # the shown frame is recorded for hindsight when asked
    out = submit(
        desk,
        replies,
        action="assign",
        point_id=4,
        label="RHIP",
        scope="from_shown_frame",
        shown_frame=90,
    )
    assert out.event.frame == 90 and out.event.data["live_from_frame"] == 101


@pytest.mark.parametrize(
    ("kw", "why"),
    [
        ({"action": "assign", "point_id": 3, "label": "LFOOT"}, "unknown label 'LFOOT'"),
        ({"action": "assign", "point_id": 77, "label": "RHIP"}, "point id 77 is not in the last"),
        ({"action": "remove", "point_id": 12}, "excluded by the cleaning stages (overlap)"),
        ({"action": "swap", "point_id": 3, "other_point_id": 3}, "needs two points"),
        ({"action": "swap", "point_id": 9, "other_point_id": 9}, "needs two points"),
        ({"action": "release", "point_id": 3}, "no operator label to release"),
        ({"action": "assign", "point_id": 3}, "assign needs a label"),
    ],
)
def test_bad_corrections_are_refused_with_a_reason(kw, why):
    desk, replies = desk_with_frame()
    out = submit(desk, replies, **kw)
    assert not out.applied and why in out.reason, out.reason
    assert not desk.pins and desk.refused == 1


def test_nothing_to_correct_before_the_first_frame_and_a_full_inbox():
    desk = CorrectionDesk(MS, OperatorPins(), CorrectionInbox(maxsize=1))
    assert desk.inbox.submit(Correction("remove", 3)) is None
    assert "already wait" in desk.inbox.submit(Correction("remove", 4))
    (out,) = desk.apply_pending(1)
    assert not out.applied and "no frame has been labelled yet" in out.reason


def test_the_pipeline_hands_its_pins_to_the_stage_that_labels():
    # fuse clears the pins it holds when it starts over: so a reset clears the pipeline's
    # pins only if fuse holds that very object, and one pipeline's pins are not another's
    cfg = PipelineConfig(stages=[StageEntry(stage="clean_invalid"), StageEntry(stage="fuse")])
    pipe = Pipeline.from_config(cfg, StageContext(markerset=MS))
    other = Pipeline.from_config(cfg, StageContext(markerset=MS))
    pipe.operator_pins.pin(5, L["LKNEE"])
    other.operator_pins.pin(5, L["LKNEE"])
    pipe.reset()
    assert not pipe.operator_pins
    assert other.operator_pins.get(5) == L["LKNEE"]
    passthrough = Pipeline.from_config(PipelineConfig(), StageContext(markerset=MS))
    passthrough.operator_pins.pin(5, L["LKNEE"])
    passthrough.reset()  # no stage decides labels: nothing clears them
    assert passthrough.operator_pins.get(5) == L["LKNEE"]


class Collect:
    """A Sink that keeps what it is given."""

    def __init__(self) -> None:
        self.frames: list[Frame] = []
        self.revisions: list[Revision] = []
        self.events: list[SessionEvent] = []

    def on_session(self, session) -> None: ...

    def on_frame(self, frame: Frame) -> None:
        self.frames.append(frame)

    def on_revision(self, revision: Revision) -> None:
        self.revisions.append(revision)

    def on_stats(self, stats) -> None: ...

    def on_event(self, event: SessionEvent) -> None:
        self.events.append(event)

    async def aclose(self) -> None: ...


def measured_label_of(frame: Frame, track: int) -> int | None:
    """The published label of the measured point of `track` (None: not in the frame)."""
    hit = np.flatnonzero((frame.track_ids == track) & (frame.status == Status.MEASURED))
    return int(frame.labels[hit[0]]) if len(hit) else None


@pytest.mark.slow  # the default pipeline (LSTM + geometry) over 260 frames
def test_the_live_pipeline_keeps_corrections_through_later_joins():
    rec = read_c3d("tests/data/synth_d02_front_crawl.c3d")
    ctx = StageContext(markerset=MS, rate=rec.rate)
    pipe = Pipeline.from_config(load_pipeline_config(), ctx)
    sink = Collect()
    desk = CorrectionDesk(
        MS, pipe.operator_pins, CorrectionInbox(), feedback=pipe.label_feedback()
    )  # as qtm_live/commands/_live.py builds it
    rt = Runtime(pipe, [sink], MS, after_publish="inline", corrections=desk)
    replies: list[Outcome] = []
    frames = recording_frames(rec)
    for _ in range(150):
        rt.observe(rt.handle_frame(next(frames)))
    last = sink.frames[-1]

    def track_of(label: str) -> tuple[int, int]:
        i = int(np.flatnonzero(last.labels == L[label])[0])
        return int(last.ids[i]), int(last.track_ids[i])

    (p_le, t_le), (p_re, t_re) = track_of("LELBOW"), track_of("RELBOW")
    (p_rk, t_rk), (_, t_lk) = track_of("RKNEE"), track_of("LKNEE")
    (p_lh, t_lh) = track_of("LHEAD")
    for c in (
        Correction("swap", p_le, other_point_id=p_re, reply=replies.append),
        Correction("assign", p_rk, label="LKNEE", reply=replies.append),
        Correction("remove", p_lh, reply=replies.append),
    ):
        assert desk.inbox.submit(c) is None
    first = len(sink.frames)
    joined: set[int] = set()
    for _ in range(110):
        out = rt.handle_frame(next(frames))
        rt.observe(out)
        joined.update(j[1] for j in out.meta.get("stitch", {}).get("joins", ()))
    assert [o.applied for o in replies] == [True, True, True], [o.reason for o in replies]

    after = sink.frames[first:]
    want = {t_le: L["RELBOW"], t_re: L["LELBOW"], t_rk: L["LKNEE"], t_lh: -1}
    # The corrected tracks come back through later joins in this take (the point of the test).
    assert {t_le, t_re, t_lh} <= joined, (joined, want)
    for f in after:
        for track, label in want.items():
            got = measured_label_of(f, track)
            assert got in (None, label), (f.number, track, got, label)
            if got is not None and label >= 0:  # that label is on no other measured point
                others = (f.labels == label) & (f.track_ids != track)
                assert not (others & (f.status == Status.MEASURED)).any(), (f.number, label)
    # The stitcher's label feedback has the corrected identities (its segment predictions).
    fb = pipe.label_feedback()
    assert fb is not None and fb.label(t_le) == L["RELBOW"] and fb.label(t_re) == L["LELBOW"]
    assert fb.label(t_rk) == L["LKNEE"] and fb.label(t_lk) != L["LKNEE"]
    assert fb.label(t_lh) == -1  # removed: forgotten, not kept as the last label seen
    # Published: one correction event each, revisions from the operator, and no labeller
    # revision restating them.
    events = [e for e in sink.events if e.kind == "correction"]
    assert [e.data["action"] for e in events] == ["swap", "assign", "remove"]
    assert all(e.frame == after[0].number for e in events)
    ops = [r for r in sink.revisions if r.source == "operator"]
    assert {(r.track_id, r.new_label) for r in ops} >= {
        (t_le, "RELBOW"),
        (t_re, "LELBOW"),
        (t_rk, "LKNEE"),
        (t_lk, None),
        (t_lh, None),
    }
    at_fix = [
        r for r in sink.revisions if r.source != "operator" and r.from_frame == after[0].number
    ]
    assert not {r.track_id for r in at_fix} & set(want), at_fix

    # Released: the labeller decides again for that track (the pin is gone, others stay).
    while not (sink.frames[-1].track_ids == t_lh).any():
        rt.observe(rt.handle_frame(next(frames)))
    now = sink.frames[-1]
    p_now = int(now.ids[np.flatnonzero(now.track_ids == t_lh)[0]])  # its tracklet of now
    assert desk.inbox.submit(Correction("release", p_now, reply=replies.append)) is None
    rt.observe(rt.handle_frame(next(frames)))
    assert replies[-1].applied and desk.pins.get(t_lh) is None and desk.pins.get(t_le) is not None
