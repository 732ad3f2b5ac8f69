"""The subject variation model: its ranges, reproducibility, and the bodies it builds."""

from __future__ import annotations

import numpy as np
import pytest

from qtm_live.markerset import load_markerset
from qtm_live.synth.body import build_body, euler_to_matrix, knee
from qtm_live.synth.sets import HELDOUT_SET, HELDOUT_SUBJECTS_SET, training_spec
from qtm_live.synth.subject import (
    DEFAULT_VARIATION,
    PAIRED,
    Subject,
    check_height,
    draw_subject,
)
from qtm_live.synth.take import generate_take, subject_for
from tests.conftest import ROOT

MS = load_markerset()


@pytest.fixture(scope="module")
def subjects() -> list[Subject]:
    return [subject_for(MS, seed) for seed in range(300)]


def test_statures_span_children_to_tall_adults(subjects):
    h = np.array([s.height_mm for s in subjects])
    assert h.min() >= 1100 and h.max() <= 2100
    assert h.min() < 1200 and h.max() > 2000  # the whole range is drawn, not a narrow band


def test_segment_lengths_vary_independently_within_bounds(subjects):
    v = DEFAULT_VARIATION
    bound = v.segment_max + v.asymmetry_max / 2
    scales = np.array([[s.segment_scale[k] for k in sorted(s.segment_scale)] for s in subjects])
    assert np.all(np.abs(scales - 1) <= bound + 1e-12)
    assert (np.abs(scales - 1) > 0.08).mean() > 0.05  # large deviations do occur
    # independent: thigh and upper-arm factors are not the same number
    thigh = np.array([s.segment_scale["left_thigh"] for s in subjects])
    arm = np.array([s.segment_scale["left_upper_arm"] for s in subjects])
    assert abs(np.corrcoef(thigh, arm)[0, 1]) < 0.3


def test_left_right_asymmetry_is_a_few_percent(subjects):
    for seg in PAIRED:
        d = np.array(
            [s.segment_scale[f"left_{seg}"] - s.segment_scale[f"right_{seg}"] for s in subjects]
        )
        assert np.all(np.abs(d) <= DEFAULT_VARIATION.asymmetry_max + 1e-12)
        assert np.abs(d).max() > 0.02


def test_widths_and_placement_bounds(subjects):
    pel = np.array([s.pelvis_width for s in subjects])
    sho = np.array([s.shoulder_width for s in subjects])
    for w in (pel, sho):
        assert np.all(np.abs(w - 1) <= 0.20 + 1e-12) and np.abs(w - 1).max() > 0.15
    shift = np.array(
        [np.linalg.norm(s.placement_mm, axis=1) for s in subjects]
    )  # (subjects, markers)
    pelvis = [MS.index[n] for n in ("SPINE", "LWAIST", "RWAIST")]
    others = [i for i in range(MS.n_markers) if i not in pelvis]
    assert shift[:, others].max() <= 30.0 + 1e-9 and shift[:, others].max() > 25.0
    assert shift[:, pelvis].max() <= 20.0 + 1e-9  # bony landmarks: placed more repeatably
    amp = np.array([s.soft_tissue_mm for s in subjects])
    thigh = [MS.index[n] for n in ("LHIP", "RHIP", "LKNEE", "RKNEE")]
    assert (
        amp.max() <= 12.0
        and amp[:, [i for i in range(MS.n_markers) if i not in thigh]].max() <= 6.0
    )


def test_a_subject_seed_is_reproducible_and_seeds_differ():
    a, b, c = draw_subject(4, 21), draw_subject(4, 21), draw_subject(5, 21)
    assert a.height_mm == b.height_mm and np.array_equal(a.placement_mm, b.placement_mm)
    assert a.height_mm != c.height_mm
    assert draw_subject(4, 21, height_mm=1300).height_mm == 1300
    # the stature given does not change the other draws
    assert draw_subject(4, 21, height_mm=1300).segment_scale == a.segment_scale


def test_heights_outside_the_range_are_refused():
    check_height(1100)
    check_height(2100)
    for bad in (1099, 2101):
        with pytest.raises(ValueError, match="1100-2100"):
            check_height(bad)


def test_nominal_subject_builds_the_stature_scaled_body_bit_for_bit():
    a = build_body(MS, 1600)
    b = build_body(MS, subject=Subject.nominal(1600))
    np.testing.assert_array_equal(a.joints, b.joints)
    np.testing.assert_array_equal(a.marker_offset, b.marker_offset)


