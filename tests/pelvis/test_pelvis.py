"""Unit tests of the pelvis parts: reference, triangle search, majority axis, side evidence, transforms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qtm_live.c3dio import Recording
from qtm_live.errors import QtmLiveError
from qtm_live.markerset import load_markerset
from qtm_live.pelvis import side
from qtm_live.pelvis.alignment import (
    body_transform,
    heading_angle,
    heading_transform,
    rotation_error_deg,
)
from qtm_live.pelvis.candidates import find_triangles
from qtm_live.pelvis.evidence import SideEvidence
from qtm_live.pelvis.majority_axis import majority_axis_ok
from qtm_live.pelvis.reference import reference_from_calibration, reference_from_markerset
from qtm_live.pelvis.window import PointWindow
from qtm_live.stages.pelvis import PelvisParams, thesis_tolerances
from qtm_live.triangle_frame import apply

MS = load_markerset()
REF = reference_from_markerset(MS)
I = MS.index
S, L, R, STOM = I["SPINE"], I["LWAIST"], I["RWAIST"], I["STOM"]

THESIS = thesis_tolerances(PelvisParams())  # the thesis's tolerances (the defaults)


def posed(rot: np.ndarray, shift=(1000.0, -500.0, 2000.0), positions=None) -> np.ndarray:
    """The T-pose (or given body-frame positions) turned by rot and moved."""
    p = MS.tpose_array if positions is None else positions
    return p @ rot.T + np.asarray(shift)


# -- reference -------------------------------------------------------------------------------
def test_markerset_reference_is_the_swimmer_pelvis():
    assert REF.d_spine_left == pytest.approx(191.18, abs=0.01)
    assert REF.d_waists == pytest.approx(300.0)
    assert REF.angles[0] == pytest.approx(103.37, abs=0.01)
    assert REF.spine_dominant
    assert REF.scale == 1.0
    assert REF.decoy_tilt is not None


def test_calibration_of_the_tpose_gives_the_markerset_reference():
    rot = Rotation.from_euler("xyz", [170, 20, 60], degrees=True).as_matrix()
    frames = np.stack([posed(rot, (0, 0, 0)), posed(rot, (10, 0, 0))]).astype(np.float32)
    rec = Recording(
        labels=list(MS.labels),
        rate=100.0,
        positions=frames,
        residuals=np.zeros((2, 21), np.float32),
    )
    cal = reference_from_calibration(rec, MS)
    assert cal.scale == pytest.approx(1.0)
    np.testing.assert_allclose(cal.tilt, REF.tilt, atol=1e-6)
    np.testing.assert_allclose(cal.template, REF.template, atol=1e-3)


def test_calibration_missing_a_pelvis_marker_takes_it_from_the_markerset():
    # The trial names SPINE otherwise: its place comes from the marker set's pelvis, fitted
    # to the waists and trunk the trial has (here the T-pose itself, so exactly the set's).
    labels = [n if n != "SPINE" else "SACR" for n in MS.labels]
    rec = Recording(
        labels=labels,
        rate=100.0,
        positions=MS.tpose_array[None].astype(np.float32),
        residuals=np.zeros((1, 21), np.float32),
    )
    cal = reference_from_calibration(rec, MS)
    assert cal.d_spine_left == pytest.approx(REF.d_spine_left, abs=1e-3)
    assert cal.angles[0] == pytest.approx(REF.angles[0], abs=1e-3)


def test_calibration_with_nothing_usable_is_an_error():
    rec = Recording(
        labels=["LHEAD", "RHEAD"],
        rate=100.0,
        positions=MS.tpose_array[None, :2].astype(np.float32),
        residuals=np.zeros((1, 2), np.float32),
        source="trial.c3d",
    )
    with pytest.raises(QtmLiveError, match="trial.c3d: has 2 of the 21 marker-set labels"):
        reference_from_calibration(rec, MS)


def test_tolerances_scale_with_the_subject():
    small = REF.__class__(**{**REF.__dict__, "scale": 0.9, "distance_sd": 3.0})
    t = THESIS.scaled(small)
    assert t.side_mm == pytest.approx(21.6)
    assert t.sd_distance_mm == pytest.approx(9.0)  # three times the measured SD, larger than 4.5
    assert t.spine_angle_deg == 6.0


# -- triangle search -------------------------------------------------------------------------
def _window_of(frames: list[np.ndarray]) -> tuple[PointWindow, np.ndarray]:
    w = PointWindow(20)
    slots = None
    for pts in frames:
        slots = w.push(np.arange(len(pts)) * 2 + 1, pts.astype(np.float32))
    return w, slots


def _moving_body(
    n: int, rng, wobble_marker: int | None = None, extra: np.ndarray | None = None
) -> list[np.ndarray]:
    out = []
    for t in range(n):
        rot = Rotation.from_euler("xyz", [90 + 2 * t, 10, 3 * t], degrees=True).as_matrix()
        p = posed(rot, (20.0 * t, 0, 1500)) + rng.normal(scale=0.5, size=(21, 3))
        if wobble_marker is not None:
            p[wobble_marker] += np.array([0, 0, 30.0 * np.sin(t)])
        if extra is not None:
            p = np.concatenate([p, extra])
        out.append(p)
    return out


def test_finds_the_pelvis_with_spine_first():
    rng = np.random.default_rng(0)
    w, slots = _window_of(_moving_body(15, rng))
    tris = find_triangles(w, slots, REF, THESIS, min_common=10)
    assert tris, "the rigid pelvis triangle must be found"
    best = tris[0]
    assert best.slots[0] == slots[S]
    assert set(best.slots[1:]) == {slots[L], slots[R]}
    # Nothing else on this body is a pelvis-like rigid isosceles triangle.
    assert all(t.slots[0] in (slots[S], slots[STOM]) for t in tris)


def test_a_pelvis_marker_that_moves_is_not_rigid():
    rng = np.random.default_rng(1)
    w, slots = _window_of(_moving_body(15, rng, wobble_marker=L))
    tris = find_triangles(w, slots, REF, THESIS, min_common=10)
    assert not any(set(t.slots) == {slots[S], slots[L], slots[R]} for t in tris)


def test_needs_enough_common_frames():
    rng = np.random.default_rng(2)
    w, slots = _window_of(_moving_body(6, rng))
    assert find_triangles(w, slots, REF, THESIS, min_common=10) == []


def test_size_range_admits_a_smaller_subject():
    rng = np.random.default_rng(3)
    frames = [p * 0.88 for p in _moving_body(15, rng)]
    w, slots = _window_of(frames)
    strict = find_triangles(w, slots, REF, THESIS, min_common=10)
    loose = find_triangles(w, slots, REF, THESIS, min_common=10, size_range=(0.85, 1.15))
    assert not any(set(t.slots) == {slots[S], slots[L], slots[R]} for t in strict)
    assert any(t.slots[0] == slots[S] and abs(t.size - 0.88) < 0.02 for t in loose)


def test_static_noise_triangle_of_wrong_shape_is_rejected():
    # An equilateral rigid triangle of pelvis size: rigid and isosceles, but the spine angle
    # (60) is not larger than the other two together, nor close to the marker set's 103.
    tri = np.array([[0, 0, 0], [250, 0, 0], [125, 216.5, 0]], float) + 5000
    frames = [tri + np.random.default_rng(k).normal(scale=0.3, size=(3, 3)) for k in range(15)]
    w, slots = _window_of(frames)
    assert find_triangles(w, slots, REF, THESIS, min_common=10) == []


def test_majority_axis_rejects_a_waist_line_along_the_body():
    rng = np.random.default_rng(4)
    frames = _moving_body(15, rng)
    w, slots = _window_of(frames)
    tri = find_triangles(w, slots, REF, THESIS, min_common=10)[0]
    ok, why = majority_axis_ok(w, tri, THESIS, max_points=25)
    assert ok, why
    # Lay the "waists" along the body's long axis: LHEAD and an ankle as fake waists.
    fake = tri.__class__(
        slots=(int(slots[S]), int(slots[I["LHEAD"]]), int(slots[I["LANKLE"]])),
        cost=0.0,
        common_rows=tri.common_rows,
    )
    ok, why = majority_axis_ok(w, fake, THESIS, max_points=25)
    assert not ok and "majority axis" in why


def test_majority_axis_not_applied_on_noisy_frames():
    rng = np.random.default_rng(5)
    noise = rng.normal(scale=400, size=(20, 3)) + np.array([0, 0, 2000.0])
    frames = _moving_body(15, rng, extra=noise)
    w, slots = _window_of(frames)
    tri = find_triangles(w, slots, REF, THESIS, min_common=10)[0]
    ok, why = majority_axis_ok(w, tri, THESIS, max_points=25)
    assert ok and "not applied" in why


# -- side evidence ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "euler", [(0, 0, 0), (180, 0, 0), (90, 0, 45), (0, 90, 0), (0, -90, 130), (37, 151, -80)]
)
def test_template_chirality_tells_left_without_history(euler):
    rot = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
    p = posed(rot)
    others = np.delete(p, [S, L, R], axis=0)
    delta, score, _ = side.body_fit_scores(others, p[S], p[L], p[R], REF, 120.0)
    assert delta > 50.0 and score < 5.0
    swapped, _, _ = side.body_fit_scores(others, p[S], p[R], p[L], REF, 120.0)
    assert swapped == pytest.approx(-delta)


def test_decoy_margin_flags_stom_as_apex():
    rot = Rotation.from_euler("xyz", [20, 130, 10], degrees=True).as_matrix()
    p = posed(rot)
    others = np.delete(p, [S, L, R], axis=0)
    assert side.body_fit_scores(others, p[S], p[L], p[R], REF, 120.0)[2] < 0
    others = np.delete(p, [STOM, L, R], axis=0)
    assert side.body_fit_scores(others, p[STOM], p[L], p[R], REF, 120.0)[2] > 20.0


def test_translation_evidence_follows_the_nearer_waist():
    p0 = MS.tpose_array[[S, L, R]]
    shift = np.array([300.0, 40.0, -20.0])
    assert side.translation_evidence(*p0, p0[0] + shift, p0[1] + shift, p0[2] + shift) > 500
    assert side.translation_evidence(*p0, p0[0] + shift, p0[2] + shift, p0[1] + shift) < -500
    # A quarter turn about the spine-to-waist-midpoint line during the gap leaves both waists
    # equally far from either moved waist: no evidence either way (the thesis's "ask a person").
    axis = p0[1:].mean(axis=0) - p0[0]
    q = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.pi / 2).as_matrix()
    p1 = (p0 - p0[0]) @ q.T + p0[0]
    assert abs(side.translation_evidence(*p0, *p1)) < 1e-6


def test_travel_evidence_is_headfirst():
    rot = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # lying, head towards +x
    p = posed(rot)
    head = rot[:, 2] * 1000.0
    assert side.travel_evidence(head, p[S], p[L], p[R], REF, 400.0) > 0.5
    assert side.travel_evidence(head, p[S], p[R], p[L], REF, 400.0) < -0.5
    assert side.travel_evidence(head * 0.1, p[S], p[L], p[R], REF, 400.0) == 0.0


def test_side_evidence_swaps_only_on_sustained_contrary_evidence():
    ev = SideEvidence(per_step=1.0, ceiling=10.0, flip=3.0)
    assert ev.start(-2.0, "template") is True  # negative at start: swap right away
    assert ev.total == 2.0
    assert ev.add(-7.0, "template") is False  # one observation moves it by per_step at most
    for _ in range(4):
        assert ev.add(-1.0, "template") is False  # 1 -> -3, exactly -flip: not yet
    assert ev.add(-1.0, "template") is True  # below -3.0: swapped, and the total re-based
    assert ev.source.startswith("swapped by")
    assert 0.9 < ev.confidence < 1.0


# -- transforms ------------------------------------------------------------------------------
@pytest.mark.parametrize("euler", [(0, 0, 0), (180, 0, 0), (0, 90, 0), (90, 0, 0), (33, -120, 77)])
def test_body_transform_undoes_any_attitude(euler):
    rot = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
    p = posed(rot)
    t = body_transform(p[S], p[L], p[R], REF)
    assert t.dtype == np.float64 and t.shape == (4, 4)
    centre = MS.tpose_array[[S, L, R]].mean(axis=0)
    np.testing.assert_allclose(apply(t, p), MS.tpose_array - centre, atol=1e-6)


@pytest.mark.parametrize("psi", [0.0, 75.0, -150.0])
def test_heading_faces_plus_x_upright_and_upside_down(psi):
    rz = Rotation.from_euler("z", psi, degrees=True).as_matrix()
    p = posed(rz)
    assert np.degrees(heading_angle(p[S], p[L], p[R], REF)) == pytest.approx(psi, abs=1e-6)
    t = heading_transform(p[S], p[L], p[R], REF)
    aligned = apply(t, p)
    # Faces +x, the pelvis centre at x = y = 0, heights kept.
    np.testing.assert_allclose(aligned[:, 2], p[:, 2], atol=1e-9)
    np.testing.assert_allclose(aligned[[S, L, R], :2].mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(
        aligned[:, :2],
        MS.tpose_array[:, :2] - MS.tpose_array[[S, L, R], :2].mean(axis=0),
        atol=1e-6,
    )
    # Head down (a half turn about the waist line) and prone swimming head first along the
    # heading (a quarter turn) keep the heading: it follows the waist line.
    for pitch in (180.0, 90.0, -60.0):
        q = posed(rz @ Rotation.from_euler("y", pitch, degrees=True).as_matrix())
        assert rotation_error_deg(heading_transform(q[S], q[L], q[R], REF), t) == pytest.approx(
            0.0, abs=1e-6
        )


def test_heading_of_a_swimmer_on_the_side_uses_the_forward_axis():
    rot = Rotation.from_euler(
        "xyz", [90, 0, 0], degrees=True
    ).as_matrix()  # rolled: waist line vertical
    p = posed(rot)
    forward = rot[:, 0]
    assert np.degrees(heading_angle(p[S], p[L], p[R], REF)) == pytest.approx(
        np.degrees(np.arctan2(forward[1], forward[0])), abs=1e-6
    )


# -- hot-path helpers: the same numbers as the numpy functions they stand in for -------------
def test_masked_reductions_equal_nanmean_and_nanstd_bitwise():
    from qtm_live.pelvis.reductions import masked_mean0, masked_std0

    rng = np.random.default_rng(3)
    for shape in ((20, 7), (20, 5, 3), (3, 1), (1, 4)):
        vals = rng.normal(500.0, 80.0, shape)
        seen = rng.random(shape) < 0.7
        seen[:, 0] = False  # a column never seen: NaN like numpy's
        with_nan = np.where(seen, vals, np.nan)
        with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
            want_mean, want_sd = np.nanmean(with_nan, axis=0), np.nanstd(with_nan, axis=0)
        assert np.array_equal(masked_mean0(vals, seen), want_mean, equal_nan=True)
        assert np.array_equal(masked_std0(vals, seen), want_sd, equal_nan=True)


def test_rotvec_is_the_rotation_of_the_matrix():
    from qtm_live.pelvis.motion import _rotmat, _rotvec

    for rv in ([0.01, -0.02, 0.03], [0.0, 0.0, 0.0], [0.5, 0.1, -0.2]):
        assert np.allclose(_rotvec(_rotmat(np.array(rv))), rv, atol=1e-9)
    assert np.array_equal(_rotvec(_rotmat(np.array([np.pi, 0.0, 0.0]))), np.zeros(3))
    assert np.isnan(_rotvec(np.full((3, 3), np.nan))).all()


def test_spin_is_learned_from_turning_triangles_and_not_from_degenerate_ones():
    from qtm_live.pelvis.motion import PelvisMotion, _rotmat

    motion = PelvisMotion(None, 1.0, None)  # type: ignore[arg-type]
    tri = np.array([[-100.0, 0, 0], [0, 150, 0], [0, -150, 0]])
    turn = _rotmat(np.array([0.0, 0.0, 0.02]))  # 0.02 rad a frame about z
    for t in range(3):
        motion.t = t
        motion._learn_spin(tri @ np.linalg.matrix_power(turn, t).T)
    # two updates of the running mean (0.7 old + 0.3 new) from zero
    np.testing.assert_allclose(motion.spin, [0, 0, 0.02 * (0.3 + 0.7 * 0.3)], atol=1e-9)
    before = motion.spin.copy()
    motion.t = 3
    motion._learn_spin(np.array([[0.0, 0, 0], [0, 150, 0], [0, -150, 0]]))  # apex on the line
    motion.t = 4
    motion._learn_spin(tri)
    np.testing.assert_array_equal(motion.spin, before)  # nothing learned across the gap


def test_coordinate_sums_equal_numpy_reductions_bitwise():
    from qtm_live.pelvis.reductions import cross3, dist3, dot3, mean_last, norm3

    rng = np.random.default_rng(5)
    a, b = rng.normal(0.0, 700.0, (2, 40, 6, 3))
    assert np.array_equal(norm3(a), np.linalg.norm(a, axis=-1))
    assert np.array_equal(dist3(a, b[:1]), np.linalg.norm(a - b[:1], axis=-1))
    assert np.array_equal(dot3(a, b), np.sum(a * b, axis=-1))
    assert np.array_equal(mean_last(a[..., 0]), a[..., 0].mean(axis=-1))
    assert np.array_equal(cross3(a, b[:1]), np.cross(a, b[:1]))


def _body_fit_reference(points, s, w1, w2, ref, cap_mm, size=1.0):
    """The template and decoy scores written the direct way (three scorings, reductions over
    the coordinate axis): what side.body_fit_scores computes with fewer numpy calls."""
    from qtm_live.triangle_frame import triangle_axes

    def scores(tilt, offset, template):
        raw = triangle_axes(np.stack([s, s]), np.stack([w1, w2]), np.stack([w2, w1]))
        pred = centre + np.einsum("kj,hij->hki", template - offset, raw @ tilt.T)
        diff = pred[:, :, None, :] - points[None, None, :, :]
        d = np.sqrt(np.min(np.sum(diff * diff, axis=-1), axis=2))
        return np.minimum(d, cap_mm).mean(axis=1)

    centre = (s + w1 + w2) / 3.0
    sc = scores(ref.tilt, np.zeros(3), ref.template * size)
    keep = np.array([n != "STOM" for n in ref.template_names])
    real = scores(ref.tilt, np.zeros(3), ref.template[keep] * size).min()
    decoy = scores(ref.decoy_tilt, ref.decoy_offset * size, ref.template[keep] * size).min()
    return float(sc[1] - sc[0]), float(sc.min()), float(real - decoy)


def test_body_fit_scores_equal_the_direct_computation_bitwise():
    rng = np.random.default_rng(6)
    for k in range(300):
        pts = rng.normal(0.0, 500.0, (int(rng.integers(1, 50)), 3)) + rng.normal(0, 2000, 3)
        s, w1, w2 = (pts[0] + rng.normal(0.0, 150.0, 3) for _ in range(3))
        size = 1.0 if k % 2 else float(rng.uniform(0.85, 1.15))
        got = side.body_fit_scores(pts, s, w1, w2, REF, 120.0 * size, size)
        assert got == _body_fit_reference(pts, s, w1, w2, REF, 120.0 * size, size)
    # The tracker's form (all points, the triangle's own left out) gives the same numbers.
    pts = rng.normal(0.0, 500.0, (30, 3))
    full = side.body_fit(pts, pts[3], pts[7], pts[9], REF, 120.0, 1.0, exclude=[3, 7, 9])
    rest = np.delete(pts, [3, 7, 9], axis=0)
    assert full[:3] == side.body_fit_scores(rest, pts[3], pts[7], pts[9], REF, 120.0, 1.0)
