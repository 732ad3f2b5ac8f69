"""Pelvis tolerances learned from the subject variation model, for subjects with no calibration.

The thesis tolerances (tables 4-1, 4-2, 4-12) were set on one subject's calibrated pelvis. An
uncalibrated swimmer may be any body of `qtm_live.synth.subject`: stature 1.1-2.1 m, pelvis
width +-20 %, markers up to 30 mm off the protocol. Here the marker set's T-pose is rebuilt
for many such subjects and the spread of what the detector compares is measured:

- the pelvis size against the marker set's (the detector's `size_range`);
- after scaling by that size, how far the three sides and three angles are from the marker
  set's, and how unequal the two spine-waist sides and the two waist angles are (isosceles);
- how far the body template (hips, trunk, head in the pelvis body frame) is from the marker
  set's, mean over the template markers, at the marker set's size;
- the body's size (stature) against the pelvis triangle's: a narrow pelvis on a tall body
  (`body_ratio_range`, the body sizes the detector tries its template at);
- how far the pelvis lines are from perpendicular to the trunk (the majority-axis criteria of
  thesis algorithm 5: the spine-to-waist-midpoint line and the waist line against the axis,
  here the pelvis-to-head axis of the standing body), beyond the marker set's own angle: a
  subject's pelvis tilt and marker heights move the spine marker against the waists.

A tolerance is then the larger of the thesis value and the measured spread's upper quantile
(`coverage`) plus the thesis value (the thesis tolerance is for noise and motion on top of a
known body). Computed once per marker set (a few hundred T-poses: well under a second).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from qtm_live.markerset import MarkerSet, triangle_angles_deg
from qtm_live.pelvis.reference import PELVIS, reference_from_markerset
from qtm_live.pelvis.tolerances import Tolerances

N_SUBJECTS = 400
COVERAGE = 0.995


@dataclass(frozen=True)
class PelvisSpread:
    """What varies between subjects, at the `coverage` quantile (mm at the marker set's size)."""

    size_range: tuple[float, float]
    side_mm: float  # a side against the size-scaled marker-set side
    spine_angle_deg: float
    waist_angle_deg: float
    isosceles_side_mm: float  # |spine-left - spine-right|
    isosceles_angle_deg: float  # |waist angle left - right|
    template_mm: float  # mean template-marker distance against the marker set's
    sww_deg: float  # spine-to-waist line's deviation from perpendicular, beyond the set's own
    ww_deg: float  # waist line's deviation from perpendicular, beyond the set's own
    n_subjects: int
    body_ratio_range: tuple[float, float] = (1.0, 1.0)  # stature over pelvis size, both scaled

    def template_size_ratios(self, step: float = 0.05) -> tuple[float, ...]:
        """Body sizes (against the pelvis triangle's) a search fits the template at: 1, and
        where the range reaches past `step` either side, points within `step` of its ends."""
        lo, hi = self.body_ratio_range
        out = [1.0]
        if lo < 1.0 - step:
            out.append(lo * (1.0 + step))
        if hi > 1.0 + step:
            out.append(hi / (1.0 + step))
        return tuple(out)

    def widen(self, tol: Tolerances) -> Tolerances:
        """Thesis tolerances widened to cover the subjects (never narrower than the thesis)."""
        return replace(
            tol,
            side_mm=max(tol.side_mm, tol.side_mm + max(self.side_mm, self.isosceles_side_mm)),
            spine_angle_deg=tol.spine_angle_deg + self.spine_angle_deg,
            waist_angle_deg=tol.waist_angle_deg
            + max(self.waist_angle_deg, self.isosceles_angle_deg),
            maj_sww_deg=tol.maj_sww_deg + self.sww_deg,
            maj_ww_deg=tol.maj_ww_deg + self.ww_deg,
        )


def _subject_tposes(ms: MarkerSet, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, markers, 3) T-pose marker positions of `n` varied subjects and (n,) statures."""
    from qtm_live.synth.body import build_body
    from qtm_live.synth.subject import MAX_HEIGHT_MM, MIN_HEIGHT_MM
    from qtm_live.synth.take import subject_for

    rng = np.random.default_rng(seed)
    out, heights = [], []
    for _ in range(n):
        height = float(rng.uniform(MIN_HEIGHT_MM, MAX_HEIGHT_MM))
        body = build_body(ms, subject=subject_for(ms, int(rng.integers(2**31)), height))
        out.append(body.joints[body.marker_segment] + body.marker_offset)
        heights.append(height)
    return np.stack(out), np.asarray(heights)


def _perpendicular_deviation_deg(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(n,) degrees by which each v is off perpendicular to its axis (unsigned)."""
    c = np.abs(np.sum(v * axis, axis=-1)) / (
        np.linalg.norm(v, axis=-1) * np.linalg.norm(axis, axis=-1) + 1e-9
    )
    return 90.0 - np.degrees(np.arccos(np.clip(c, 0.0, 1.0)))


def _pelvis_line_deviations(pos: np.ndarray, ms: MarkerSet) -> tuple[np.ndarray, np.ndarray]:
    """Spine-to-waist-midpoint and waist-line deviations from perpendicular to the trunk axis
    (pelvis centre to the head's centre), for (n, markers, 3) standing bodies."""
    i = ms.index
    s, lw, rw = (pos[:, i[name]] for name in PELVIS)
    head = [i[n] for n in ("LHEAD", "RHEAD") if n in i]
    top = pos[:, head].mean(axis=1) if head else pos[:, i["CHST"]]
    axis = top - (s + lw + rw) / 3.0
    return (
        _perpendicular_deviation_deg(0.5 * (lw + rw) - s, axis),
        _perpendicular_deviation_deg(lw - rw, axis),
    )


def _nominal_tpose(ms: MarkerSet) -> np.ndarray:
    """(markers, 3) T-pose of the marker set's own (unvaried) body."""
    from qtm_live.synth.body import build_body

    body = build_body(ms)
    return body.joints[body.marker_segment] + body.marker_offset


def measure_spread(
    ms: MarkerSet, n: int = N_SUBJECTS, seed: int = 0, coverage: float = COVERAGE
) -> PelvisSpread:
    """The spread of the pelvis and body template over `n` subjects of the variation model."""
    ref = reference_from_markerset(ms)
    pos, heights = _subject_tposes(ms, n, seed)
    i = ms.index
    s, lw, rw = (pos[:, i[name]] for name in PELVIS)
    d_sl = np.linalg.norm(s - lw, axis=-1)
    d_sr = np.linalg.norm(s - rw, axis=-1)
    d_ww = np.linalg.norm(lw - rw, axis=-1)
    size = (d_sl + d_sr + d_ww) / (ref.d_spine_left + ref.d_spine_right + ref.d_waists)
    side_dev = np.max(
        np.abs(
            np.stack([d_sl, d_sr, d_ww], 1) / size[:, None]
            - [ref.d_spine_left, ref.d_spine_right, ref.d_waists]
        ),
        axis=1,
    )
    ang = triangle_angles_deg(s, lw, rw)
    m_w = 0.5 * (ref.angles[1] + ref.angles[2])
    spine_dev = np.abs(ang[:, 0] - ref.angles[0])
    waist_dev = np.max(np.abs(ang[:, 1:] - m_w), axis=1)
    iso_side = np.abs(d_sl - d_sr) / size
    iso_ang = np.abs(ang[:, 1] - ang[:, 2])
    # Template in the T-pose body frame (the marker set's reference has no tilt: the T-pose
    # is the body frame), about the pelvis centre, scaled back to the marker set's size.
    names = list(ref.template_names)
    cols = [i[nm] for nm in names]
    centre = (s + lw + rw) / 3.0
    local = (pos[:, cols] - centre[:, None]) / size[:, None, None]
    template = np.mean(np.linalg.norm(local - ref.template[None], axis=-1), axis=1)
    q = lambda v: float(np.quantile(v, coverage))
    lo, hi = np.quantile(size, [1 - coverage, coverage])
    ratio = heights / ms.reference_height_mm / size
    sww, ww = _pelvis_line_deviations(pos, ms)
    sww_0, ww_0 = _pelvis_line_deviations(_nominal_tpose(ms)[None], ms)
    return PelvisSpread(
        size_range=(float(lo) * 0.97, float(hi) * 1.03),
        side_mm=q(side_dev),
        spine_angle_deg=q(spine_dev),
        waist_angle_deg=q(waist_dev),
        isosceles_side_mm=q(iso_side),
        isosceles_angle_deg=q(iso_ang),
        template_mm=q(template),
        sww_deg=max(0.0, q(sww) - float(sww_0[0])),
        ww_deg=max(0.0, q(ww) - float(ww_0[0])),
        n_subjects=n,
        body_ratio_range=(float(np.quantile(ratio, 1 - coverage)), q(ratio)),
    )


@lru_cache(maxsize=8)
def _cached(ms_json: str) -> PelvisSpread:
    return measure_spread(MarkerSet.model_validate_json(ms_json))


def spread_for(ms: MarkerSet) -> PelvisSpread:
    """`measure_spread` of a marker set, computed once per set per process."""
    return _cached(ms.model_dump_json())
