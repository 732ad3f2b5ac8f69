"""PCA majority-axis orientation checks of a candidate pelvis (thesis algorithm 5).

The majority axis is the first principal component of the body's points on one frame: the
frame among the triangle's common frames with the fewest points, as the thesis chooses, since
noise points tilt the axis. Live, points farther than `pca_radius_mm` from the candidate's
centre are left out as well (they cannot belong to this body).

Criteria (all must hold): the spine projects near the centroid along the axis; the two waists
are about equally far from the axis; the waist line and the spine-to-waist-midpoint line are
both near perpendicular to the axis.
"""

from __future__ import annotations

import numpy as np

from qtm_live.pelvis.candidates import Triangle
from qtm_live.pelvis.tolerances import Tolerances
from qtm_live.pelvis.window import PointWindow


def _perp_dev_deg(v: np.ndarray, axis: np.ndarray) -> float:
    """Deviation from 90 degrees of the angle between vector v and the axis (unsigned)."""
    c = abs(float(v @ axis)) / (float(np.linalg.norm(v)) + 1e-9)
    return 90.0 - float(np.degrees(np.arccos(np.clip(c, 0.0, 1.0))))


def majority_axis_ok(
    window: PointWindow, tri: Triangle, tol: Tolerances, max_points: int = 25
) -> tuple[bool, str]:
    """Whether the triangle passes the four majority-axis criteria, and the first that failed.

    The axis means something only on a frame with few noise points: when even the emptiest
    common frame has more than `max_points` points near the candidate (noise not cleaned
    upstream), the criteria are not applied and the reason says so."""
    f = window.filled
    rows = (window.t - (f - 1 - tri.common_rows)) % window.length
    row = int(rows[np.argmin(window.counts[rows])])
    pts = window.pos[row]
    s, w1, w2 = (pts[k].astype(np.float64) for k in tri.slots)
    centre = (s + w1 + w2) / 3.0
    body = pts[np.isfinite(pts[:, 0])].astype(np.float64)
    body = body[np.linalg.norm(body - centre, axis=1) < tol.pca_radius_mm]
    if len(body) < 6:
        return True, "too few points for the majority axis: not applied"
    if len(body) > max_points:
        return (
            True,
            f"{len(body)} points near the candidate, too noisy for the majority axis: not applied",
        )
    centroid = body.mean(axis=0)
    # First principal component: the eigenvector of the largest covariance eigenvalue.
    _, vecs = np.linalg.eigh(np.cov((body - centroid).T))
    axis = vecs[:, -1]
    if abs(float((s - centroid) @ axis)) >= tol.maj_spine_mm:
        return False, "spine far from the centroid along the majority axis"

    def dist_to_axis(p):
        v = p - centroid
        return float(np.linalg.norm(v - (v @ axis) * axis))

    if abs(dist_to_axis(w1) - dist_to_axis(w2)) >= tol.maj_symmetry_mm:
        return False, "waists not symmetric about the majority axis"
    if _perp_dev_deg(w1 - w2, axis) >= tol.maj_ww_deg:
        return False, "waist line not perpendicular to the majority axis"
    if _perp_dev_deg(0.5 * (w1 + w2) - s, axis) >= tol.maj_sww_deg:
        return False, "spine-to-waist line not perpendicular to the majority axis"
    return True, "ok"
