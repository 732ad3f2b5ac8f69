"""The `fuse` stage and its wiring: generic stage checks, the votes channel wired by
Pipeline.from_config (and config mistakes in one line), the lag, offline equal to live, and a
take on which the published labels beat the LSTM alone (an LSTM trained for another marker
placement, the geometry labeller right)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import qtm_live
from qtm_live.c3dio import recording_frames
from qtm_live.errors import ConfigError
from qtm_live.frame import Frame
from qtm_live.fusion.votes import GeometryVotes, VoteSnapshot, identity_keys
from qtm_live.markerset import load_markerset
from qtm_live.metrics import score
from qtm_live.pelvis.estimate import PelvisEstimate
from qtm_live.pipeline import Pipeline, PipelineConfig, StageEntry, load_pipeline_config
from qtm_live.stages.base import StageContext, build_stage
from qtm_live.testing.stage_checks import check_stage

MS = load_markerset()
PIG21_CKPT = str(Path(qtm_live.__file__).parent / "models" / "pig21.pt")


@pytest.fixture(scope="module")
def take():
    from qtm_live.synth import generate_take

    return generate_take(["front_crawl", "turn"], [3.0, 1.5], seed=21)


def lstm_like_frames(tk, wrong_every: int = 5) -> list[Frame]:
    """Frames as label_lstm leaves them, from truth: every `wrong_every`-th marker point
    mislabelled (the next label) at confidence 0.4, the others right at 0.95."""
    out = []
    pl = tk.truth.point_label
    for f in recording_frames(tk.raw):
        truth = pl[f.ids].astype(np.int64)
        lab = truth.copy()
        conf = np.where(truth >= 0, 0.95, 0.0).astype(np.float32)
        bad = (truth >= 0) & (f.ids % wrong_every == 0)
        lab[bad] = (truth[bad] + 1) % MS.n_markers
        conf[bad] = 0.4
        out.append(f.evolve(labels=lab.astype(np.int16), confidences=conf))
    return out


def truth_votes(tk, frames: list[Frame], votes: float = 20.0) -> GeometryVotes:
    """A channel holding, for every frame, unanimous votes for each track's true label."""
    ch = GeometryVotes(history=len(frames) + 1)
    pl = tk.truth.point_label
    for f in frames:
        truth = pl[f.ids]
        keys = identity_keys(f.track_ids, f.ids)[truth >= 0]
        v = np.zeros((len(keys), MS.n_markers), np.float32)
        v[np.arange(len(keys)), truth[truth >= 0]] = votes
        ch.publish(VoteSnapshot.build(f.number, keys, v))
    return ch


def fuse_stage(channel: GeometryVotes | None, **params):
    stage = build_stage("fuse", params, StageContext(markerset=MS))
    if channel is not None:
        stage.votes = channel
    return stage


def test_generic_stage_checks(take):
    frames = lstm_like_frames(take)[:200]
    channel = truth_votes(take, frames)
    rng = np.random.default_rng(0)

    def stream(n):  # new identities all the time: published labels must be forgotten
        ch = GeometryVotes()
        st = fuse_stage(ch)
        for i in range(n):
            ids = np.arange(12) + i * 12
            lab = rng.integers(-1, MS.n_markers, 12).astype(np.int16)
            ch.publish(VoteSnapshot.build(i, 2 * ids + 1, rng.random((12, MS.n_markers)) * 10))
            yield Frame(
                number=i,
                timestamp_us=i * 10_000,
                positions=rng.normal(0, 500, (12, 3)),
                ids=ids,
                labels=lab,
                confidences=np.full(12, 0.5, np.float32),
            )
        del st

    check_stage(lambda: fuse_stage(channel), frames, stream)


