"""Candidate pelvis triangles among the current frame's points (thesis algorithm 4, online).

Steps, all vectorised over the window of recent frames:
1. pairs whose current length could be a pelvis side (marker-set length +- tolerance: keeps the
   candidate set bounded) and whose length SD over the frames both were seen is < sd_distance;
2. triangles whose three sides are all such pairs, seen together on enough frames;
3. per triangle: non-collinear, angle SDs < sd_angle, spine chosen (largest angle as the thesis
   does when the subject's spine angle dominates, else the vertex that best fits the reference),
   isosceles (spine-waist lengths and waist angles equal within tolerance), spine angle larger
   than the other two together (when the reference has that property), and the table 4-2
   comparison of the window-mean lengths and angles with the reference.
The majority-axis checks of algorithm 5 are applied to the survivors by `majority_axis`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.kernels.triangles import passing_tests
from qtm_live.pelvis.reductions import cross3, dist3, dot3, masked_mean0, masked_std0, norm3
from qtm_live.pelvis.reference import PelvisReference
from qtm_live.pelvis.tolerances import Tolerances
from qtm_live.pelvis.window import PointWindow


@dataclass(frozen=True)
class Triangle:
    """A candidate pelvis: window slots (spine, waist 1, waist 2), waists in no particular side
    order, and how far its mean geometry is from the reference (normalised by tolerances)."""

    slots: tuple[int, int, int]
    cost: float
    common_rows: np.ndarray  # window rows (oldest first index) where all three were seen
    size: float = 1.0  # the triangle's size against the reference (within the allowed range)
    # Passed on fewer than min_common frames together, by matching the subject's calibrated
    # pelvis tightly (`FastMatch`): the caller asks more of its body fit before trusting it.
    fast: bool = False


@dataclass(frozen=True)
class FastMatch:
    """The single-subject short cut: with a calibration trial the pelvis triangle is known to a
    few mm, so a triangle matching it that closely needs only `min_common` frames together
    (2-4) instead of the full rigidity history. Lengths are compared per waist (shorter and
    longer spine-waist side separately, the sides being unknown), angles likewise."""

    min_common: int
    side_mm: float
    angle_deg: float


def _angles(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Interior angles (..., 3) in degrees at a, b, c."""

    def ang(p, q, r):
        # Sums over x, y, z written out (reductions: the same numbers as np.sum / norm).
        u, v = q - p, r - p
        cos = dot3(u, v) / (norm3(u) * norm3(v) + 1e-9)
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    return np.stack([ang(a, b, c), ang(b, c, a), ang(c, a, b)], axis=-1)


def find_triangles(
    window: PointWindow,
    slots: np.ndarray,
    ref: PelvisReference,
    tol: Tolerances,
    min_common: int,
    max_triangles: int = 64,
    size_range: tuple[float, float] = (1.0, 1.0),
    fast: FastMatch | None = None,
) -> list[Triangle]:
    """Candidate pelvis triangles among `slots` (the current frame's usable points).

    `size_range`: the subject's pelvis size against the reference is unknown without a
    calibration (a 1.55 m swimmer has a 10 % smaller pelvis than the 1.75 m marker set): each
    triangle's lengths are compared with the reference scaled by its own size, clipped to
    this range; angles, being scale-free, carry the shape test.

    `fast`: triangles seen together on fewer than `min_common` frames (but at least
    `fast.min_common`) also pass when they match the reference within its tight tolerances."""
    n = len(slots)
    need = min_common if fast is None else min(min_common, fast.min_common)
    if n < 3 or window.filled < need:
        return []
    hist = window.ordered(slots).astype(np.float64)  # (F, n, 3)
    cur = hist[-1]
    d_now = dist3(cur[:, None, :], cur[None, :, :])  # = np.linalg.norm(..., axis=-1)
    adj = _rigid_pairs(hist, d_now, ref, tol, size_range, need)  # step 1
    if adj is None:
        return []
    abc = _triangles_of(adj, d_now, ref, max_triangles)  # step 2
    if abc is None:
        return []
    shapes = _window_shapes(hist, d_now, *abc, ref, tol, size_range, need)
    if shapes is None:
        return []
    # Step 3: the tests, for each spine vertex worth trying.
    if ref.spine_dominant:
        spine = np.argmax(shapes.ang_mean, axis=1)
    else:
        spine = np.argmin(shapes.fit, axis=1)
    choices = [spine]
    if not ref.spine_dominant:
        # A near-equilateral pelvis (waists at the ASIS, a wide subject) leaves the spine vertex
        # to the body template: every vertex choice that passes the tests is a candidate.
        choices += [(spine + 1) % 3, (spine + 2) % 3]
    # (cost, spine choice, triangle) of every pass, each choice's best first; a stable sort by
    # cost then keeps choices in order among equal costs. Only the returned ones are built.
    passed = [
        (c, k, i)
        for k, spine in enumerate(choices)
        for c, i in _passing(shapes, spine, ref, tol, min_common, max_triangles, fast)
    ]
    passed.sort(key=lambda p: p[0])
    return [
        _triangle(shapes, choices[k], i, c, slots, min_common) for c, k, i in passed[:max_triangles]
    ]


