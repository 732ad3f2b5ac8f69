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

`body_fit` runs every other frame of a tracked pelvis, so it makes few numpy calls (one
nearest-point search for all hypotheses, sums over x, y, z written out in numpy's order);
tests/pelvis/test_pelvis.py checks it against the direct computation.
"""

from __future__ import annotations

import math

import numpy as np

from qtm_live.kernels.nearest import nearest_capped
from qtm_live.pelvis.reductions import mean_last
from qtm_live.pelvis.reference import PelvisReference
from qtm_live.triangle_frame import triangle_axes


def body_axes(
    s: np.ndarray, left: np.ndarray, right: np.ndarray, ref: PelvisReference
) -> np.ndarray:
    """(3, 3) body axes (columns, world coordinates) from a labelled pelvis triangle."""
    return triangle_axes(s, left, right) @ ref.tilt.T


# Column signs of the triangle axes under W1-left and W1-right: swapping the waists negates y
# (w2 - w1 is exactly -(w1 - w2)) and so z, and leaves x as it is.
_HYPOTHESES = np.array([[[1.0, 1.0, 1.0]], [[1.0, -1.0, -1.0]]])


class _TemplateCache:
    """What body_fit_scores derives from a reference on every call, derived once per reference
    (the tracker's reference never changes): the template rows without STOM for the decoy test."""

    def __init__(self, ref: PelvisReference) -> None:
        self.ref = ref
        self.keep = np.array([n != "STOM" for n in ref.template_names], bool)
        self.keep_idx = np.flatnonzero(self.keep)
        self.k = len(ref.template)
        # Columns of [real | decoy] distances for the decoy test's two sums: the real ones
        # without STOM, then the decoy's (as many: the same template rows).
        self.pair_idx = np.concatenate([self.keep_idx, self.k + np.arange(len(self.keep_idx))])
        self.zeros = np.zeros(3)
        self.size: float | None = None
        self.real: np.ndarray | None = None
        self.decoy: np.ndarray | None = None

    def templates(self, size: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Template rows scaled to the subject (minus the hypothesis' offset): the real one and
        the decoy's; made again only when the size changes (never, with a calibration)."""
        if size != self.size:
            ref = self.ref
            self.real = ref.template * size - self.zeros
            self.decoy = (
                None
                if ref.decoy_tilt is None
                else ref.template[self.keep] * size - ref.decoy_offset * size
            )
            self.size = size
        return self.real, self.decoy  # type: ignore[return-value]


_CACHE: dict[int, _TemplateCache] = {}


def _cache(ref: PelvisReference) -> _TemplateCache:
    c = _CACHE.get(id(ref))
    if c is None or c.ref is not ref:
        if len(_CACHE) > 64:  # references are made per stage reset: keep the dict bounded
            _CACHE.clear()
        c = _CACHE[id(ref)] = _TemplateCache(ref)
    return c


def _nearest(
    points: np.ndarray, pred: np.ndarray, cap_mm: float, exclude: list[int] | None = None
) -> np.ndarray:
    """(h, k) distance from each predicted template marker to the nearest point, capped;
    the points at indices `exclude` are left out (qtm_live/kernels/nearest.py)."""
    return nearest_capped(points, pred, cap_mm, np.array(exclude or (), np.int64))


def body_fit_scores(
    points: np.ndarray,
    s: np.ndarray,
    w1: np.ndarray,
    w2: np.ndarray,
    ref: PelvisReference,
    cap_mm: float,
    size: float = 1.0,
) -> tuple[float, float, float]:
    """(evidence, best score, decoy margin) of `body_fit`, without the axes."""
    return body_fit(points, s, w1, w2, ref, cap_mm, size)[:3]


def body_fit(
    points: np.ndarray,
    s: np.ndarray,
    w1: np.ndarray,
    w2: np.ndarray,
    ref: PelvisReference,
    cap_mm: float,
    size: float = 1.0,
    exclude: list[int] | None = None,
) -> tuple[float, float, float, np.ndarray | None]:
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
    template to the subject. Also returns the (2, 3, 3) body axes of the hypotheses W1-left and
    W1-right it made (`body_axes` of each; None when there are no other points),
    which `travel_from_axes` reuses. `exclude`: indices into `points` to leave out (the
    triangle's own points, when `points` are all of the frame's: no copy without them). The
    decoy test's real score is the real hypotheses' distances without STOM."""
    if len(points) == (len(set(exclude)) if exclude else 0):
        return 0.0, cap_mm, -np.inf, None
    c = _cache(ref)
    centre = (s + w1 + w2) / 3.0
    raw = triangle_axes(s, w1, w2) * _HYPOTHESES  # (2, 3, 3)
    with_decoy = ref.decoy_tilt is not None
    axes = raw @ ref.tilt.T
    if not c.k and not with_decoy:
        return 0.0, cap_mm, -np.inf, axes
    # Predicted template markers under each hypothesis (h, k, 3): real, then the decoy's.
    real_t, decoy_t = c.templates(size)
    pred = centre + np.einsum("kj,hij->hki", real_t, axes)
    if with_decoy:
        pred_decoy = centre + np.einsum("kj,hij->hki", decoy_t, raw @ ref.decoy_tilt.T)
        d = _nearest(points, np.concatenate([pred, pred_decoy], axis=1), cap_mm, exclude)
        real_d = d[:, : c.k]
    else:
        real_d = _nearest(points, pred, cap_mm, exclude)
    if c.k:
        sc0, sc1 = mean_last(real_d).tolist()
        evidence, best = sc1 - sc0, _min2(sc0, sc1)
    else:
        evidence, best = 0.0, cap_mm
    if not with_decoy:
        return evidence, best, -np.inf, axes
    # Means over the template rows without STOM, real and decoy, per hypothesis.
    m = len(c.keep_idx)
    (r0, d0), (r1, d1) = mean_last(d[:, c.pair_idx].reshape(2, 2, m)).tolist()
    return evidence, best, _min2(r0, r1) - _min2(d0, d1), axes


def _min2(a: float, b: float) -> float:
    """min(a, b) as np.min takes it: NaN if either is NaN (a degenerate triangle)."""
    if a <= b:
        return a
    if b < a:
        return b
    return a if math.isnan(a) else b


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


def travel_from_axes(velocity: np.ndarray, axes: np.ndarray, min_speed: float) -> float:
    """`travel_evidence` from the hypotheses' body axes `body_fit` made for the same triangle
    (the same numbers, without making the axes again)."""
    speed = math.sqrt(velocity.dot(velocity))
    if not math.isfinite(speed) or speed < min_speed:
        return 0.0
    return float(velocity @ (axes[0][:, 2] - axes[1][:, 2])) / (2.0 * speed)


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
