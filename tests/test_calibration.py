"""Calibration trials as users have them (issue 17, part 2) and the calibration YAML.

A trial with markers missing, one that never shows the whole pelvis in one frame, a static one,
and the saved YAML, each against the same trial whole: the synthetic front crawl in tests/data
(clean labelled positions of every marker, 1200 frames; the first 300 used).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from qtm_live.c3dio import Recording, read_c3d
from qtm_live.calibration import Calibration, SubjectCalibration, from_trial, load_calibration
from qtm_live.errors import ConfigError, InputFileError
from qtm_live.geometry.calibration import synthetic_calibration
from qtm_live.geometry.reference import Reference
from qtm_live.geometry.tolerances import ToleranceParams, Tolerances
from qtm_live.labeller.calibrate import finetune_trials, subject_statistics
from qtm_live.markerset import load_markerset
from qtm_live.pelvis.reference import reference_from_calibration
from qtm_live.stages.base import StageContext
from qtm_live.stages.pelvis import PelvisStage
from tests.conftest import TEST_DATA
from tests.stages.test_labeller_stage import tiny_checkpoint

MS = load_markerset()
PIG21 = Path(__file__).resolve().parent.parent / "configs" / "markersets" / "pig21.yaml"
IX = MS.index
PELVIS = ("SPINE", "LWAIST", "RWAIST")


@pytest.fixture(scope="module")
def trial() -> Recording:
    rec = read_c3d(TEST_DATA / "synth_d02_front_crawl.clean.c3d").slice_frames(0, 300)
    rec.source = "crawl.c3d"
    return rec


@pytest.fixture(scope="module")
def whole(trial) -> Calibration:
    return from_trial(trial, MS)


def without(rec: Recording, names: list[str]) -> Recording:
    return rec.select_points([n for n in rec.labels if n not in names])


def no_whole_pelvis(rec: Recording) -> Recording:
    """Each frame lacks one pelvis marker in turn: every pair is seen, never all three."""
    pos = rec.positions.copy()
    for f in range(rec.n_frames):
        pos[f, rec.labels.index(PELVIS[f % 3])] = np.nan
    return Recording(
        list(rec.labels),
        rec.rate,
        pos,
        np.where(np.isnan(pos[..., 0]), -1.0, 0.5).astype(np.float32),
        rec.first_frame,
        "gappy.c3d",
    )


def static(rec: Recording, frame: int = 0, n: int = 100, jitter_mm: float = 0.5) -> Recording:
    rng = np.random.default_rng(0)
    pos = np.repeat(rec.positions[frame : frame + 1], n, axis=0) + rng.normal(
        0, jitter_mm, (n, rec.n_points, 3)
    )
    return Recording(
        list(rec.labels),
        rec.rate,
        pos.astype(np.float32),
        np.full((n, rec.n_points), 0.5, np.float32),
        rec.first_frame,
        "standing.c3d",
    )


def d(cal: Calibration, a: str, b: str) -> float:
    return float(cal.subject.distance_mean[IX[a], IX[b]])


# -- a trial with markers missing ----------------------------------------------------------------
def test_a_partial_trial_uses_what_it_has_and_says_what_it_assumed(trial, whole):
    cal = from_trial(without(trial, ["STOM", "LHAND"]), MS)
    sc = cal.subject
    assert sc.assumed == ["STOM", "LHAND"] and len(sc.measured) == 19
    assert cal.summary() == (
        "calibration crawl.c3d: STOM, LHAND missing; LHAND mirrored from RHAND, STOM from the "
        f"marker set, scaled to the subject (x{sc.scale:.2f})"
    )
    # what it has is used as it is ...
    for a, b in (("SPINE", "LWAIST"), ("LHIP", "LKNEE"), ("RELBOW", "RHAND")):
        assert d(cal, a, b) == pytest.approx(d(whole, a, b), abs=1e-3)
    # ... the left forearm is the right one's (a symmetric body here) ...
    assert d(cal, "LELBOW", "LHAND") == pytest.approx(d(whole, "LELBOW", "LHAND"), abs=5.0)
    assert (
        sc.markers[IX["LHAND"]].placed == "mirrored"
        and sc.markers[IX["LHAND"]].mirror_of == "RHAND"
    )
    # ... the stomach marker is the marker set's, near where this body has it, and not trusted
    assert sc.markers[IX["STOM"]].placed == "markerset" and sc.guessed[IX["STOM"]]
    assert (
        np.linalg.norm(sc.body_positions[IX["STOM"]] - whole.subject.body_positions[IX["STOM"]])
        < 60.0
    )
    assert np.isnan(sc.distance_sd[IX["STOM"], IX["CHST"]])
    # the trial for fine-tuning has every marker, in every frame the pelvis is
    assert np.isfinite(cal.trial.positions[..., 0]).all()


def test_a_partial_trial_feeds_every_stage(trial):
    cal = from_trial(without(trial, ["STOM", "LHAND"]), MS)
    ref = reference_from_calibration(cal, MS)
    assert (
        "STOM" not in ref.template_names and ref.decoy_tilt is None
    )  # a guessed place is no evidence
    stats = subject_statistics(cal.subject, tiny_checkpoint(), MS)
    mean = np.asarray(stats["mean"])
    assert np.isnan(mean[IX["STOM"], IX["CHST"]]) and np.isfinite(mean[IX["LSHO"], IX["CHST"]])
    # the geometry checks a guessed place as it does without a calibration: the synthetic
    # swimmer's length and spread at the subject's size (a spread of 0 would never take it)
    geo = Reference.from_calibration(MS, cal)
    rom = Reference.from_calibration(
        MS, synthetic_calibration(MS, MS.reference_height_mm * cal.subject.scale)
    )
    s, c, sho = IX["STOM"], IX["CHST"], IX["LSHO"]
    assert geo.distance(s, c) == pytest.approx(rom.distance(s, c)) and geo.distance(s, c)[1] > 0
    assert geo.plane(s) == pytest.approx(rom.plane(s))
    assert geo.distance(sho, c)[0] == pytest.approx(d(cal, "LSHO", "CHST"))  # measured: its own
    assert finetune_trials(cal, 25)[1] == "the trial"


def test_a_marker_placed_per_side_is_not_mirrored(trial, whole):
    # pig21 declares the tibia marker's height per side (along_mm): the left one's place says
    # nothing of the right one's, so a missing RCALF is the marker set's (guessed), and the
    # ankle under it is mirrored from the knee, not from the guessed tibia marker.
    pig = load_markerset(PIG21)
    cal = from_trial(without(trial, ["RCALF", "RANKLE"]), pig)
    sc = cal.subject
    assert sc.markers[IX["RCALF"]].placed == "markerset" and sc.guessed[IX["RCALF"]]
    assert sc.markers[IX["RANKLE"]].mirror_of == "LANKLE"
    # the synthetic body is symmetric: the knee-to-ankle length is the left one's
    assert d(cal, "RKNEE", "RANKLE") == pytest.approx(d(whole, "LKNEE", "LANKLE"), abs=5.0)
    # without along_mm (swimmer21) the tibia marker is mirrored as before
    assert from_trial(without(trial, ["RCALF"]), MS).subject.markers[IX["RCALF"]].placed == (
        "mirrored"
    )


def test_a_trial_without_a_pelvis_marker_places_it_from_the_marker_set(trial, whole):
    cal = from_trial(without(trial, ["SPINE"]), MS)
    assert cal.subject.assumed == ["SPINE"]
    got = cal.trial.positions[:, IX["SPINE"]]
    truth = trial.positions[:, trial.labels.index("SPINE")]
    assert (
        np.median(np.linalg.norm(got - truth, axis=1)) < 40.0
    )  # the synthetic body is the marker set's
    PelvisStage(context=StageContext(markerset=MS, calibration=cal))  # builds


def test_nothing_usable_is_one_error():
    rec = Recording(
        ["LHEAD", "RHEAD", "LSHO"],
        100.0,
        np.zeros((3, 3, 3), np.float32),
        np.zeros((3, 3), np.float32),
        source="heads.c3d",
    )
    with pytest.raises(InputFileError, match="heads.c3d: no frame shows enough of the pelvis"):
        from_trial(rec, MS)


# -- no frame with the whole pelvis ----------------------------------------------------------------
def test_a_pelvis_never_whole_is_assembled_from_its_pairs(trial, whole):
    cal = from_trial(no_whole_pelvis(trial), MS)
    sc = cal.subject
    assert sc.pelvis_assembled and sc.assumed == []
    assert "no frame shows SPINE, LWAIST and RWAIST together" in cal.summary()
    for a, b in (("SPINE", "LWAIST"), ("SPINE", "RWAIST"), ("LWAIST", "RWAIST")):
        assert d(cal, a, b) == pytest.approx(
            d(whole, a, b), abs=0.5
        )  # from the frames with the pair
    assert np.abs(sc.body_positions - whole.subject.body_positions).max() < 5.0
    ref, full = reference_from_calibration(cal, MS), reference_from_calibration(whole, MS)
    assert ref.angles == pytest.approx(full.angles, abs=0.5)
    np.testing.assert_allclose(ref.template, full.template, atol=5.0)
    # every frame of the fine-tuning trial has the pelvis; a hidden corner is interpolated between
    # its neighbours (a fit of the template where it cannot be: the first and last frames)
    pel = cal.trial.select_points(list(PELVIS)).positions
    err = np.linalg.norm(pel - trial.select_points(list(PELVIS)).positions, axis=-1)
    assert (
        np.isfinite(err).all()
        and np.median(err) < 1.0
        and np.percentile(err, 99) < 2.0
        and err.max() < 25.0
    )
    assert finetune_trials(cal, 25)[0] == [cal.trial]


# -- a static trial --------------------------------------------------------------------------------
def test_a_static_trial_gives_lengths_but_not_variation(trial, whole):
    cal = from_trial(static(trial), MS)
    sc = cal.subject
    assert (
        sc.static
        and sc.motion_mm < 5.0
        and not whole.subject.static
        and whole.subject.motion_mm > 20.0
    )
    assert "static trial" in cal.summary()
    assert np.isnan(sc.distance_sd).all() and all(a.sd_deg is None for a in sc.angles)
    assert d(cal, "LHIP", "LKNEE") == pytest.approx(
        d(whole, "LHIP", "LKNEE"), abs=5.0
    )  # one pose of it


def test_no_stage_tightens_below_its_defaults_on_a_static_trial(trial):
    cal = from_trial(static(trial), MS)
    base = tiny_checkpoint()
    sd = np.asarray(subject_statistics(cal.subject, base, MS)["sd"])
    i, j = IX["LHIP"], IX["LKNEE"]
    assert sd[i, j] == base.seg_sd()[i, j]  # the labeller's own SD, not the trial's 0.7 mm
    # the geometry: the synthetic swimmer's spread, and never below the thesis's tolerances
    geo = Reference.from_calibration(MS, cal)
    assert geo.thesis_floor and geo.variation is not None
    a, b = IX["LWAIST"], IX["LKNEE"]
    assert geo.distance(a, b)[1] == geo.variation.distance(a, b)[1] > 5.0
    assert geo.plane(IX["LHAND"])[1] == pytest.approx(geo.variation.plane(IX["LHAND"])[1])
    tol = Tolerances(
        ToleranceParams(), adaptive_ok=geo.has_variation, thesis_floor=geo.thesis_floor
    )
    assert (
        tol.distance("hips", "LHIP-SPINE distance", 30.3, 0.0) == 30.3
    )  # the adaptive 20 mm is lower
    assert tol.distance("knees", "LKNEE-LHIP distance", 55.0, 20.0) == 80.0  # 3 x 20 + 20 is higher
    stage = PelvisStage(context=StageContext(markerset=MS, calibration=cal))
    p = PelvisStage.Params()
    assert stage.tracker.cfg.fast_side_mm >= 2.5 * p.sd_distance_mm * stage.ref.scale - 1e-9
    assert stage.tracker.cfg.fast_angle_deg >= 2.5 * p.sd_angle_deg - 1e-9
    moving = PelvisStage(context=StageContext(markerset=MS, calibration=from_trial(trial, MS)))
    assert moving.tracker.cfg.fast_angle_deg < stage.tracker.cfg.fast_angle_deg


def test_a_static_trial_is_not_fine_tuned_on(trial):
    cal = from_trial(static(trial), MS)
    assert finetune_trials(cal, 25) == ([], "a static trial (one pose teaches no motion)")
    from qtm_live.labeller.calibrate import calibrate

    record = calibrate(tiny_checkpoint(), cal, MS, seconds=60, progress=False).record["calibration"]
    assert record["geometry_only"] and record["why"].startswith("a static trial")
    moving = calibrate(
        tiny_checkpoint(),
        from_trial(trial.slice_frames(0, 80), MS),
        MS,
        seconds=60,
        copies=4,
        epochs=1,
        steps_per_epoch=2,
        batch=8,
        progress=False,
    ).record["calibration"]
    assert moving["on"] == "the trial" and "geometry_only" not in moving


# -- the YAML ------------------------------------------------------------------------------------
def test_yaml_round_trip(tmp_path, trial):
    cal = from_trial(without(no_whole_pelvis(trial), ["LHAND"]), MS)
    path = tmp_path / "subject.yaml"
    cal.subject.save(path)
    back = SubjectCalibration.load(path)
    assert back == cal.subject
    loaded = load_calibration(path, MS)
    assert loaded.trial is None and loaded.subject == cal.subject
    # the stages get the same geometry from the YAML as from the trial
    a, b = reference_from_calibration(loaded, MS), reference_from_calibration(cal, MS)
    assert (a.d_spine_left, a.d_waists, a.angles) == (b.d_spine_left, b.d_waists, b.angles)
    np.testing.assert_array_equal(a.template, b.template)
    base = tiny_checkpoint()
    sa, sb = subject_statistics(loaded.subject, base, MS), subject_statistics(cal.subject, base, MS)
    for key in ("mean", "sd"):
        np.testing.assert_array_equal(np.asarray(sa[key]), np.asarray(sb[key]))
    ga, gb = Reference.from_calibration(MS, loaded), Reference.from_calibration(MS, cal)
    assert ga.distance(IX["LKNEE"], IX["LHIP"]) == gb.distance(IX["LKNEE"], IX["LHIP"])
    assert ga.has_variation and ga.positions.shape[0] == 1
    for name in ("RHAND", "LKNEE", "STOM"):  # distances from the pelvis plane, and their spread
        assert ga.plane(IX[name])[:2] == pytest.approx(gb.plane(IX[name])[:2], abs=0.01)
    assert finetune_trials(loaded, 25) == ([], "a saved calibration (no trial)")


def test_a_yaml_of_another_marker_set_is_refused(tmp_path, whole):
    path = tmp_path / "other.yaml"
    whole.subject.model_copy(update={"markerset": "pig21"}).save(path)
    with pytest.raises(ConfigError, match="other.yaml: calibration is of marker set 'pig21'"):
        load_calibration(path, MS)
    path.write_text("format: qtm-live-calibration/1\nmarkerset: swimmer21\nsurprise: 1\n")
    with pytest.raises(ConfigError, match="other.yaml: .*surprise: unknown key"):
        load_calibration(path, MS)


def test_clean_from_a_static_trial_does_not_collapse(trial):
    """The geometry labeller calibrated from one pose held still: its lengths with the synthetic
    swimmer's spread label the take (F1 0.99 here); with the thesis's tolerances alone 0.90, and
    with the static trial's own 0.7 mm SDs taken as the subject's variation 0.77."""
    from qtm_live.geometry import pelvis_source
    from qtm_live.geometry.offline import label_take
    from qtm_live.metrics import score
    from qtm_live.synth.sets import DEFAULT_SET

    tk = DEFAULT_SET[1].generate()  # the front crawl of tests/data: the subject of `trial`
    raw = tk.raw.slice_frames(0, 400)
    clean = read_c3d(TEST_DATA / "synth_d02_front_crawl.clean.c3d")
    cal = from_trial(static(clean, frame=600), MS)
    po, src = pelvis_source.detect(raw, MS, cal)
    result = label_take(raw, MS, calibration=cal, pelvis_owner=po, pelvis_source=src)
    f, t = np.nonzero(raw.present)
    labels = result.sample_labels[f, t].astype(np.int64)
    assert score(f, t, labels, np.asarray(tk.truth.point_label)[t]).f1 > 0.95