def _rigid_pairs(
    hist: np.ndarray,
    d_now: np.ndarray,
    ref: PelvisReference,
    tol: Tolerances,
    size_range: tuple[float, float],
    need: int,
) -> np.ndarray | None:
    """Step 1: (n, n) adjacency of the pairs whose current length could be a pelvis side and
    whose length stayed steady over the frames both were seen; None if fewer than three."""
    n = d_now.shape[0]
    ww = ref.d_waists
    k_lo, k_hi = size_range
    lo_sw = min(ref.d_spine_left, ref.d_spine_right) * k_lo - tol.side_mm
    hi_sw = max(ref.d_spine_left, ref.d_spine_right) * k_hi + tol.side_mm
    side_ok = (d_now > lo_sw) & (d_now < hi_sw)
    base_ok = (d_now > ww * k_lo - tol.side_mm) & (d_now < ww * k_hi + tol.side_mm)
    plaus = np.triu(side_ok | base_ok, 1)
    ii, jj = np.nonzero(plaus)
    if len(ii) < 3:
        return None
    # Rigidity of the plausible pairs over the window.
    dd = dist3(hist[:, ii], hist[:, jj])  # (F, m)
    seen = np.isfinite(dd)
    cnt = seen.sum(axis=0)
    # np.nanstd over the frames seen, by its own operations (`reductions`: same numbers).
    sd = masked_std0(dd, seen) if dd.size else np.zeros(0)
    rigid = (cnt >= need) & (sd < tol.sd_distance_mm)
    if rigid.sum() < 3:
        return None
    adj = np.zeros((n, n), bool)
    adj[ii[rigid], jj[rigid]] = True
    adj |= adj.T
    return adj