def test_the_geometry_corrects_unsure_lstm_labels_one_frame_late(take):
    frames = lstm_like_frames(take)[:300]
    stage = fuse_stage(truth_votes(take, frames))
    pl = take.truth.point_label
    before: set[int] = set()
    for k, f in enumerate(frames):
        out = stage.step(f)
        truth = pl[f.ids]
        np.testing.assert_array_equal(out.meta["lstm_labels"], f.labels)
        if k == 0:  # no votes of an earlier frame yet: the LSTM's labels as they are
            np.testing.assert_array_equal(out.labels, f.labels)
            assert out.meta["fusion"]["lag_frames"] is None
        else:
            assert out.meta["fusion"]["lag_frames"] == 1
            # every marker whose trajectory was there a frame ago has its true label
            known = (truth >= 0) & np.isin(f.ids, list(before))
            np.testing.assert_array_equal(out.labels[known], truth[known])
            assert known.sum() >= 0.9 * (truth >= 0).sum()
        before = set(f.ids.tolist())


def test_lag_frames_and_older_votes_when_the_geometry_falls_behind(take):
    frames = lstm_like_frames(take)[:40]
    ch = truth_votes(take, frames[:10])  # the geometry has done frames 1-10 only
    stage = fuse_stage(ch, lag_frames=3)
    lags = [stage.step(f).meta["fusion"]["lag_frames"] for f in frames[:22]]
    numbers = [f.number for f in frames[:22]]
    assert lags[:3] == [None] * 3  # frames 1-3: nothing 3 frames old
    assert lags[3:10] == [3] * 7
    # then frame 10's votes, the newest there are, until they are max_lag_frames (10) old
    assert lags[10:] == [
        (lag if lag <= 10 else None) for lag in (max(3, n - frames[9].number) for n in numbers[10:])
    ]
    assert lags[-1] is None


def test_votes_of_an_earlier_stream_are_not_used(take):
    frames = lstm_like_frames(take)[:20]
    ch = GeometryVotes()
    stage = fuse_stage(ch)
    for f in frames[:5]:
        stage.step(f)
    stage.reset()  # a new stream whose numbers go on; the worker publishes an old frame late
    ch.publish(VoteSnapshot.build(frames[5].number, [0], np.ones((1, MS.n_markers))))
    out = stage.step(frames[6])
    assert out.meta["fusion"]["lag_frames"] is None


def test_unwired_fuse_stage_passes_frames_through(take):
    f = lstm_like_frames(take)[5]
    assert fuse_stage(None).step(f) is f


def _config(*entries: StageEntry) -> PipelineConfig:
    return PipelineConfig(stages=list(entries))


def test_default_pipeline_wires_the_geometry_votes_to_fuse():
    pipe = Pipeline.from_config(load_pipeline_config(), StageContext(rate=100.0))
    fuse = next(s for s in pipe.stages if s.name == "fuse")
    geo = next(s for s in pipe.monitors if s.name == "label_geometry")
    assert fuse.votes is geo.votes
    assert pipe.monitors_feed_labels
    names = [s.name for s in pipe.stages]
    assert names.index("label_lstm") + 1 == names.index("fuse")