def test_varied_body_moves_markers_by_its_proportions_and_placement():
    s = subject_for(MS, 11, 1750)
    varied, nominal = build_body(MS, subject=s), build_body(MS, 1750)
    moved = np.linalg.norm(
        (varied.joints[varied.marker_segment] + varied.marker_offset)
        - (nominal.joints[nominal.marker_segment] + nominal.marker_offset),
        axis=1,
    )
    assert moved.max() > 20.0  # a real difference in the T-pose
    assert moved.max() < 250.0  # and still a human body of that stature
    # the pelvis breadth follows the subject's pelvis width
    i = MS.index
    ww = lambda b: np.linalg.norm(b.marker_offset[i["LWAIST"]] - b.marker_offset[i["RWAIST"]])
    ratio = ww(varied) / ww(nominal)
    assert abs(ratio - s.pelvis_width) < 40.0 / ww(nominal)  # placement shifts up to 2 x 20 mm


def test_soft_tissue_follows_the_joint_angle():
    s = subject_for(MS, 3, 1750)
    body = build_body(MS, subject=s)
    n_seg = len(body.parents)
    rot = np.broadcast_to(np.eye(3), (2, n_seg, 3, 3)).copy()
    org = np.zeros((2, n_seg, 3))
    still = np.broadcast_to(np.eye(3), (2, n_seg, 3, 3)).copy()
    bent = still.copy()
    from qtm_live.synth.body import SEG_INDEX

    bent[1, SEG_INDEX["left_shank"]] = euler_to_matrix(knee(90.0)[None])[0]
    a = body.markers_world(rot, org, still)
    b = body.markers_world(rot, org, bent)
    np.testing.assert_allclose(a, body.markers_world(rot, org))  # no rotation, no slide
    calf = MS.index["LCALF"]
    slide = np.linalg.norm(b[1, calf] - a[1, calf])
    assert 0.0 < slide <= s.soft_tissue_mm[calf] * np.sqrt(2) + 1e-9
    assert np.allclose(b[0], a[0])  # frame 0 has the knee straight


def test_training_and_held_out_subject_sets_use_varied_bodies():
    spec = training_spec(0, 3)
    assert spec.subject_seed is not None and 1100 <= spec.height_mm <= 2100
    assert all(s.subject_seed is None for s in HELDOUT_SET)  # the fixed sets keep their bodies
    heights = [s.height_mm for s in HELDOUT_SUBJECTS_SET]
    assert min(heights) == 1200 and max(heights) == 2000
    assert len({s.subject_seed for s in HELDOUT_SUBJECTS_SET}) == len(HELDOUT_SUBJECTS_SET)


def test_a_take_of_a_varied_subject_differs_from_the_nominal_body():
    a = generate_take("front_crawl", 1.0, 3, height_mm=1500)
    b = generate_take("front_crawl", 1.0, 3, height_mm=1500, subject_seed=8)
    assert b.info["subject_seed"] == 8 and "subject 8" in b.info["subject"]
    d = np.nanmax(np.abs(a.clean.positions - b.clean.positions))
    assert d > 10.0


def test_a_marker_with_an_along_range_moves_along_its_segment_within_it():
    """pig21's tibia markers (`along_mm: [-40, 110]`): their height on the shank differs
    per subject and side, within the range scaled to the stature; the knee marker does not."""
    pig = load_markerset(ROOT / "configs" / "markersets" / "pig21.yaml")
    lo, hi = pig.markers[pig.index["LCALF"]].along_mm
    knee_i, calf_i, ankle_i = (pig.index[n] for n in ("LKNEE", "LCALF", "LANKLE"))
    shares, left_right = [], []
    for seed in range(60):
        s = subject_for(pig, seed)
        assert lo <= s.along_mm[calf_i] <= hi and s.along_mm[knee_i] == 0.0
        left_right.append(s.along_mm[calf_i] - s.along_mm[pig.index["RCALF"]])
        body = build_body(pig, subject=s)
        pos = body.joints[body.marker_segment] + body.marker_offset
        shank = pos[ankle_i] - pos[knee_i]
        share = np.dot(pos[calf_i] - pos[knee_i], shank) / np.dot(shank, shank)
        shares.append(share)
    # from about the middle of the shank to its lower third, as labs place it
    assert 0.25 < min(shares) < 0.45 and 0.62 < max(shares) < 0.85
    assert np.max(np.abs(left_right)) > 60.0  # left and right drawn independently