def _triangles_of(
    adj: np.ndarray, d_now: np.ndarray, ref: PelvisReference, max_triangles: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Step 2: the vertices (A, B, C) of the triangles i < j < k with all three sides rigid,
    at most 4 x max_triangles of them; None if there is none."""
    a, b = np.nonzero(np.triu(adj, 1))
    common = adj[a] & adj[b]  # (pairs, n): third vertices adjacent to both
    pi, kk = np.nonzero(common)
    keep = kk > b[pi]
    A, B, C = a[pi[keep]], b[pi[keep]], kk[keep]
    if len(A) == 0:
        return None
    if len(A) > 4 * max_triangles:
        # A rigid cluster (noise, or a still body with wide tolerances): bound the work, keeping
        # the triangles whose shape (sorted sides over the perimeter: scale-free) is nearest
        # the reference's, not the first ones found.
        tri_sides = np.sort(np.stack([d_now[A, B], d_now[A, C], d_now[B, C]], axis=1), axis=1)
        shape = tri_sides / tri_sides.sum(axis=1, keepdims=True)
        ref_sides = np.sort([ref.d_spine_left, ref.d_spine_right, ref.d_waists])
        off = np.abs(shape - ref_sides / ref_sides.sum()).sum(axis=1)
        keep_first = np.argsort(off, kind="stable")[: 4 * max_triangles]
        A, B, C = A[keep_first], B[keep_first], C[keep_first]
    return A, B, C


# The two other vertices of each spine choice.
_OTHERS = np.array([[1, 2], [0, 2], [0, 1]])


@dataclass(frozen=True)
class _Shapes:
    """The window-mean geometry of the T triangles that are seen together often enough and
    are not collinear: what the tests of step 3 compare with the reference."""

    verts: np.ndarray  # (T, 3) vertices A, B, C as indices into slots
    both: np.ndarray  # (F, T) frames where all three were seen
    n_common: np.ndarray  # (T,) how many
    ang_mean: np.ndarray  # (T, 3) mean interior angle at A, B, C, degrees
    ang_sd: np.ndarray  # (T, 3) their SDs
    sides: np.ndarray  # (T, 3 spine choices, 3): the spine's two sides, then the base
    size: np.ndarray  # (T, 3 spine choices) size against the reference, clipped to the range
    fit: np.ndarray  # (T, 3 spine choices) distance from the reference, in tolerances


def _window_shapes(
    hist: np.ndarray,
    d_now: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    ref: PelvisReference,
    tol: Tolerances,
    size_range: tuple[float, float],
    need: int,
) -> _Shapes | None:
    """The triangles seen together on `need` frames and not collinear now, with their mean
    angles and side lengths over the window; None if there is none."""
    pa, pb, pc = hist[:, A], hist[:, B], hist[:, C]  # (F, T, 3)
    both = np.isfinite(pa[..., 0]) & np.isfinite(pb[..., 0]) & np.isfinite(pc[..., 0])
    n_common = both.sum(axis=0)
    ok = n_common >= need
    # Non-collinear in the current frame (area against the longest side squared).
    area2 = norm3(cross3(pb[-1] - pa[-1], pc[-1] - pa[-1]))  # np.cross's products, in order
    ok &= area2 > 0.05 * np.maximum(d_now[A, B], d_now[A, C]) ** 2
    if not ok.any():
        return None
    A, B, C, pa, pb, pc, both = A[ok], B[ok], C[ok], pa[:, ok], pb[:, ok], pc[:, ok], both[:, ok]
    n_common = n_common[ok]
    ang = _angles(pa, pb, pc)  # (F, T, 3) at A, B, C
    ang = np.where(both[..., None], ang, np.nan)
    ang_seen = ~np.isnan(ang)  # what np.nanmean / np.nanstd would keep
    ang_mean = masked_mean0(ang, ang_seen)
    ang_sd = masked_std0(ang, ang_seen)

    # Side lengths (window means): opposite A is BC, etc.
    def mean_len(p, q):
        d = np.where(both, dist3(p, q), np.nan)
        return masked_mean0(d, ~np.isnan(d))

    l_bc, l_ac, l_ab = mean_len(pb, pc), mean_len(pa, pc), mean_len(pa, pb)
    # For spine at vertex v: its two sides and the base.
    sides = np.stack(
        [
            np.stack([l_ab, l_ac, l_bc], 1),  # spine A: sides AB, AC; base BC
            np.stack([l_ab, l_bc, l_ac], 1),  # spine B: BA, BC; base AC
            np.stack([l_ac, l_bc, l_ab], 1),  # spine C: CA, CB; base AB
        ],
        axis=1,
    )  # (T, 3 choices, 3)
    sw, ww = ref.d_spine_waist, ref.d_waists
    m_sp, m_w = ref.angles[0], 0.5 * (ref.angles[1] + ref.angles[2])
    k_lo, k_hi = size_range
    size = np.clip(sides.sum(axis=-1) / (2.0 * sw + ww), k_lo, k_hi)  # (T, 3 choices)
    fit = (
        np.abs(sides[..., 0] - sw * size)
        + np.abs(sides[..., 1] - sw * size)
        + np.abs(sides[..., 2] - ww * size)
    ) / tol.side_mm + (
        np.abs(ang_mean - m_sp) / tol.spine_angle_deg
        + (np.abs(ang_mean[:, _OTHERS[:, 0]] - m_w) + np.abs(ang_mean[:, _OTHERS[:, 1]] - m_w))
        / tol.waist_angle_deg
    )
    verts = np.stack([A, B, C], axis=1)
    return _Shapes(verts, both, n_common, ang_mean, ang_sd, sides, size, fit)


def _passing(
    shapes: _Shapes,
    spine: np.ndarray,
    ref: PelvisReference,
    tol: Tolerances,
    min_common: int,
    max_triangles: int,
    fast: FastMatch | None,
) -> list[tuple[float, int]]:
    """Step 3: (cost, index into shapes) of the triangles that pass with `spine` (T,) as the
    spine vertex of each, best (lowest cost) first, at most max_triangles."""
    m_w = 0.5 * (ref.angles[1] + ref.angles[2])
    reference = np.array([ref.d_spine_waist, ref.d_waists, ref.angles[0], m_w])
    tolerances = np.array([tol.sd_angle_deg, tol.side_mm, tol.waist_angle_deg, tol.spine_angle_deg])
    short = np.zeros(0)
    if fast is not None:
        # Short history: only a tight match of the subject's own triangle (per waist: the
        # shorter spine-waist side against the shorter calibrated one, and so on).
        lo_ref, hi_ref = sorted((ref.d_spine_left, ref.d_spine_right))
        w_lo_ref, w_hi_ref = sorted((ref.angles[1], ref.angles[2]))
        short = np.array([fast.side_mm, fast.angle_deg, lo_ref, hi_ref, w_lo_ref, w_hi_ref])
    # Isosceles (thesis): a subject's own asymmetry (waists on the ASIS: up to ~6 degrees
    # between the waist angles) fails it on some frames; the tight match of that subject's
    # triangle is tested per waist instead, and replaces it at any history length; a short
    # history passes only by the tight match. Then table 4-2, the comparison with the marker
    # set (or calibration) values (qtm_live/kernels/triangles.py).
    good, cost = passing_tests(
        shapes.ang_mean,
        shapes.ang_sd,
        shapes.sides,
        shapes.size,
        shapes.n_common,
        spine,
        reference,
        tolerances,
        ref.spine_dominant,
        min_common,
        short,
    )
    best = np.flatnonzero(good)[np.argsort(cost[good])][:max_triangles]
    return list(zip(cost[best].tolist(), best.tolist()))


def _triangle(
    shapes: _Shapes, spine: np.ndarray, i: int, cost: float, slots: np.ndarray, min_common: int
) -> Triangle:
    """Triangle i of `shapes` with the spine at vertex spine[i]."""
    v = shapes.verts[i]
    s = int(spine[i])
    w1, w2 = _OTHERS[s]
    return Triangle(
        slots=(int(slots[v[s]]), int(slots[v[w1]]), int(slots[v[w2]])),
        cost=cost,
        common_rows=np.flatnonzero(shapes.both[:, i]),
        size=float(shapes.size[i, s]),
        fast=bool(shapes.n_common[i] < min_common),
    )
