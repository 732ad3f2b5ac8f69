"""`qtm-live reprocess DIR`: hindsight labels for a recorded session, the changes from what was
shown live, the `reprocessed` event, and the C3D and QTM TSV exports (issue 19, item 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qtm_live.c3dio import read_c3d
from qtm_live.cli import main
from qtm_live.markerset import load_markerset
from qtm_live.pipeline import Pipeline, load_pipeline_config
from qtm_live.reprocess import session_dir as sd
from qtm_live.reprocess.tsv import HEADER_KEYS, read_tsv
from qtm_live.session import SessionEvent
from qtm_live.stages.base import StageContext

# one session, recorded and reprocessed once for the module: two runs of the live pipeline
# and the geometry labeller over 4 s of take (about 10 s on an idle 2-core machine)
pytestmark = pytest.mark.slow

START = 1.8e9  # the session's wall time: 2027-01-15 08:00 UTC


def record_session(path, raw, markerset, checkpoint=None) -> np.ndarray:
    """A session directory as `qtm-live run --record DIR` leaves it, made offline from `raw`
    by the live pipeline; returns the live label of each sample of `raw` (frames, points).
    The one place that writes sessions: the recorder's own writer
    (qtm_live/recording/session_writer.py), fed frame by frame as the live loop feeds it
    (raw.c3d holds point slots and QTM ids, docs/recording.md)."""
    extras = {"checkpoint": checkpoint} if checkpoint else {}
    ctx = StageContext(markerset=markerset, rate=raw.rate, extras=extras)
    pipeline = Pipeline.from_config(load_pipeline_config(), ctx)
    event = SessionEvent("session", frame=raw.first_frame, data={"source": "test"}, wall_time=START)
    from qtm_live.c3dio import recording_frames
    from qtm_live.offline import labels_for_inputs
    from qtm_live.recording.session_writer import SessionFiles
    from qtm_live.session import SessionInfo

    info = SessionInfo(markerset=markerset, rate=raw.rate, source="test", session_id=1)
    files = SessionFiles(path, info, start_time=START, point_cap=128)
    files.add_event(event.as_dict())
    live = np.full((raw.n_frames, raw.n_points), -1, np.int16)
    pipeline.reset()
    for i, frame in enumerate(recording_frames(raw)):
        files.add_raw(frame)
        out = pipeline.step(frame)
        pipeline.observe(out)
        files.add_published(out)
        live[i, frame.ids] = labels_for_inputs(frame, out)[0]
    files.close("test", START + raw.n_frames / raw.rate)
    return live


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from qtm_live.synth import generate_take

    take = generate_take(["front_crawl", "backstroke"], [2.0, 2.0], seed=11)
    ms = load_markerset()
    path = tmp_path_factory.mktemp("session") / "2026-12-16T20-00-00"
    live = record_session(path, take.raw, ms)
    events_before = len((path / sd.EVENTS).read_text().splitlines())
    out = path.parent / "exports"
    out.mkdir()
    argv = ["reprocess", str(path), "-o", str(out / "take.c3d"), "--tsv", str(out / "take.tsv")]
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv)
    return {
        "path": path,
        "take": take,
        "ms": ms,
        "live": live,
        "events_before": events_before,
        "code": code,
        "stdout": buf.getvalue(),
        "c3d": out / "take.c3d",
        "tsv": out / "take.tsv",
    }


def _accuracy(labels, raw, truth) -> float:
    f, p = np.nonzero(raw.present)
    return float(np.mean(labels[f, p] == np.asarray(truth)[p]))


def test_live_labels_read_back_from_labelled_c3d(session):
    """What was shown live, read from labelled.c3d by position, is the live run's labels on
    every sample it published as measured."""
    raw = session["take"].raw
    back = sd.live_labels(raw, read_c3d(session["path"] / sd.LABELLED), list(session["ms"].labels))
    live = session["live"]
    assert (live >= 0).sum() > 0.3 * raw.present.sum()  # a real take, labelled
    assert np.array_equal(back, live)


def test_reprocess_changes_labels_only_where_it_is_right_to(session):
    """Accuracy goes up, the changes are corrections: those that make a right live label
    wrong are counted and few (at most 2 % of the changes, 0.05 % of the samples)."""
    s = session
    assert s["code"] == 0, s["stdout"]
    raw, truth = s["take"].raw, s["take"].truth.point_label
    event = json.loads((s["path"] / sd.EVENTS).read_text().splitlines()[-1])
    out = read_c3d(s["c3d"])
    # the reprocessed label of each raw sample, read back from the export by position
    new = sd.live_labels(raw, out, list(s["ms"].labels))
    live = s["live"]
    f, p = np.nonzero(raw.present)
    t = np.asarray(truth)[p]
    changed = live[f, p] != new[f, p]
    wrong = changed & (live[f, p] == t)
    right = changed & (new[f, p] == t)
    assert changed.sum() > 0  # a trajectory's first frames at least: live needs them to decide
    assert _accuracy(new, raw, truth) > _accuracy(live, raw, truth)
    assert right.sum() >= 0.9 * changed.sum()
    assert wrong.sum() <= max(2, 0.02 * changed.sum()) and wrong.sum() <= 0.0005 * f.size
    assert event["changed"] == int(changed.sum())


def test_reprocessed_event_and_printed_changes(session):
    s = session
    lines = (s["path"] / sd.EVENTS).read_text().splitlines()
    assert len(lines) == s["events_before"] + 1  # appended, not overwritten
    assert json.loads(lines[0])["kind"] == "session"
    event = json.loads(lines[-1])
    assert event["kind"] == "reprocessed" and {"frame", "wall_time"} <= event.keys()
    assert event["compared_with"] == sd.LABELLED
    assert sum(n for _, _, n in event["transitions"]) == event["changed"]
    per = event["per_label"]
    assert (
        sum(v["lost"] for v in per.values())
        + sum(n for o, _, n in event["transitions"] if o == "-")
        == event["changed"]
    )
    assert f"{event['changed']} of {event['samples']} samples changed" in s["stdout"]
    old, new, n = event["transitions"][0]
    assert f"{old:>10} -> {new:<10} {n} samples" in s["stdout"]


def test_c3d_export_flags_gap_filled_samples(session):
    """The labelled trajectories: measured samples are raw points, filled ones residual 0
    and only in gaps of at most 0.1 s, missing ones -1."""
    s = session
    raw = s["take"].raw
    out = read_c3d(s["c3d"])
    assert out.labels == list(s["ms"].labels) and out.n_frames == raw.n_frames
    measured = out.residuals > 0
    filled = out.residuals == 0
    assert filled.any() and measured.sum() > 10 * filled.sum()
    # every measured sample is a raw point of that frame
    for fr, m in zip(*np.nonzero(measured[::7])):
        fr *= 7
        d = np.linalg.norm(raw.positions[fr] - out.positions[fr, m], axis=1)
        assert np.nanmin(d) < 1e-3
    # filled samples sit in short gaps between measured samples
    for m in range(out.n_points):
        col = np.concatenate([[False], filled[:, m], [False]]).astype(np.int8)
        edges = np.flatnonzero(np.diff(col))
        for a, b in zip(edges[0::2], edges[1::2]):
            assert b - a <= 10 and measured[a - 1, m] and measured[b, m]
    assert np.all(np.isnan(out.positions[out.residuals < 0]))


def test_tsv_export_reads_back(session):
    """QTM's TSV 3D layout: the header lines in QTM's order, Frame/Time, X Y Z per marker;
    read back it is the C3D export (positions to the 0.001 mm written)."""
    s = session
    rec, header = read_tsv(s["tsv"])
    c3d = read_c3d(s["c3d"])
    lines = s["tsv"].read_text().splitlines()
    assert [ln.split("\t")[0] for ln in lines[: len(HEADER_KEYS)]] == list(HEADER_KEYS)
    columns = ["Frame", "Time"] + [f"{n} {a}" for n in c3d.labels for a in "XYZ"]
    assert lines[len(HEADER_KEYS)].split("\t") == columns
    assert header["NO_OF_FRAMES"] == [str(c3d.n_frames)] and header["FREQUENCY"] == ["100"]
    assert header["DATA_INCLUDED"] == ["3D"] and header["MARKER_NAMES"] == c3d.labels
    assert header["TIME_STAMP"][0].startswith("2027-01-15")  # the session event's wall time
    types = dict(zip(header["MARKER_NAMES"], header["TRAJECTORY_TYPES"]))
    for m, name in enumerate(c3d.labels):
        has_fill = (c3d.residuals[:, m] == 0).any()
        assert types[name] == ("Mixed" if has_fill else "Measured"), name
    assert rec.first_frame == c3d.first_frame and rec.rate == c3d.rate
    both = ~np.isnan(c3d.positions[..., 0])
    assert np.array_equal(~np.isnan(rec.positions[..., 0]), both)
    assert np.allclose(rec.positions[both], c3d.positions[both], atol=6e-4)
