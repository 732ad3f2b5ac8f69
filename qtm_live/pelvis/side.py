"""Telling the left waist from the right without a person (thesis algorithm 6, plus chirality).

A pelvis triangle is isosceles, so its geometry alone cannot say which waist is left. Three kinds
of evidence, each a signed number (positive: waist 1 is the LEFT waist), are combined by the
tracker as they arrive:

- chirality / template: for each of the two hypotheses the body frame follows from the triangle
  (y from right to left waist, the triangle's normal tilted by the subject's pelvis tilt gives up
  and the spine gives forward). Under the wrong one the body is upside down, so the trunk and hip
  markers (CHST, STOM, shoulders, head, hips) are predicted where there are none. The mean
  (capped) distance from each predicted marker to the nearest point is compared. Labelled CHST or
  STOM from upstream, when present, are used directly. Needs no history;
- direction of travel: swimmers travel head first, so a fast pelvis moves along body +z; weak;
- translation (algorithm 6): the previous triangle moved by its spine's displacement onto the new
  one; the waist it lands nearer keeps the side. Only as good as the gap is short.
"""

from __future__ import annotations

import numpy as np

from qtm_live.pelvis.reference import PelvisReference, triangle_axes


def body_axes(
    s: np.ndarray, left: np.ndarray, right: np.ndarray, ref: PelvisReference
) -> np.ndarray:
    """(3, 3) body axes (columns, world coordinates) from a labelled pelvis triangle."""
    return triangle_axes(s, left, right) @ ref.tilt.T


def _hypothesis_axes(apex: np.ndarray, w1: np.ndarray, w2: np.ndarray) -> np.ndarray:
    """(2, 3, 3) triangle axes under W1-left and W1-right (before the subject's tilt)."""
    return triangle_axes(np.stack([apex, apex]), np.stack([w1, w2]), np.stack([w2, w1]))


def _scores(points, centre, raw_axes, tilt, offset, template, cap_mm) -> np.ndarray:
    """(2,) template scores of the hypotheses W1-left and W1-right: mean over template markers
    of the distance from the predicted position to the nearest point, capped."""
    axes = raw_axes @ tilt.T  # (2, 3, 3)
    pred = centre + np.einsum("kj,hij->hki", template - offset, axes)
    diff = pred[:, :, None, :] - points[None, None, :, :]
    d = np.sqrt(np.min(np.sum(diff * diff, axis=-1), axis=2))  # (2, k)
    return np.minimum(d, cap_mm).mean(axis=1)


def body_fit_scores(
    points: np.ndarray,
    s: np.ndarray,
    w1: np.ndarray,
    w2: np.ndarray,
    ref: PelvisReference,
    cap_mm: float,
    size: float = 1.0,
) -> tuple[float, float, float]:
    """How well (spine, waist 1, waist 2) explains the other points: (evidence, best score,
    decoy margin), computed together because the tracker asks for all three and they share the
    hypotheses' axes.

    - evidence = score(W1 right) - score(W1 left) in mm, where a hypothesis' score is the mean
      over template markers of the distance to the nearest point, capped at cap_mm; positive:
      waist 1 is the left one. `best` is the better hypothesis' score;
    - decoy margin: how much better (mm) the body is explained if the apex is STOM rather than
      SPINE (the STOM / waist triangle is the one near-copy of the pelvis on the body);
      positive: decoy. The STOM template marker is left out of both of its scores.
    `points` are the other usable points of the frame (pelvis excluded); `size` scales the
    template to the subject."""
    if len(points) == 0:
        return 0.0, cap_mm, -np.inf
    centre = (s + w1 + w2) / 3.0
    raw = _hypothesis_axes(s, w1, w2)
    if len(ref.template):
        sc = _scores(points, centre, raw, ref.tilt, np.zeros(3), ref.template * size, cap_mm)
        evidence, best = float(sc[1] - sc[0]), float(sc.min())
    else:
        evidence, best = 0.0, cap_mm
    return evidence, best, _decoy(points, centre, raw, ref, cap_mm, size)


def _decoy(points, centre, raw, ref: PelvisReference, cap_mm: float, size: float) -> float:
    if ref.decoy_tilt is None:
        return -np.inf
    keep = np.array([n != "STOM" for n in ref.template_names])
    tmpl = ref.template[keep] * size
    real = _scores(points, centre, raw, ref.tilt, np.zeros(3), tmpl, cap_mm).min()
    decoy = _scores(points, centre, raw, ref.decoy_tilt, ref.decoy_offset * size, tmpl, cap_mm).min()
    return float(real - decoy)


def labelled_evidence(
    points: np.ndarray,
    labels: np.ndarray,
    s: np.ndarray,
    w1: np.ndarray,
    w2: np.ndarray,
    ref: PelvisReference,
    label_index: dict[str, int],
) -> float:
    """Same comparison for points an upstream stage already labelled as template markers
    (CHST, STOM, ...): distance to the predicted position under each hypothesis (mm)."""
    want = {label_index[n]: k for k, n in enumerate(ref.template_names) if n in label_index}
    rows = [(i, want[int(lab)]) for i, lab in enumerate(labels) if int(lab) in want]
    if not rows:
        return 0.0
    pi, ti = np.array(rows).T
    centre = (s + w1 + w2) / 3.0
    out = []
    for left, right in ((w1, w2), (w2, w1)):
        pred = centre + ref.template[ti] @ body_axes(s, left, right, ref).T
        out.append(float(np.linalg.norm(pred - points[pi], axis=1).sum()))
    return out[1] - out[0]


def travel_evidence(
    velocity: np.ndarray,
    s: np.ndarray,
    w1: np.ndarray,
    w2: np.ndarray,
    ref: PelvisReference,
    min_speed: float,
) -> float:
    """Head-first travel: +1 .. -1 as the pelvis velocity points along body +z of hypothesis
    W1-left rather than W1-right, zero below min_speed (mm/s)."""
    speed = float(np.linalg.norm(velocity))
    if not np.isfinite(speed) or speed < min_speed:
        return 0.0
    za = body_axes(s, w1, w2, ref)[:, 2]
    zb = body_axes(s, w2, w1, ref)[:, 2]
    return float(velocity @ (za - zb)) / (2.0 * speed)


def translation_evidence(
    prev_s: np.ndarray,
    prev_left: np.ndarray,
    prev_right: np.ndarray,
    s: np.ndarray,
    w1: np.ndarray,
    w2: np.ndarray,
) -> float:
    """Algorithm 6: move the previous triangle by its spine's displacement; positive (mm) when
    W1 lies nearer the moved left waist (and W2 nearer the moved right waist) than the reverse."""
    shift = s - prev_s
    lp, rp = prev_left + shift, prev_right + shift
    same = np.linalg.norm(lp - w1) + np.linalg.norm(rp - w2)
    swap = np.linalg.norm(lp - w2) + np.linalg.norm(rp - w1)
    return float(swap - same)
