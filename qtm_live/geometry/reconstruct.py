"""Dropped-marker reconstruction (thesis 4.3.3.2.7): a marker never seen in the take (an ankle
lost when the swimmer dived) lies on the circle where the sphere around the calf (radius
calf-ankle) meets the sphere around the knee (radius knee-ankle).

The thesis picked the point on the circle by hand in the first frame and carried it frame to
frame by the calf's motion, correcting by hand. Here the point is chosen automatically: the
circle (its offset along the knee-calf axis and its radius) comes from the reference's
knee-calf-ankle triangle, and the position around the axis (phase) is the reference's angle
from the plane of hip, knee and calf (the leg's hinge plane, which turns with thigh and shank).
The circle is kept at the reference's size rather than re-intersected every frame: the ankle lies
nearly on the knee-calf line, where the intersection multiplies knee-calf distance noise by
about 3.5 (17 mm median error against 4 mm on the synthetic swimmer). Where the hip is not seen,
the plane is carried with the pelvis's rigid motion, interpolated in the pelvis frame across the
gap, and projected onto the current axis.
Samples are marked RECONSTRUCTED, never measured."""

from __future__ import annotations

from itertools import pairwise

import numpy as np

from qtm_live.geometry.reference import Reference
from qtm_live.geometry.state import Labelling
from qtm_live.triangle_frame import triangle_axes

STEP = "reconstruct"
# marker -> (sphere centre 1 = knee, sphere centre 2 = calf, plane reference = hip)
BRIDGE_S = 0.25  # gaps in knee/calf this short are bridged by interpolation
RECIPES = {"LANKLE": ("LKNEE", "LCALF", "LHIP"), "RANKLE": ("RKNEE", "RCALF", "RHIP")}


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def _plane_axes(
    k: np.ndarray, c: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = _unit(c - k)
    u = h - k
    y = _unit(u - np.sum(u * x, axis=-1, keepdims=True) * x)
    return x, y, np.cross(x, y)


def reference_local(ref: Reference, target: str) -> tuple[float, float, float]:
    """The target in the knee frame (x along knee->calf, y towards the hip in the hinge plane):
    offset along x, radius around x and phase (rad) from y, averaged over the reference."""
    ix = ref.markerset.index
    kn, ca, hi = RECIPES[target]
    p = ref.positions
    k, c, h, a = p[:, ix[kn]], p[:, ix[ca]], p[:, ix[hi]], p[:, ix[target]]
    if np.all(np.isnan(a[:, 0])) or np.all(np.isnan(h[:, 0])):
        t = ref.markerset.tpose_array * ref.scale
        k, c, h, a = t[None, ix[kn]], t[None, ix[ca]], t[None, ix[hi]], t[None, ix[target]]
    x, y, z = _plane_axes(k, c, h)
    v = a - k
    along, vy, vz = np.sum(v * x, axis=-1), np.sum(v * y, axis=-1), np.sum(v * z, axis=-1)
    ok = ~(np.isnan(along) | np.isnan(vy) | np.isnan(vz))
    along, vy, vz = along[ok], vy[ok], vz[ok]
    scale = ref.scale if ref.positions.shape[0] > 1 else 1.0
    return (
        float(np.mean(along)) * scale,
        float(np.mean(np.hypot(vy, vz))) * scale,
        float(np.arctan2(np.mean(vz), np.mean(vy))),
    )


def circle_points(
    k: np.ndarray, c: np.ndarray, along: float, radius: float, y: np.ndarray, phase: float
) -> np.ndarray:
    """Points (frames, 3) on the circle `along` mm down the knee->calf axis, of `radius`, at
    `phase` from direction y (projected perpendicular to the axis)."""
    x = _unit(c - k)
    y = _unit(y - np.sum(y * x, axis=-1, keepdims=True) * x)
    z = np.cross(x, y)
    return k + along * x + radius * (np.cos(phase) * y + np.sin(phase) * z)


def carry_plane(y_world: np.ndarray, lab: Labelling, need: np.ndarray) -> np.ndarray:
    """Fill frames without the hip-plane direction: interpolate it in the pelvis's own frame
    between the frames around the gap (offline we may look ahead), since the leg turns with the
    pelvis; where the pelvis is absent too, carry the last direction in the world."""
    rot = triangle_axes(*(lab.trajectory(n) for n in ("SPINE", "LWAIST", "RWAIST")))  # NaN: absent
    have = ~np.isnan(y_world[:, 0])
    pel = ~np.isnan(rot[:, 0, 0])
    y_local = np.einsum("fji,fj->fi", rot, y_world)  # R^T y
    src = np.flatnonzero(have & pel)
    y = y_world.copy()
    fill = need & ~have & pel
    if src.size and fill.any():
        f = np.flatnonzero(fill)
        loc = np.stack([np.interp(f, src, y_local[src, j]) for j in range(3)], axis=1)
        y[f] = np.einsum("fij,fj->fi", rot[f], loc)
    last = None
    for f in range(len(y)):  # frames with neither hip nor pelvis
        if not np.isnan(y[f, 0]):
            last = y[f]
        elif need[f] and last is not None:
            y[f] = last
    return y


def bridge_gaps(pts: np.ndarray, max_gap: int) -> np.ndarray:
    """Linear interpolation across gaps of at most `max_gap` frames (knee or calf hidden for a
    moment); longer gaps stay empty rather than guessed."""
    ok = ~np.isnan(pts[:, 0])
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return pts
    out = pts.copy()
    for a, b in pairwise(idx):
        if 1 < b - a <= max_gap + 1:
            w = (np.arange(a + 1, b) - a)[:, None] / (b - a)
            out[a + 1 : b] = pts[a] * (1 - w) + pts[b] * w
    return out


def run(lab: Labelling, ref: Reference) -> list[str]:
    """Reconstruct every recipe marker that has no sample in the whole take; returns them."""
    done = []
    for target, (kn, ca, hi) in RECIPES.items():
        m = lab.index(target)
        if np.any(lab.owner[:, m] >= 0):
            continue
        k, c, h = (lab.trajectory(n).astype(np.float64) for n in (kn, ca, hi))
        ok = ~np.isnan(k[:, 0]) & ~np.isnan(c[:, 0])
        if not ok.any():
            lab.log.add(
                "missing",
                STEP,
                target,
                0,
                lab.take.n_frames - 1,
                (),
                f"never seen, and {kn}/{ca} never seen together: not reconstructed",
            )
            continue
        along, radius, phase = reference_local(ref, target)
        _, y_hip, _ = _plane_axes(k, c, h)
        y = carry_plane(y_hip, lab, ok)
        use = ok & ~np.isnan(y[:, 0])
        pts = np.full((lab.take.n_frames, 3), np.nan)
        pts[use] = circle_points(k[use], c[use], along, radius, y[use], phase)
        pts = bridge_gaps(pts, max(1, round(BRIDGE_S * lab.take.rate)))
        lab.reconstructed[:, m] = pts.astype(np.float32)
        f = np.flatnonzero(~np.isnan(pts[:, 0]))
        if f.size:
            lab.log.add(
                "reconstructed",
                STEP,
                target,
                f[0],
                f[-1],
                (),
                f"never seen; {f.size} frames on the {kn}/{ca} sphere circle ({along:.0f} mm down the axis, radius {radius:.0f} mm, "
                f"phase {np.degrees(phase):.0f} deg from the {hi} plane)",
            )
            done.append(target)
    return done
