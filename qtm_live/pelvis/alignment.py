"""Alignment transforms from a labelled pelvis: 4x4 float64 matrices mapping world mm to the
aligned frame (p_aligned = T @ [p, 1]).

- `heading`: a rotation about the world vertical so the swimmer faces +x (thesis 5.3.5.3), with
  the origin moved to the pelvis centre in x and y (height kept). The facing direction is the
  waist line turned a quarter turn (left x vertical), i.e. where the swimmer would face if
  turned upright about the waist line: an upright swimmer faces where the belly does, a prone
  or supine one where the head goes or comes from, a head-down one is turned about the waist
  line too (so one hanging head down with the belly towards +x has heading 180 degrees: a roll
  would give 0, and the waist line is what stays well defined). Only a swimmer lying on one
  side (waist line vertical) has no heading from the waist line; then the body's forward
  axis, flattened, is used.
- `body`: the full body frame of the pelvis: origin at the pelvis centre, +y from the right to
  the left waist, +z the body's up (the triangle's normal turned by the subject's pelvis tilt,
  so an upright subject gets the world's up), +x forward. Any attitude maps to the same
  upright pose.
"""

from __future__ import annotations

import numpy as np

from qtm_live.pelvis.reference import PelvisReference
from qtm_live.pelvis.side import body_axes
from qtm_live.triangle_frame import world_to_frame

# Below this horizontal share of the waist line the heading falls back to the forward axis.
_MIN_HORIZONTAL = np.sin(np.radians(15.0))


def pelvis_centre(s: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    return (np.asarray(s, float) + np.asarray(left, float) + np.asarray(right, float)) / 3.0


def body_transform(
    s: np.ndarray, left: np.ndarray, right: np.ndarray, ref: PelvisReference
) -> np.ndarray:
    """World -> body frame of the pelvis."""
    s, left, right = (np.asarray(p, np.float64) for p in (s, left, right))
    return world_to_frame(body_axes(s, left, right, ref), pelvis_centre(s, left, right))


def heading_angle(
    s: np.ndarray, left: np.ndarray, right: np.ndarray, ref: PelvisReference
) -> float:
    """Azimuth (rad, about world +z from +x) the swimmer faces."""
    s, left, right = (np.asarray(p, np.float64) for p in (s, left, right))
    axes = body_axes(s, left, right, ref)
    y = axes[:, 1]
    if np.hypot(y[0], y[1]) >= _MIN_HORIZONTAL:
        face = np.array([y[1], -y[0]])  # y cross z, flattened
    else:
        face = axes[:2, 0]
    return float(np.arctan2(face[1], face[0]))


def heading_transform(
    s: np.ndarray, left: np.ndarray, right: np.ndarray, ref: PelvisReference
) -> np.ndarray:
    """World -> heading frame: rotate about +z by minus the heading, pelvis centre at x=y=0."""
    a = -heading_angle(s, left, right, ref)
    c, si = np.cos(a), np.sin(a)
    axes = np.array([[c, si, 0.0], [-si, c, 0.0], [0.0, 0.0, 1.0]])  # columns: x, y, z
    centre = pelvis_centre(s, left, right)
    return world_to_frame(axes, (centre[0], centre[1], 0.0))


def transform_for(
    mode: str, s: np.ndarray, left: np.ndarray, right: np.ndarray, ref: PelvisReference
) -> np.ndarray:
    if mode == "body":
        return body_transform(s, left, right, ref)
    if mode == "heading":
        return heading_transform(s, left, right, ref)
    raise ValueError(f"unknown alignment mode {mode!r} (heading or body)")


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (degrees) of the rotation between the rotation parts of two transforms."""
    rel = a[:3, :3] @ b[:3, :3].T
    return float(np.degrees(np.arccos(np.clip((np.trace(rel) - 1.0) / 2.0, -1.0, 1.0))))
