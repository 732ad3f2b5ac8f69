"""The labelling metrics on hand-made cases whose figures are computed by hand in the comments."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from qtm_live.metrics import score

A, B, C = 0, 1, 2
NAMES = ["A", "B", "C"]
_ = -1  # unlabelled / noise


def rows(*entries):
    """(frame, point, predicted, true) tuples -> the four arrays score() takes."""
    arr = np.array(entries, dtype=np.int64).reshape(-1, 4)
    return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3]


def counts(ls):
    """(true, given, tp, fp, missed, wrong) of one label."""
    return (ls.n_true, ls.n_predicted, ls.tp, ls.fp, ls.missed, ls.wrong)


# fmt: off
def test_all_correct():
    # 2 frames; points 0 (A) and 1 (B) are markers labelled right, point 2 is noise left alone.
    # TP 4, TN 2, FP 0, FN 0 -> every ratio 1; tracklets 3, 2 of markers, both correct at once.
    s = score(
        *rows(
            (0, 0, A, A), (0, 1, B, B), (0, 2, _, _),
            (1, 0, A, A), (1, 1, B, B), (1, 2, _, _),
        ),
        label_names=NAMES,
    )
    assert (s.tp, s.fp, s.fn, s.tn) == (4, 0, 0, 2)
    assert s.accuracy == s.precision == s.recall == s.f1 == s.mean_frame_accuracy == 1.0
    assert (s.n_points, s.n_frames, s.n_tracklets, s.n_marker_tracklets) == (6, 2, 3, 2)
    assert s.frames_to_first_correct_median == 0 and s.frames_to_first_correct_p95 == 0
    assert s.tracklets_never_correct == 0 and s.label_changes == 0 and s.label_drops == 0
    assert [ls.name for ls in s.per_label] == ["A", "B"]  # C: nobody has it, nobody was given it


# Mixed case over frames 0..3 (prediction/truth per point):
#   p0 truth A in frames 0-3, predicted -,-,A,A      -> FN FN TP TP; first correct after 2 frames
#   p1 truth B in frames 0-3, predicted C,B,B,B      -> FPwrong TP TP TP; 1 frame; one change C->B
#   p2 noise   in frames 0-1, predicted A,A          -> FPnoise FPnoise
#   p3 truth C in frames 2-3, predicted C,C          -> TP TP; 0 frames
#   p4 noise   in frame 3,    predicted -            -> TN
# Per frame correct/points: f0 0/3, f1 1/3 (p1), f2 3/3, f3 4/4 -> mean (0 + 1/3 + 1 + 1)/4 = 7/12
# TP 7, FP 3 (noise 2, wrong 1), FN 2, TN 1, n 13:
#   accuracy 8/13, precision 7/10, recall 7/9, F1 14/(14+3+2) = 14/19
# Frames to first correct: [2, 1, 0] -> median 1, p95 = 1 + 0.9*(2-1) = 1.9 (linear, index 1.9)
# Per label (one-vs-rest):
#   A: true 4 (p0), given 4 (p0 x2, p2 x2), tp 2, fp 2, missed 2, wrong 0
#   B: true 4 (p1), given 3, tp 3, fp 0, missed 0, wrong 1 (frame 0 given C)
#   C: true 2 (p3), given 3 (p1 f0, p3 x2), tp 2, fp 1, missed 0, wrong 0
MIXED = [
    (0, 0, _, A), (0, 1, C, B), (0, 2, A, _),
    (1, 0, _, A), (1, 1, B, B), (1, 2, A, _),
    (2, 0, A, A), (2, 1, B, B), (2, 3, C, C),
    (3, 0, A, A), (3, 1, B, B), (3, 3, C, C), (3, 4, _, _),
]


def test_mixed_case_wrong_label_and_noise_labelled():
    s = score(*rows(*MIXED), label_names=NAMES)
    assert (s.tp, s.fp, s.fn, s.tn) == (7, 3, 2, 1)
    assert (s.fp_noise, s.fp_wrong) == (2, 1)
    assert s.n_points == 13 and s.n_frames == 4
    assert s.accuracy == pytest.approx(8 / 13)
    assert s.precision == pytest.approx(7 / 10)
    assert s.recall == pytest.approx(7 / 9)
    assert s.f1 == pytest.approx(14 / 19)
    assert s.mean_frame_accuracy == pytest.approx(7 / 12)
    assert (s.n_tracklets, s.n_marker_tracklets, s.tracklets_never_correct) == (5, 3, 0)
    assert s.frames_to_first_correct_median == pytest.approx(1.0)
    assert s.frames_to_first_correct_p95 == pytest.approx(1.9)
    assert s.label_changes == 1 and s.label_drops == 0
    per = {ls.name: ls for ls in s.per_label}
    assert counts(per["A"]) == (4, 4, 2, 2, 2, 0)
    assert counts(per["B"]) == (4, 3, 3, 0, 0, 1)
    assert counts(per["C"]) == (2, 3, 2, 1, 0, 0)
    assert per["B"].recall == pytest.approx(3 / 4) and per["C"].precision == pytest.approx(2 / 3)
    assert per["A"].f1 == pytest.approx(4 / (4 + 2 + 2))


# fmt: on


def test_order_of_rows_does_not_matter():
    perm = np.random.default_rng(0).permutation(len(MIXED))
    a = score(*rows(*MIXED), label_names=NAMES).as_dict()
    b = score(*rows(*[MIXED[i] for i in perm]), label_names=NAMES).as_dict()
    assert a == b


# fmt: off
def test_flicker_within_a_tracklet_and_a_tracklet_never_labelled():
    # p0 truth A over frames 0..5, predicted A,B,A,-,A,A:
    #   TP 4 (f0,f2,f4,f5), FP wrong 1 (f1), FN 1 (f3); labelled sequence A,B,A,A,A -> 2 changes
    #   (A->B, B->A); one drop (A at f2 -> unlabelled at f3); first correct at once: 0 frames.
    # p1 truth B in frames 0..1, never labelled: FN 2, never correct.
    # n 8: TP 4, FP 1, FN 3, TN 0 -> accuracy 4/8, precision 4/5, recall 4/7, F1 8/(8+1+3) = 2/3
    # changes per 1000 track-frames: 2 * 1000 / 8 = 250
    # per frame: f0 1/2, f1 0/2, f2 1/1, f3 0/1 (p0 unlabelled), f4 1/1, f5 1/1
    #   -> mean (0.5 + 0 + 1 + 0 + 1 + 1) / 6 = 3.5/6 = 7/12
    s = score(
        *rows(
            (0, 0, A, A), (1, 0, B, A), (2, 0, A, A), (3, 0, _, A), (4, 0, A, A), (5, 0, A, A),
            (0, 1, _, B), (1, 1, _, B),
        )
    )
    assert (s.tp, s.fp, s.fn, s.tn) == (4, 1, 3, 0)
    assert s.accuracy == 0.5 and s.precision == pytest.approx(0.8)
    assert s.recall == pytest.approx(4 / 7) and s.f1 == pytest.approx(2 / 3)
    assert s.mean_frame_accuracy == pytest.approx(7 / 12)
    assert s.label_changes == 2 and s.label_drops == 1
    assert s.label_changes_per_1000 == pytest.approx(250.0)
    assert s.tracklets_never_correct == 1 and s.n_marker_tracklets == 2
    assert s.frames_to_first_correct_median == 0 and s.frames_to_first_correct_p95 == 0
    # Without names, labels are named by their index.
    assert [ls.name for ls in s.per_label] == ["0", "1"]


def test_time_to_first_correct_counts_frame_indices_not_samples():
    # p0 appears at frame 10 and is present only in frames 10, 20, 25 (gaps between):
    # correct first at frame 25 -> 15 frames. p1 appears at frame 3, correct at 4 -> 1 frame.
    # p2 appears at 0, correct at 0 -> 0. Latencies [15, 1, 0]: median 1,
    # p95 = 1 + 0.9 * (15 - 1) = 13.6.
    s = score(
        *rows(
            (10, 0, _, A), (20, 0, B, A), (25, 0, A, A),
            (3, 1, _, B), (4, 1, B, B),
            (0, 2, C, C),
        )
    )
    assert s.frames_to_first_correct_median == pytest.approx(1.0)
    assert s.frames_to_first_correct_p95 == pytest.approx(13.6)
    assert s.frames_to_first_correct == (0.0, 1.0, 15.0)  # the distribution itself, ascending
    # B then A on p0 is one label change (the unlabelled sample before does not count).
    assert s.label_changes == 1


# fmt: on


def test_a_tracklet_that_starts_as_noise_is_timed_from_its_first_marker_frame():
    # Per-frame truth may call the first samples of a trajectory noise: p0 noise at 0-1, then A
    # from frame 2, correct at frame 3 -> 1 frame (not 3).
    s = score(*rows((0, 0, _, _), (1, 0, _, _), (2, 0, _, A), (3, 0, A, A)))
    assert s.frames_to_first_correct_median == 1.0
    assert (s.tp, s.fp, s.fn, s.tn) == (1, 0, 1, 2)


def test_only_wrong_labels_leaves_recall_undefined_and_precision_zero():
    # One marker point given the wrong label: FP (wrong) only, no FN, so recall is 0/0 (NaN,
    # None in JSON) and precision 0. Accuracy 0.
    s = score(*rows((0, 0, B, A)), label_names=NAMES)
    assert (s.tp, s.fp, s.fn, s.tn, s.fp_wrong) == (0, 1, 0, 0, 1)
    assert s.precision == 0.0 and math.isnan(s.recall) and s.accuracy == 0.0
    d = s.as_dict()
    assert d["recall"] is None and d["frames_to_first_correct_median"] is None
    json.dumps(d, allow_nan=False)  # strict JSON
    assert d["per_label"]["A"]["wrong"] == 1 and d["per_label"]["B"]["fp"] == 1


def test_empty_input():
    s = score(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
    assert s.n_points == 0 and math.isnan(s.accuracy) and math.isnan(s.mean_frame_accuracy)
    assert s.per_label == () and s.n_tracklets == 0
    json.dumps(s.as_dict(), allow_nan=False)
    assert "points 0" in s.table()


def test_bad_arrays_are_rejected():
    with pytest.raises(ValueError, match="differ in length"):
        score([0, 1], [0], [0, 0], [0, 0])
    with pytest.raises(ValueError, match="frame 1 point 2 is given more than once"):
        score([1, 0, 1], [2, 2, 2], [0, 0, 0], [0, 0, 0])


def test_table_is_readable():
    text = score(*rows(*MIXED), label_names=NAMES).table()
    assert "TP 7  FP 3 (noise 2, wrong label 1)  FN 2  TN 1" in text
    assert "accuracy 61.54 %" in text and "mean per-frame accuracy 58.33 %" in text
    assert "median 1, p95 1.9" in text
    lines = text.splitlines()
    row_b = next(line for line in lines if line.startswith("B "))
    assert row_b.split()[1:7] == ["4", "3", "3", "0", "0", "1"]


def test_table_shows_undefined_ratios_as_a_dash():
    text = score(*rows((0, 0, _, A))).table()  # nothing labelled: precision 0/0
    assert "precision -  recall 0.00 %" in text
