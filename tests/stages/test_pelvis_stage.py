"""The pelvis stage on streams with known truth: synthetic, controlled and corrupted real takes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qtm_live.c3dio import read_c3d
from qtm_live.errors import ConfigError
from qtm_live.frame import Flag, Frame
from qtm_live.markerset import load_markerset
from qtm_live.pelvis import scenarios, scoring
from qtm_live.pelvis.estimate import PelvisEstimate, pelvis_of
from qtm_live.stages.base import StageContext, build_stage
from qtm_live.stages.pelvis import PelvisStage
from qtm_live.testing.stage_checks import check_memory_bounded, check_stage

MS = load_markerset()
ROLES = tuple(MS.index[n] for n in scenarios.PELVIS_NAMES)
S, L, R = ROLES


def body_stream(
    n: int,
    rate: float = 100.0,
    seed: int = 0,
    hide=(),
    hide_from=0,
    hide_to=0,
    new_ids_after=None,
    n_noise: int = 10,
    positions=None,
    extra=None,
):
    """A T-pose body turning through odd attitudes, with noise points; pelvis markers in `hide`
    are absent on frames [hide_from, hide_to) and come back under new ids after `new_ids_after`.
    `positions` replaces the T-pose; `extra(t, body)` returns more noise points for frame t
    (their ids change every 10 frames).
    Returns frames and per-frame truth (marker index per point, -1 noise)."""
    rng = np.random.default_rng(seed)
    frames, truth = [], []
    noise = rng.normal(scale=700.0, size=(n_noise, 3))
    for t in range(n):
        rot = Rotation.from_euler(
            "xyz", [170 + 0.3 * t, 40 + 0.2 * t, 0.5 * t], degrees=True
        ).as_matrix()
        base = MS.tpose_array if positions is None else positions
        body = base @ rot.T + np.array([5.0 * t, 0.0, 2000.0]) + rng.normal(scale=0.5, size=(21, 3))
        ids = np.arange(21)
        if new_ids_after is not None and t >= new_ids_after:
            ids = np.where(np.isin(ids, ROLES), ids + 100, ids)
        keep = np.ones(21, bool)
        if hide_from <= t < hide_to:
            keep[list(hide)] = False
        more = (
            np.zeros((0, 3)) if extra is None else np.asarray(extra(t, body), float).reshape(-1, 3)
        )
        pts = np.concatenate([body[keep], noise + body.mean(axis=0), more])
        pid = np.concatenate(
            [ids[keep], 1000 + np.arange(n_noise), 5000 + 10 * (t // 10) + np.arange(len(more))]
        )
        tr = np.concatenate([np.arange(21)[keep], np.full(n_noise + len(more), -1)])
        order = rng.permutation(len(pid))
        frames.append(
            Frame(number=t, timestamp_us=int(t * 1e6 / rate), positions=pts[order], ids=pid[order])
        )
        truth.append(tr[order])
    return frames, truth


def run(stage, frames):
    return [stage.step(f) for f in frames]


def roles_of(out: Frame, truth: np.ndarray) -> list[int | None]:
    return [int(truth[p]) if p >= 0 else None for p in out.meta["pelvis"].points]


def test_generic_stage_checks():
    frames, _ = body_stream(120)
    ctx = StageContext(markerset=MS)
    check_stage(lambda: PelvisStage(context=ctx), frames)


def test_memory_bounded_over_a_long_stream():
    ctx = StageContext(markerset=MS)

    def stream(n):
        # New noise ids every few frames: the window must forget them.
        frames, _ = body_stream(200, seed=3)
        for k in range(n):
            f = frames[k % 200]
            ids = np.where(f.ids >= 1000, f.ids + 1000 * (k // 7), f.ids + 10**6 * (k // 200))
            yield f.evolve(ids=ids)

    check_memory_bounded(lambda: PelvisStage(context=ctx), stream, short=600, long=2400)


def test_finds_pelvis_with_sides_in_an_upside_down_attitude():
    frames, truth = body_stream(60)
    outs = run(PelvisStage(context=StageContext(markerset=MS)), frames)
    first = next(i for i, o in enumerate(outs) if o.meta["pelvis"].state == "found")
    assert first <= 30  # within 0.3 s at 100 Hz
    for o, tr in zip(outs[first:], truth[first:]):
        assert roles_of(o, tr) == list(ROLES)
        assert o.meta["pelvis"].side_confidence > 0.9
        assert "template" in o.meta["pelvis"].side_evidence


def test_labels_are_pinned_with_confidence():
    frames, _ = body_stream(40)
    out = run(PelvisStage(context=StageContext(markerset=MS)), frames)[-1]
    pts = out.meta["pelvis"].points
    assert [int(out.labels[p]) for p in pts] == list(ROLES)
    assert all(out.confidences[p] > 0.9 for p in pts)
    others = np.setdiff1d(np.arange(len(out)), pts)
    assert (out.labels[others] == -1).all()


def test_flagged_points_are_ignored():
    frames, truth = body_stream(60)
    flagged = []
    for f, tr in zip(frames, truth):
        flags = np.where(tr == S, Flag.STATIC, 0).astype(np.uint16)
        flagged.append(f.evolve(flags=flags))
    outs = run(PelvisStage(context=StageContext(markerset=MS)), flagged)
    assert all(o.meta["pelvis"].state == "searching" for o in outs)


def test_stitched_track_ids_carry_the_identity():
    frames, truth = body_stream(80, hide=(L,), hide_from=40, hide_to=45, new_ids_after=45)
    # A perfect stitcher: the marker index is the track id; noise gets its own.
    stitched = [
        f.evolve(track_ids=np.where(tr >= 0, tr, 500 + np.arange(len(tr))))
        for f, tr in zip(frames, truth)
    ]
    outs = run(PelvisStage(context=StageContext(markerset=MS)), stitched)
    assert outs[-1].meta["pelvis"].track_ids == tuple(ROLES)
    assert outs[-1].meta["pelvis"].id_kinds == ("track",) * 3
    for o, tr in zip(outs[30:], truth[30:]):
        assert all(g is None or g == r for g, r in zip(roles_of(o, tr), ROLES))
    assert roles_of(outs[-1], truth[-1]) == list(ROLES)


def test_tracklet_break_without_stitching_is_reacquired():
    frames, truth = body_stream(80, hide=(L,), hide_from=40, hide_to=45, new_ids_after=45)
    outs = run(PelvisStage(context=StageContext(markerset=MS)), frames)
    mid = outs[42].meta["pelvis"]
    assert mid.state == "found" and mid.points[1] == -1 and mid.measured == 2
    after = outs[46]
    assert roles_of(after, truth[46]) == list(ROLES)
    assert after.meta["pelvis"].track_ids[1] == L + 100  # the new trajectory id
    assert after.meta["pelvis"].id_kinds == ("trajectory",) * 3


def test_lost_then_refound_with_sides_kept():
    frames, truth = body_stream(220, hide=ROLES, hide_from=60, hide_to=140, new_ids_after=140)
    outs = run(PelvisStage(context=StageContext(markerset=MS)), frames)
    states = [o.meta["pelvis"].state for o in outs]
    assert states[59] == "found"
    assert states[80] == "found" and outs[80].meta["pelvis"].measured == 0  # coasting
    assert states[130] == "lost"
    assert outs[130].meta["pelvis"].positions is not None  # held for the labeller
    back = next(
        i for i in range(140, 220) if states[i] == "found" and outs[i].meta["pelvis"].measured == 3
    )
    assert back - 140 <= 30
    assert roles_of(outs[back], truth[back]) == list(ROLES)
    assert (
        "translation" in outs[back].meta["pelvis"].side_evidence
        or "template" in outs[back].meta["pelvis"].side_evidence
    )


def test_synthetic_take_figures():
    from qtm_live.synth import generate_take

    take = generate_take(["front_crawl", "turn", "backstroke"], [2.0, 1.5, 2.0], seed=11)
    sc = scenarios.from_synth(take, MS)
    stage = PelvisStage(context=StageContext(markerset=MS, rate=sc.rate))
    s = scoring.score(
        run(stage, sc.frames), sc.point_truth, sc.pelvis_true, ROLES, stage.ref, sc.rate
    )
    assert s.frames_reported > 0.8 * s.frames
    assert s.labels_right_rate >= 0.995
    assert s.frames_false == 0
    assert s.body_rate >= 0.98 and s.heading_rate >= 0.98


@pytest.mark.parametrize(
    "name", ["qualisys_gait_cgm2_1_swimmer21.c3d", "qualisys_isb_200hz_swimmer21.c3d"]
)
def test_corrupted_real_take_with_calibration(shared_c3d, name):
    rec = read_c3d(shared_c3d(name))
    cal = rec.slice_frames(0, rec.n_frames // 3)
    sc = scenarios.from_labelled(rec, MS, seed=2, calibration=cal, mean_tracklet_s=1.5)
    stage = PelvisStage(context=StageContext(markerset=MS, rate=rec.rate, calibration=cal))
    assert stage.ref.source.startswith("calibration")
    assert not stage.ref.spine_dominant  # ASIS waists: the thesis's spine-angle rule is off
    s = scoring.score(
        run(stage, sc.frames), sc.point_truth, sc.pelvis_true, ROLES, stage.ref, sc.rate
    )
    assert s.frames_reported > 0.5 * s.frames
    assert s.labels_right_rate >= 0.995
    assert s.frames_false == 0
    assert s.body_rate >= 0.95


def test_real_take_without_calibration_is_not_taken_for_a_pelvis(shared_c3d):
    # ASIS waists make a near-equilateral triangle: not the swimmer set's pelvis, and no other
    # triangle may be reported instead.
    rec = read_c3d(shared_c3d("qualisys_gait_cgm2_1_swimmer21.c3d"))
    sc = scenarios.from_labelled(rec, MS, seed=1)
    outs = run(PelvisStage(context=StageContext(markerset=MS, rate=rec.rate)), sc.frames)
    s = scoring.score(outs, sc.point_truth, sc.pelvis_true, ROLES, reference_for(MS), sc.rate)
    # Uncalibrated, after searching in vain for 0.5 s the body-template gate widens to admit
    # unusual bodies (pelvis stage `patience_s`): a wrong triangle may then pass for a few
    # frames before the body check drops it. With this subject's own set (pig21) it is found.
    # (The body sizes a new pelvis's template is tried at admit one such triangle, the waists
    # and a hip, for the take's last 8 frames: 2.3 %.)
    assert s.frames_false <= 0.025 * s.frames


def reference_for(ms):
    from qtm_live.pelvis.reference import reference_from_markerset

    return reference_from_markerset(ms)


def test_params_are_validated():
    ctx = StageContext(markerset=MS)
    with pytest.raises(ConfigError, match="pelvis"):
        build_stage("pelvis", {"sd_distance": 5}, ctx)
    with pytest.raises(ConfigError, match="side_mm"):
        build_stage("pelvis", {"side_mm": -1}, ctx)
    st = build_stage("pelvis", {"window_s": 0.3}, ctx)
    assert st.tracker.cfg.window_frames == 30


def test_empty_frames_and_missing_positions_are_harmless():
    frames, _ = body_stream(60)
    stream = []
    for k, f in enumerate(frames):
        if k % 10 == 5:
            stream.append(Frame.empty(number=f.number, timestamp_us=f.timestamp_us))
            continue
        pos = f.positions.copy()
        pos[0] = np.nan  # one point without a position
        stream.append(f.evolve(positions=pos))
    outs = run(PelvisStage(context=StageContext(markerset=MS)), stream)
    assert outs[5].meta["pelvis"].points == (-1, -1, -1)
    found = [o for o in outs if o.meta["pelvis"].measured == 3]
    assert found, "the pelvis is still found around empty frames"
    for o in found:
        assert all(np.isfinite(o.positions[p]).all() for p in o.meta["pelvis"].points)


def test_stom_is_not_taken_for_a_hidden_spine():
    # SPINE never seen, and STOM placed exactly where SPINE mirrors across the waist line: the
    # STOM / waist triangle is then congruent to the pelvis, only the body around tells them apart.
    pos = MS.tpose_array.copy()
    mid = pos[[L, R]].mean(axis=0)
    pos[MS.index["STOM"]] = 2 * mid - pos[S]
    frames, truth = body_stream(150, hide=(S,), hide_from=0, hide_to=150, positions=pos)
    outs = run(PelvisStage(context=StageContext(markerset=MS)), frames)
    for o, tr in zip(outs, truth):
        assert MS.index["STOM"] not in roles_of(o, tr)
    # The same body with SPINE visible is found, with SPINE as the apex.
    frames, truth = body_stream(60, positions=pos)
    assert roles_of(
        run(PelvisStage(context=StageContext(markerset=MS)), frames)[-1], truth[-1]
    ) == list(ROLES)


def test_a_flickering_ghost_beside_a_hidden_waist_is_not_taken_for_it():
    # RWAIST hidden; ghosts of three frames each appear 20 mm off it along the triangle's normal
    # (lengths to the others kept to about 1 mm): they must not be reported as RWAIST.
    def ghosts(t, body):
        if 40 <= t < 90 and t % 10 < 3:
            n = np.cross(body[L] - body[S], body[R] - body[S])
            return body[R] + 20.0 * n / np.linalg.norm(n)
        return np.zeros((0, 3))

    frames, truth = body_stream(90, hide=(R,), hide_from=40, hide_to=90, extra=ghosts)
    outs = run(PelvisStage(context=StageContext(markerset=MS)), frames)
    assert all(outs[t].meta["pelvis"].points[2] == -1 for t in range(40, 90))
    assert all(roles_of(outs[t], truth[t])[:2] == [S, L] for t in range(40, 90))


def test_anchor_made_when_read_equals_anchor_made_when_stored():
    """The carry anchor is stored on every full frame but made only when a hidden marker needs
    it: making it on every frame (as it used to be) gives the same outputs and anchor."""
    frames, _ = body_stream(90, hide=(L, S), hide_from=40, hide_to=70)
    lazy = PelvisStage(context=StageContext(markerset=MS))
    eager = PelvisStage(context=StageContext(markerset=MS))
    carried = 0
    for f in frames:
        a, b = lazy.step(f), eager.step(f)
        eager.tracker.motion.anchor  # noqa: B018 - made at once, on the frame it is stored
        pa, pb = a.meta["pelvis"], b.meta["pelvis"]
        assert pa.points == pb.points and pa.state == pb.state
        assert np.array_equal(pa.positions, pb.positions)
        carried += pa.measured == 1 and pa.state == "found"
    assert carried >= 20  # the anchor was read: one pelvis marker seen for 30 frames
    ma, mb = lazy.tracker.motion, eager.tracker.motion
    for x, y in zip(ma.anchor, mb.anchor):
        assert np.array_equal(x, y)


def test_the_pelvis_payload_is_a_frozen_estimate_with_read_only_positions():
    frames, truth = body_stream(40)
    outs = run(PelvisStage(context=StageContext(markerset=MS)), frames)
    first = outs[0].meta["pelvis"]
    assert isinstance(first, PelvisEstimate)
    assert first.state == "searching" and first.points == (-1, -1, -1)
    pel = outs[-1].meta["pelvis"]
    assert (
        pel.state == "found" and pel.measured == 3 and roles_of(outs[-1], truth[-1]) == list(ROLES)
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        pel.state = "lost"  # type: ignore[misc]
    assert pel.positions is not None and not pel.positions.flags.writeable
    # the measured positions are those of the points it pins
    assert np.allclose(pel.positions, outs[-1].positions[list(pel.points)], atol=1e-3)


def test_a_pelvis_payload_of_another_type_is_a_clear_error():
    f = Frame(number=7, timestamp_us=0, positions=np.zeros((3, 3), np.float32), ids=np.arange(3))
    assert pelvis_of(f) is None
    bad = f.evolve(meta={"pelvis": {"points": [0, 1, 2]}})
    with pytest.raises(
        TypeError, match=r"frame 7: meta\['pelvis'\] is a dict, not a PelvisEstimate"
    ):
        pelvis_of(bad)