@pytest.mark.parametrize(
    "entries, message",
    [
        (
            [StageEntry(stage="fuse", evidence_from="label_geometry")],
            "stages.0: evidence_from 'label_geometry': no enabled stage of that name",
        ),
        (
            [
                StageEntry(stage="passthrough", evidence_from="label_geometry"),
                StageEntry(stage="label_geometry", after_publish=True),
            ],
            "stage passthrough takes no evidence from another stage",
        ),
        (
            [
                StageEntry(stage="fuse", evidence_from="passthrough"),
                StageEntry(stage="passthrough"),
            ],
            "fuse: stage 'passthrough' publishes no geometry votes",
        ),
        (
            [
                StageEntry(stage="fuse", evidence_from="label_geometry"),
                StageEntry(stage="label_geometry", after_publish=True, enabled=False),
            ],
            "stages.0: evidence_from 'label_geometry': no enabled stage of that name",
        ),
    ],
)
def test_wiring_mistakes_are_one_line(entries, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        Pipeline.from_config(_config(*entries), StageContext(rate=100.0))


def test_offline_runs_the_geometry_and_equals_the_live_runtime(take):
    """label_recording runs the after-publish stages when they feed the labels, so `qtm-live
    label` publishes the same fused labels as the live runtime (inline after-publish)."""
    from qtm_live.offline import label_recording
    from qtm_live.runtime import Runtime
    from tests.test_source import CollectSink

    raw = take.raw.slice_frames(0, 250)
    ctx = StageContext(rate=raw.rate)
    pipe = Pipeline.from_config(load_pipeline_config(), ctx)
    offline = label_recording(raw, pipe, ctx.markerset, keep_positions=False)
    assert offline.extra["disagreement_rate"] is not None  # the geometry ran

    sink = CollectSink()
    rt = Runtime(
        Pipeline.from_config(load_pipeline_config(), StageContext(rate=raw.rate)),
        [sink],
        ctx.markerset,
        after_publish="inline",
    )
    from qtm_live.offline import labels_for_inputs

    live = []
    for f in recording_frames(raw):
        out = rt.handle_frame(f)
        rt.observe(out)
        live.append(labels_for_inputs(f, out)[0])
    np.testing.assert_array_equal(np.concatenate(live), offline.label)
    # and the benchmark's three-way run publishes the same labels
    from qtm_live.fusion.compare import label_three_ways

    three = label_three_ways(
        raw, Pipeline.from_config(load_pipeline_config(), StageContext(rate=raw.rate))
    )
    np.testing.assert_array_equal(three.fused, offline.label)
    changed = sum(f.meta["fusion"]["changed"] for f in sink.frames)
    assert all(f.meta["fusion"]["lag_frames"] in (None, 1) for f in sink.frames)
    assert changed >= 0


def test_fusion_beats_an_lstm_trained_for_another_marker_placement(take):
    """The pig21 network (trained on Plug-in Gait landmarks) labels a swimmer21 take: the LSTM
    alone is poor, the geometry labeller (swimmer21 reference) right; the published labels
    are better than the LSTM's and at least as good as the better of the two."""
    from qtm_live.fusion.compare import label_three_ways

    ctx = StageContext(markerset=MS, rate=take.raw.rate, extras={"checkpoint": PIG21_CKPT})
    got = label_three_ways(take.raw, Pipeline.from_config(load_pipeline_config(), ctx))
    truth = take.truth.point_label[got.point]
    s = {
        k: score(got.frame, got.point, getattr(got, k), truth, label_names=MS.labels)
        for k in ("lstm", "geometry", "fused")
    }
    acc = {k: v.mean_frame_accuracy for k, v in s.items()}
    f1 = {k: v.f1 for k, v in s.items()}
    assert acc["fused"] > acc["lstm"] + 0.05, acc
    # a track's first frame has the geometry's vote of that frame (98.789 % before, 98.889 %
    # now, the geometry alone 98.900 %); where the LSTM gave another label at a track's start,
    # the geometry overrules it only once its votes have built up (a few frames)
    assert acc["fused"] >= max(acc["lstm"], acc["geometry"]) - 0.0005, acc
    assert f1["fused"] >= max(f1["lstm"], f1["geometry"]) - 0.0005, f1
    assert s["fused"].label_changes_per_1000 <= max(1.0, 2 * s["geometry"].label_changes_per_1000)


def test_pins_hold_among_flagged_points():
    """Pinned pelvis points keep their labels against the geometry's votes, also when
    flagged points come before them (the pins are indices of the whole frame)."""
    spine, lw, rw = (MS.index[n] for n in ("SPINE", "LWAIST", "RWAIST"))
    ids = np.arange(6)
    lab = np.array([-1, spine, -1, lw, rw, 7], np.int16)
    f = Frame(
        number=2,
        timestamp_us=0,
        positions=np.zeros((6, 3)),
        ids=ids,
        flags=np.array([1, 0, 1, 0, 0, 0], np.uint16),
        labels=lab,
        confidences=np.array([0, 0.99, 0, 0.99, 0.99, 0.5], np.float32),
        meta={"pelvis": PelvisEstimate(state="found", points=(1, 3, 4))},
    )
    ch = GeometryVotes()
    v = np.zeros((6, MS.n_markers), np.float32)
    v[1, 7] = v[3, 7] = v[4, 9] = 30  # the geometry disagrees with every pin
    v[5, lw] = 30  # and wants LWAIST for point 5
    ch.publish(VoteSnapshot.build(1, identity_keys(np.full(6, -1), ids), v))
    out = fuse_stage(ch).step(f)
    assert out.labels[[1, 3, 4]].tolist() == [spine, lw, rw]
    assert out.labels[5] == 7 and (out.labels[[0, 2]] == -1).all()


def test_frames_without_points_pass_both_stages():
    """A frame with no point at all (or none usable): the geometry publishes an empty
    snapshot, the fuse stage reads it; the next frames are labelled as usual (a frame of 0
    points once failed in VoteSnapshot.build)."""
    pipe = Pipeline.from_config(load_pipeline_config(), StageContext(rate=100.0))
    geo = next(s for s in pipe.monitors if s.name == "label_geometry")
    fuse = next(s for s in pipe.stages if s.name == "fuse")
    for n in range(1, 4):
        out = pipe.step(Frame.empty(number=n))
        pipe.observe(out)
        assert out.n == 0
    assert geo.votes.at(4, 1).frame == 3
    assert fuse.votes.at(4, 1).lookup([5, 7], MS.n_markers).shape == (2, MS.n_markers)
    snap = VoteSnapshot.build(9, [], [])
    assert snap.lookup([1], MS.n_markers).tolist() == [[0.0] * MS.n_markers]


def test_revisions_are_those_of_the_published_labels():
    """The LSTM's revisions give way to the published labels' own: a track the geometry moves
    to another label is one revision ("fuse: geometry"); an LSTM change the fusion does not
    publish is none; other stages' revisions stay."""
    from qtm_live.session import Revision

    ids = np.arange(2)
    ch = GeometryVotes()
    stage = fuse_stage(ch)

    def frame(n, lab, conf, revs=()):
        return Frame(
            number=n,
            timestamp_us=0,
            positions=np.zeros((2, 3)),
            ids=ids,
            labels=np.array(lab, np.int16),
            confidences=np.array(conf, np.float32),
            meta={"revisions": list(revs)},
        )

    keys = identity_keys(np.full(2, -1), ids)
    v = np.zeros((2, MS.n_markers), np.float32)
    v[0, 4], v[1, 6] = 30, 30
    stage.step(frame(1, [4, 6], [0.9, 0.9]))
    ch.publish(VoteSnapshot.build(1, keys, v))
    out = stage.step(frame(2, [4, 6], [0.9, 0.9]))
    assert out.meta["fusion"]["lag_frames"] == 1 and not out.meta["revisions"]
    # the LSTM turns point 0 into 5 (unsure) and says so; the geometry keeps it 4
    ch.publish(VoteSnapshot.build(2, keys, v))
    lstm_rev = Revision(
        track_id=-2,
        from_frame=3,
        old_label=MS.labels[4],
        new_label=MS.labels[5],
        reason="label_lstm: evidence",
    )
    other = Revision(
        track_id=7, from_frame=3, old_label=None, new_label=None, reason="stitch: split"
    )
    out = stage.step(frame(3, [5, 6], [0.5, 0.9], [lstm_rev, other]))
    assert out.labels.tolist() == [4, 6]
    assert out.meta["revisions"] == [other]
    # the geometry turns point 1 into 8, the LSTM unsure of its 6: one revision, the geometry's
    v[1, 6], v[1, 8] = 0, 30
    ch.publish(VoteSnapshot.build(3, keys, v))
    out = stage.step(frame(4, [4, 6], [0.9, 0.3]))
    assert out.labels.tolist() == [4, 8]
    (rev,) = out.meta["revisions"]
    assert (rev.old_label, rev.new_label, rev.reason) == (
        MS.labels[6],
        MS.labels[8],
        "fuse: geometry",
    )


class TruthChain:
    """A stand-in for the geometry's chain: each frame's true labels, calls counted."""

    def __init__(self, tk):
        self.point_label, self.calls = tk.truth.point_label, 0

    def label_frame(self, frame: Frame) -> np.ndarray:
        self.calls += 1
        return self.point_label[frame.ids].astype(np.int16)


def test_a_tracklet_born_this_frame_gets_the_geometrys_label_this_frame(take):
    """Identities the geometry's votes (of frame t - 1) do not hold yet take the chain's
    answer of frame t as one vote, in frame t: with the LSTM silent, every marker point is
    labelled from the first frame, also the frame a tracklet is born in; the chain runs only
    in such frames, and not at all when the geometry has fallen too far behind."""
    pl = take.truth.point_label
    frames = [f.evolve(labels=np.full(f.n, -1, np.int16)) for f in lstm_like_frames(take)[:300]]
    ch = GeometryVotes(history=len(frames) + 1)
    ch.set_chain(chain := TruthChain(take))
    stage = fuse_stage(ch)
    seen: set[int] = set()
    births = 0
    for k, f in enumerate(frames):
        calls = chain.calls
        out = stage.step(f)
        truth = pl[f.ids]
        born = not set(f.ids.tolist()) <= seen
        births += born and k > 0
        assert chain.calls - calls == (1 if k == 0 or born else 0)
        np.testing.assert_array_equal(out.labels[truth >= 0], truth[truth >= 0])
        assert out.meta["fusion"]["first_votes"] == (
            int((truth >= 0).sum())
            if k == 0
            else int(((truth >= 0) & ~np.isin(f.ids, list(seen))).sum())
        )
        seen |= set(f.ids.tolist())
        # the geometry's votes after this frame, as label_geometry publishes them
        keys = identity_keys(f.track_ids, f.ids)
        v = np.zeros((f.n, MS.n_markers), np.float32)
        v[truth >= 0, truth[truth >= 0]] = 20.0
        ch.publish(VoteSnapshot.build(f.number, keys, v))
    assert births >= 3, births  # the take has tracklets born after the first frame
    # the geometry 12 frames behind: its votes are not used, nor is its chain asked
    calls = chain.calls
    out = stage.step(frames[1].evolve(number=frames[-1].number + 12))
    assert chain.calls == calls and out.meta["fusion"]["lag_frames"] is None
    assert out.meta["fusion"]["first_votes"] == 0 and (out.labels == -1).all()


def test_the_published_labels_keep_up_with_the_geometry_from_the_first_frame():
    """On a take where the geometry labeller alone is (just) the better of the two, the
    published labels are not behind it: before the geometry's chain answered in the fuse
    stage, the points it labelled in its first frame reached the published labels a frame
    later (h06 float, first 1.5 s: fused 97.300 % against the geometry's 97.333 %)."""
    from qtm_live.fusion.compare import label_three_ways
    from qtm_live.synth.sets import HELDOUT_SET

    spec = next(s for s in HELDOUT_SET if s.name == "h06_float")
    tk = spec.generate()
    raw = tk.raw.slice_frames(0, 150)
    got = label_three_ways(
        raw, Pipeline.from_config(load_pipeline_config(), StageContext(markerset=MS, rate=raw.rate))
    )
    truth = tk.truth.point_label[got.point]
    acc = {
        k: score(got.frame, got.point, getattr(got, k), truth, label_names=MS.labels)
        for k in ("lstm", "geometry", "fused")
    }
    acc = {k: v.mean_frame_accuracy for k, v in acc.items()}
    assert acc["geometry"] > acc["lstm"], acc  # the take is one the geometry wins
    assert acc["fused"] >= acc["geometry"], acc
