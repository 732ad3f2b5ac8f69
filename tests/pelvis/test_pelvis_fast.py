"""The calibrated short cut: a triangle matching the subject's own pelvis tightly is reported
after a few frames together, instead of the full min_common_s history, and nothing else is."""

from __future__ import annotations

import numpy as np
import pytest

from qtm_live.c3dio import Recording, read_c3d
from qtm_live.frame import Frame
from qtm_live.markerset import load_markerset
from qtm_live.pelvis import scenarios, scoring
from qtm_live.stages.base import StageContext
from qtm_live.stages.pelvis import PelvisStage
from tests.stages.test_pelvis_stage import ROLES, body_stream, roles_of, run

MS = load_markerset()


def tpose_calibration(n: int = 50, seed: int = 0) -> Recording:
    """A labelled calibration trial of the marker set's T-pose, with 0.5 mm jitter."""
    rng = np.random.default_rng(seed)
    pos = MS.tpose_array[None] + rng.normal(scale=0.5, size=(n, MS.n_markers, 3))
    return Recording(
        labels=list(MS.labels),
        rate=100.0,
        positions=pos.astype(np.float32),
        residuals=np.ones((n, MS.n_markers), np.float32),
        source="tpose",
    )


def first_found(outs, truth) -> int:
    return next(
        i
        for i, (o, tr) in enumerate(zip(outs, truth))
        if o.meta["pelvis"].state == "found" and roles_of(o, tr) == list(ROLES)
    )


def test_calibrated_subject_is_found_within_a_few_frames():
    frames, truth = body_stream(40)
    ctx = StageContext(markerset=MS, calibration=tpose_calibration())
    fast = run(PelvisStage(context=ctx), frames)
    slow = run(
        PelvisStage(PelvisStage.Params(fast_common_s=0, start_common_s=0.1), context=ctx), frames
    )
    assert first_found(fast, truth) <= 3
    assert first_found(slow, truth) >= 9  # the full history, 0.1 s at 100 Hz
    for o, tr in zip(fast, truth):  # nothing else is ever reported, and sides are right
        got = roles_of(o, tr)
        assert all(g is None or g == r for g, r in zip(got, ROLES))


def test_weaker_short_cut_without_calibration():
    # Subject size unknown: 0.05 s together, a close template fit and the majority axis.
    frames, truth = body_stream(40)
    ctx = StageContext(markerset=MS)
    fast = run(PelvisStage(context=ctx), frames)
    slow = run(
        PelvisStage(PelvisStage.Params(fast_uncal_common_s=0, start_common_s=0.1), context=ctx),
        frames,
    )
    assert first_found(fast, truth) <= 5
    assert first_found(slow, truth) >= 9
    for o, tr in zip(fast, truth):
        got = roles_of(o, tr)
        assert all(g is None or g == r for g, r in zip(got, ROLES))


def test_a_lone_triangle_of_the_subjects_shape_is_not_taken():
    # The exact calibrated triangle, rigid, but with no body around it: the template fails.
    tri = MS.tpose_array[list(ROLES)]
    rng = np.random.default_rng(1)
    noise = rng.normal(scale=700.0, size=(15, 3)) + np.array([0, 0, 2000.0])
    frames = []
    for t in range(30):
        p = np.concatenate([tri + np.array([3.0 * t, 0, 2000.0]), noise])
        frames.append(Frame(number=t, timestamp_us=t * 10_000, positions=p, ids=np.arange(len(p))))
    for cal in (tpose_calibration(), None):
        ctx = StageContext(markerset=MS, calibration=cal)
        outs = run(PelvisStage(context=ctx), frames)
        assert all(o.meta["pelvis"].state == "searching" for o in outs)


@pytest.mark.parametrize(
    "name", ["qualisys_gait_cgm2_1_swimmer21.c3d", "qualisys_isb_200hz_swimmer21.c3d"]
)
def test_real_take_found_sooner_and_no_false_triangles(shared_c3d, name):
    rec = read_c3d(shared_c3d(name))
    cal = rec.slice_frames(0, rec.n_frames // 3)
    sc = scenarios.from_labelled(rec, MS, seed=3, calibration=cal, mean_tracklet_s=1.5)
    ctx = StageContext(markerset=MS, rate=rec.rate, calibration=cal)
    got = {}
    for key, params in (("fast", {}), ("slow", {"fast_common_s": 0, "start_common_s": 0.1})):
        stage = PelvisStage(PelvisStage.Params(**params), context=ctx)
        got[key] = scoring.score(
            run(stage, sc.frames), sc.point_truth, sc.pelvis_true, ROLES, stage.ref, sc.rate
        )
    fast, slow = got["fast"], got["slow"]
    assert fast.frames_false == 0
    assert fast.labels_right_rate >= 0.995
    assert fast.cases_found == fast.cases
    assert np.median(fast.delays) < np.median(slow.delays)
    assert max(fast.delays) <= max(4, round(0.02 * rec.rate) + 1)


def test_a_new_pelvis_is_reported_within_a_few_frames_without_calibration():
    # Nothing tracked: a triangle passing every test on start_common_s (3 frames here) is
    # reported then, not after the full min_common_s history (10 frames).
    frames, truth = body_stream(40)
    ctx = StageContext(markerset=MS)
    params = PelvisStage.Params(fast_uncal_common_s=0)
    early = run(PelvisStage(params, context=ctx), frames)
    late = run(PelvisStage(params.model_copy(update={"start_common_s": 0.1}), context=ctx), frames)
    assert first_found(early, truth) <= 3
    assert first_found(late, truth) >= 9


def test_a_provisional_pelvis_failing_its_full_history_is_dropped_and_banned():
    # The spine marker stays rigid with the waists for the first frames, then drifts away from
    # them: a provisional start takes it, the check on the full history drops it.
    frames, truth = body_stream(40)
    spine, waists = ROLES[0], ROLES[1:]
    for t, (f, tr) in enumerate(zip(frames, truth)):
        s = int(np.flatnonzero(tr == spine)[0])
        w = [int(np.flatnonzero(tr == r)[0]) for r in waists]
        pos = f.positions.copy()
        centre = pos[w].mean(axis=0)
        pos[s] = centre + (pos[s] - centre) * (1.0 + 0.03 * max(0, t - 2))
        frames[t] = Frame(number=f.number, timestamp_us=f.timestamp_us, positions=pos, ids=f.ids)
    stage = PelvisStage(
        PelvisStage.Params(fast_uncal_common_s=0), context=StageContext(markerset=MS)
    )
    outs = run(stage, frames)
    assert first_found(outs, truth) <= 3
    later = [roles_of(o, tr) for o, tr in zip(outs[15:], truth[15:])]
    assert all(r[0] != spine for r in later)  # the drifting marker is never the spine again
    assert stage.tracker.banned  # its points are banned for forget_s
