"""The `coach` stage: passes of a synthetic swimmer detected in a labelled stream and reported
as session events with the right figures; the generic stage checks; a pass still open when
the take ends or the stream rewinds reported by the pipeline and the runtime; offline
`qtm-live label --passes`."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from qtm_live.coaching.swimmers import Swimmer, labelled_frames, parametric_swimmer
from qtm_live.pipeline import Pipeline
from qtm_live.session import SessionEvent
from qtm_live.stages.base import StageContext, build_stage
from qtm_live.synth import generate_motion
from qtm_live.testing import stage_checks as sc

RATE = 100.0
SW = Swimmer(stroke_hz=0.7, speed_m_s=1.2, heading_deg=10.0)


def coach(**params):
    return build_stage("coach", params, StageContext(rate=RATE))


@functools.cache
def two_pass_take() -> tuple:
    """12 s of the parametric swimmer, seen in frames 100-499 and 650-1099 (two passes of 4.0
    and 4.5 s, the swimmer gone from the volume in between and at both ends)."""
    markers = parametric_swimmer(SW, 12.0, RATE)
    visible = np.zeros(len(markers), bool)
    visible[99:499] = visible[649:1099] = True  # frame numbers start at 1
    return tuple(labelled_frames(markers, RATE, visible=visible))


def events_of(outputs, kind=None):
    evs = [e for f in outputs for e in f.meta.get("events", ())]
    return [e for e in evs if kind is None or e.kind == kind]


def test_two_passes_with_a_gap_are_two_pass_events_with_their_figures():
    stage = coach()
    outputs = [stage.step(f) for f in two_pass_take()]
    assert stage.end_take() == []  # both passes ended inside the take
    started = events_of(outputs, "pass_started")
    passes = events_of(outputs, "pass")
    assert [e.data["start_frame"] for e in started] == [100, 650]
    assert [(e.data["start_frame"], e.data["end_frame"]) for e in passes] == [
        (100, 499),
        (650, 1099),
    ]
    assert [e.frame for e in passes] == [499, 1099]
    # reported on the first frame the pelvis had been missing for more than leave_s (0.5 s)
    carrying = [
        f.number for f in outputs if any(e.kind == "pass" for e in f.meta.get("events", ()))
    ]
    assert carrying == [550, 1150]
    for ev, seconds in zip(passes, (4.0, 4.5)):
        d = ev.data
        assert d["duration_s"] == pytest.approx(seconds, abs=0.011)
        assert d["stroke_rate_cpm"] == pytest.approx(60 * SW.stroke_hz, abs=0.6)
        assert d["speed_m_s"] == pytest.approx(SW.speed_m_s, rel=0.02)
        assert d["stroke_length_m"] == pytest.approx(SW.speed_m_s / SW.stroke_hz, rel=0.03)
        assert d["reason"] == "left"
        json.dumps(d, allow_nan=False)  # the recorder and the WebSocket send it as JSON
    assert [e.data["pass"] for e in passes] == [1, 2]
    # every frame goes out with its points untouched
    for f_in, f_out in zip(two_pass_take(), outputs):
        assert np.array_equal(f_in.positions, f_out.positions)


def test_a_pass_open_at_the_take_end_is_reported_and_a_short_visit_is_not():
    markers = parametric_swimmer(SW, 6.0, RATE)
    visible = np.ones(len(markers), bool)
    visible[:100] = False
    visible[150:250] = False  # 0.5 s visit (frames 101-150): too short, then gone 1 s
    stage = coach()
    outputs = [stage.step(f) for f in labelled_frames(markers, RATE, visible=visible)]
    assert events_of(outputs, "pass") == []
    ended = stage.end_take()
    assert [(e.kind, e.data["start_frame"], e.data["end_frame"]) for e in ended] == [
        ("pass", 251, 600)
    ]
    assert ended[0].data["reason"] == "take_ended"
    assert stage.end_take() == []  # reported once


def test_synth_front_crawl_through_the_stage():
    m = generate_motion("front_crawl", 8.0, seed=11, stroke_rate=36.0, speed=1.1)
    visible = np.arange(m.n_frames) >= 150
    stage = coach()
    for f in labelled_frames(m.markers, m.rate, visible=visible):
        stage.step(f)
    (ev,) = stage.end_take()
    assert ev.data["stroke_rate_cpm"] == pytest.approx(36.0, abs=0.5)
    assert ev.data["speed_m_s"] == pytest.approx(1.1, rel=0.02)
    assert ev.data["ivv_percent"] == pytest.approx(100 * 0.15 / np.sqrt(2), abs=0.8)


def test_generic_stage_checks_with_passes_ending_inside_the_stream():
    frames = two_pass_take()[:700:2]  # every other frame: passes still end inside

    def factory():
        return build_stage("coach", {"leave_s": 0.3}, StageContext(rate=RATE))

    stage = factory()
    assert events_of([stage.step(f) for f in frames], "pass")  # the checks see a pass
    markers = parametric_swimmer(SW, 20.0, RATE)

    def stream(n: int):
        visible = (np.arange(n) // 700) % 2 == 0  # 7 s in, 7 s out, ...
        reps = -(-n // len(markers))
        return labelled_frames(np.tile(markers, (reps, 1, 1))[:n], RATE, visible=visible)

    sc.check_deterministic(factory, frames)
    sc.check_reset_equals_fresh(factory, frames)
    sc.check_input_not_mutated(factory, frames)
    sc.check_causal(factory, frames, cut=len(frames) * 2 // 3)  # cut inside the second pass
    # the buffer is preallocated at reset: no growth between 1000 and 3000 frames of passes
    sc.check_memory_bounded(factory, stream, short=1000, long=3000)


def test_pipeline_reports_the_open_pass_when_the_stream_rewinds():
    pipe = Pipeline([coach()])
    take = two_pass_take()[:950]  # the second pass is still open at frame 950
    outs = [pipe.step(f) for f in take]
    assert [e.data["end_frame"] for e in events_of(outs, "pass")] == [499]
    first_again = pipe.step(take[0])  # frame 1 again: a new stream
    (ev,) = events_of([first_again], "pass")
    assert (ev.data["start_frame"], ev.data["end_frame"], ev.data["pass"]) == (650, 950, 2)


def test_pass_figures_after_publishing_come_with_a_later_frame_unchanged():
    """With a pipeline that runs work after publishing (the live after-publish thread), the
    frame that ends a pass does not wait for its figures: they are computed there and the
    event, the same as computed in the stage, comes with the first frame after."""
    from qtm_live.after_publish import AfterPublishWorker

    alone = coach()
    inline = events_of([alone.step(f) for f in two_pass_take()], "pass")
    stage = coach()
    pipe = Pipeline([stage])
    stage.bind_pipeline(pipe)
    jobs = []
    pipe.run_jobs_on(lambda fn, *args: jobs.append((fn, args)))
    take = two_pass_take()
    outs = [pipe.step(f) for f in take[:551]]  # the first pass ends at frame 550
    assert events_of(outs, "pass") == [] and len(jobs) == 1
    fn, args = jobs.pop()
    fn(*args)  # the after-publish thread's turn
    (ev,) = events_of([pipe.step(take[551])], "pass")
    assert (ev.kind, ev.frame, ev.data) == (inline[0].kind, inline[0].frame, inline[0].data)
    # on the after-publish worker thread, paused while frames are labelled (as the runtime does)
    worker = AfterPublishWorker(lambda f: None).start()
    pipe.run_jobs_on(worker.call)
    worker.pause()
    outs = [pipe.step(f) for f in take[552:1151]]  # the second pass ends at frame 1150
    assert events_of(outs, "pass") == [] and worker.waiting == 0  # a job, not a frame
    worker.resume()
    assert worker.wait_idle(10.0)
    (ev,) = events_of([pipe.step(take[1151])], "pass")
    assert (ev.frame, ev.data) == (inline[1].frame, inline[1].data)
    worker.close()


def test_runtime_publishes_the_open_pass_when_the_take_ends():
    from qtm_live.markerset import load_markerset
    from qtm_live.runtime import Runtime
    from tests.test_source import CollectSink

    sink = CollectSink()
    rt = Runtime(Pipeline([coach()]), [sink], load_markerset())
    for f in two_pass_take()[:950]:
        rt.handle_frame(f)
    assert [e.kind for e in sink.events] == ["pass_started", "pass", "pass_started"]
    rt.end_take()
    assert isinstance(sink.events[-1], SessionEvent)
    assert sink.events[-1].kind == "pass" and sink.events[-1].data["end_frame"] == 950


def test_bad_params_are_refused():
    from qtm_live.errors import ConfigError

    with pytest.raises(ConfigError, match="coach"):
        build_stage("coach", {"min_pelvis_markers": 4}, StageContext(rate=RATE))
    with pytest.raises(ConfigError, match="coach"):
        build_stage("coach", {"leave": 1.0}, StageContext(rate=RATE))


def test_offline_label_writes_the_passes(tmp_path, capsys):
    """`qtm-live label --passes` runs the default pipeline, coach stage included, on a raw
    take: the front crawl part of the bundled take (thesis take 2 starts with 4 s of crawl)."""
    from qtm_live.c3dio import read_c3d, write_c3d
    from qtm_live.cli import main
    from tests.conftest import TEST_DATA

    raw = tmp_path / "crawl.c3d"
    write_c3d(raw, read_c3d(TEST_DATA / "synth_d02_front_crawl.c3d").slice_frames(0, 350))
    out = tmp_path / "passes.json"
    code = main(["label", str(raw), "--assignments", str(tmp_path / "a.csv"), "--passes", str(out)])
    assert code == 0
    passes = json.loads(out.read_text())
    assert len(passes) == 1 and passes[0]["reason"] == "take_ended"
    assert passes[0]["duration_s"] > 3.0
    assert 20.0 < passes[0]["stroke_rate_cpm"] < 60.0  # the take's first crawl: 26-50 cyc/min
    assert "pass 1: frames" in capsys.readouterr().out


def test_console_prints_a_pass_as_one_readable_line():
    import io

    from qtm_live.console import ConsoleSink

    out = io.StringIO()
    data = {"pass": 2, "start_frame": 650, "end_frame": 1099, "duration_s": 4.5}
    ConsoleSink(out).on_event(SessionEvent("pass", 1099, {**data, "speed_m_s": 1.2}))
    line = out.getvalue()
    assert line.startswith("event pass: pass 2: frames 650-1099 (4.5 s), 1.20 m/s, -, -, IVV -,")
    assert line.count("\n") == 1


def test_labels_outside_the_marker_set_are_ignored_not_a_crash():
    from qtm_live.frame import Frame

    stage = coach()
    spine = stage.context.markerset.index["SPINE"]
    f = Frame(
        number=1,
        timestamp_us=0,
        positions=np.arange(9.0).reshape(3, 3),
        ids=np.arange(3),
        labels=np.array([-1, 500, spine], np.int16),
    )
    out = stage.step(f)
    assert out is f  # nothing to report, the frame goes on as it came
    assert np.array_equal(stage._row[0], [6.0, 7.0, 8.0])  # SPINE's slot
    assert np.isnan(stage._row[1:]).all()
