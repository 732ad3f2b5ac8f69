"""A kinematic swimmer: rigid segments scaled from the marker set's T-pose, markers fixed on them.

The body is a tree of 15 segments (pelvis, thorax, head, upper arms, forearms, hands, thighs,
shanks, feet), each turning about one joint. Joint centres are placed from the T-pose marker
positions of the 1.75 m reference body and scale with stature like the marker set does. Every
marker rides on the segment its `segment` field names; forearms and feet carry none.

Forward kinematics is vectorised over frames: joint rotations (frames, joints, 3, 3) in, world
marker positions (frames, markers, 3) out, with one matrix product per segment.

Joint-angle conventions (degrees, body frame +x forward, +y left, +z up; see `shoulder` etc.)
are given by helper functions so motion generators speak anatomy, not Euler signs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from qtm_live.markerset import MarkerSet
from qtm_live.synth.subject import Subject

# Segment tree in topological order: (name, parent, joint centre in the 1.75 m T-pose, mm).
# Joint centres are placed inside the body relative to the bundled marker positions:
# hip joints medial to the trochanter markers, shoulder joints below the acromion markers.
_TREE: tuple[tuple[str, str | None, tuple[float, float, float]], ...] = (
    ("pelvis", None, (-10.0, 0.0, 960.0)),
    ("thorax", "pelvis", (-25.0, 0.0, 1090.0)),
    ("head", "thorax", (-10.0, 0.0, 1490.0)),
    ("left_upper_arm", "thorax", (0.0, 180.0, 1400.0)),
    ("right_upper_arm", "thorax", (0.0, -180.0, 1400.0)),
    ("left_forearm", "left_upper_arm", (0.0, 505.0, 1420.0)),
    ("right_forearm", "right_upper_arm", (0.0, -505.0, 1420.0)),
    ("left_hand", "left_forearm", (0.0, 760.0, 1425.0)),
    ("right_hand", "right_forearm", (0.0, -760.0, 1425.0)),
    ("left_thigh", "pelvis", (0.0, 90.0, 930.0)),
    ("right_thigh", "pelvis", (0.0, -90.0, 930.0)),
    ("left_shank", "left_thigh", (0.0, 100.0, 500.0)),
    ("right_shank", "right_thigh", (0.0, -100.0, 500.0)),
    ("left_foot", "left_shank", (0.0, 105.0, 80.0)),
    ("right_foot", "right_shank", (0.0, -105.0, 80.0)),
)
SEGMENTS: tuple[str, ...] = tuple(s[0] for s in _TREE)
SEG_INDEX: dict[str, int] = {s: i for i, s in enumerate(SEGMENTS)}
N_JOINTS = len(SEGMENTS)
REFERENCE_HEIGHT_MM = 1750.0

# Long axis of each segment in the T-pose (for marker surface normals).
_AXIS = {
    "pelvis": (0, 0, 1),
    "thorax": (0, 0, 1),
    "head": (0, 0, 1),
    "left_upper_arm": (0, 1, 0),
    "right_upper_arm": (0, 1, 0),
    "left_forearm": (0, 1, 0),
    "right_forearm": (0, 1, 0),
    "left_hand": (0, 1, 0),
    "right_hand": (0, 1, 0),
    "left_thigh": (0, 0, 1),
    "right_thigh": (0, 0, 1),
    "left_shank": (0, 0, 1),
    "right_shank": (0, 0, 1),
    "left_foot": (1, 0, 0),
    "right_foot": (1, 0, 0),
}
# Points that stand for the body's extremities (floor contact, pool bounds): heel and toe.
_FOOT_POINTS = {"heel": (-50.0, 0.0, -72.0), "toe": (150.0, 0.0, -68.0)}  # from the ankle joint


# -- anatomical joint-angle helpers (return Euler 'xyz' extrinsic angles in degrees) ----------
def shoulder(side: str, flex, abd, twist=0.0) -> np.ndarray:
    """Arm elevation: abd = angle from the trunk side in the frontal plane (0 hanging, 90 T-pose,
    180 overhead by the side); then flex swings the arm forward about the lateral axis
    (0 none, 90 forward, 180 overhead by the front, 270 behind)."""
    s = 1.0 if side == "left" else -1.0
    flex, abd, twist = np.broadcast_arrays(*(np.asarray(v, float) for v in (flex, abd, twist)))
    return np.stack([-s * (90.0 - abd), -flex, s * twist], axis=-1)


def elbow(side: str, flex) -> np.ndarray:
    """Elbow flexion (0 straight)."""
    s = 1.0 if side == "left" else -1.0
    flex = np.asarray(flex, float)
    z = np.zeros_like(flex)
    return np.stack([z, z, -s * flex], axis=-1)


def wrist(side: str, flex) -> np.ndarray:
    """Wrist flexion about the hand's transverse axis (palm down in the T-pose)."""
    s = 1.0 if side == "left" else -1.0
    flex = np.asarray(flex, float)
    z = np.zeros_like(flex)
    return np.stack([s * flex, z, z], axis=-1)


def hip(side: str, flex, abd=0.0, twist=0.0) -> np.ndarray:
    """Hip flexion (thigh forward) and abduction (thigh outward)."""
    s = 1.0 if side == "left" else -1.0
    flex, abd, twist = np.broadcast_arrays(*(np.asarray(v, float) for v in (flex, abd, twist)))
    return np.stack([s * abd, -flex, s * twist], axis=-1)


def knee(flex) -> np.ndarray:
    """Knee flexion (shank backward)."""
    flex = np.asarray(flex, float)
    z = np.zeros_like(flex)
    return np.stack([z, flex, z], axis=-1)


def ankle(plantar) -> np.ndarray:
    """Ankle plantarflexion (toe down, as in a kick)."""
    p = np.asarray(plantar, float)
    z = np.zeros_like(p)
    return np.stack([z, p, z], axis=-1)


def trunk(flex=0.0, lateral=0.0, twist=0.0) -> np.ndarray:
    """Spine or neck: flex forward (+), lateral bend (+ to the right), axial twist (+ to the left)."""
    flex, lateral, twist = np.broadcast_arrays(
        *(np.asarray(v, float) for v in (flex, lateral, twist))
    )
    return np.stack([lateral, flex, twist], axis=-1)


def euler_to_matrix(euler_deg: np.ndarray) -> np.ndarray:
    """(..., 3) extrinsic xyz Euler degrees -> (..., 3, 3) rotation matrices."""
    shape = euler_deg.shape[:-1]
    m = Rotation.from_euler("xyz", euler_deg.reshape(-1, 3), degrees=True).as_matrix()
    return m.reshape(*shape, 3, 3)


@dataclass(frozen=True)
class Body:
    """A swimmer of one stature: segment tree, joint centres, markers on segments."""

    markerset: MarkerSet
    joints: np.ndarray  # (segments, 3) T-pose joint centres, mm
    parents: np.ndarray  # (segments,) parent index, -1 for the root
    marker_segment: np.ndarray  # (markers,) segment index of each marker
    marker_offset: np.ndarray  # (markers, 3) T-pose offset from the segment's joint
    marker_normal: np.ndarray  # (markers, 3) outward surface normal in the T-pose
    foot_offset: np.ndarray  # (2 feet, 2 points, 3) heel and toe offsets from the ankle
    subject: Subject | None = None
    soft_amplitude: np.ndarray | None = None  # (markers,) soft-tissue mm per radian of the joint
    soft_direction: np.ndarray | None = None  # (markers, 3) its direction in the segment

    @property
    def height_mm(self) -> float:
        return float(self.markerset.reference_height_mm)

    @property
    def n_markers(self) -> int:
        return self.markerset.n_markers

    def segment_world(self, root_pos: np.ndarray, attitude: np.ndarray, joint_rot: np.ndarray):
        """World rotation (F, S, 3, 3) and joint-centre position (F, S, 3) of every segment.

        root_pos (F, 3) is the pelvis joint centre, attitude (F, 3, 3) world-from-body, and
        joint_rot (F, S, 3, 3) each segment's rotation relative to its parent."""
        n = root_pos.shape[0]
        rot = np.empty((n, len(SEGMENTS), 3, 3))
        org = np.empty((n, len(SEGMENTS), 3))
        for s, p in enumerate(self.parents):
            if p < 0:
                rot[:, s] = attitude @ joint_rot[:, s]
                org[:, s] = root_pos
            else:
                rot[:, s] = rot[:, p] @ joint_rot[:, s]
                org[:, s] = org[:, p] + rot[:, p] @ (self.joints[s] - self.joints[p])
        return rot, org

    def markers_world(
        self, rot: np.ndarray, org: np.ndarray, joint_rot: np.ndarray | None = None
    ) -> np.ndarray:
        """(F, M, 3) marker positions from segment poses; with `joint_rot` (F, S, 3, 3) and a
        varied subject, each marker also slides over its segment as its joint turns."""
        r = rot[:, self.marker_segment]  # (F, M, 3, 3)
        placed = org[:, self.marker_segment] + np.einsum("fmij,mj->fmi", r, self.marker_offset)
        if joint_rot is None or self.soft_amplitude is None or self.soft_direction is None:
            return placed
        # (R - I) u grows with the rotation angle (about 2 sin(angle / 2)): skin follows joints.
        rel = joint_rot[:, self.marker_segment]
        turned = np.einsum("fmij,mj->fmi", rel, self.soft_direction) - self.soft_direction
        slide = self.soft_amplitude[None, :, None] * turned
        return placed + np.einsum("fmij,fmj->fmi", r, slide)

    def normals_world(self, rot: np.ndarray) -> np.ndarray:
        """(F, M, 3) outward marker normals in the world."""
        return np.einsum("fmij,mj->fmi", rot[:, self.marker_segment], self.marker_normal)

    def feet_world(self, rot: np.ndarray, org: np.ndarray) -> np.ndarray:
        """(F, 4, 3) heel and toe points of both feet (for floor contact)."""
        out = []
        for k, seg in enumerate(("left_foot", "right_foot")):
            s = SEG_INDEX[seg]
            out.append(
                org[:, s, None, :] + np.einsum("fij,pj->fpi", rot[:, s], self.foot_offset[k])
            )
        return np.concatenate(out, axis=1)


def _segment_scaling(segment: str, subject: Subject) -> np.ndarray:
    """(3,) per-axis factors of a segment's T-pose vectors: its long axis by its length, the
    pelvis and thorax widths by the subject's breadths, the rest by girth."""
    axis = np.array(_AXIS[segment], float)
    f = np.where(axis > 0, subject.length(segment), subject.girth)
    if segment == "pelvis":
        f[1] = subject.pelvis_width
    elif segment == "thorax":
        f[1] = subject.shoulder_width
    return f


def _varied_joints(joints: np.ndarray, parents: np.ndarray, subject: Subject) -> np.ndarray:
    """Joint centres rebuilt down the tree with each parent segment's scaling."""
    out = joints.copy()
    for s, p in enumerate(parents):
        if p >= 0:
            out[s] = out[p] + _segment_scaling(SEGMENTS[p], subject) * (joints[s] - joints[p])
    return out


def _tangents(normals: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(M, 2, 3) unit vectors spanning the skin's tangent plane at each marker."""
    t1 = np.cross(normals, axes)
    flat = np.linalg.norm(t1, axis=1) < 1e-6  # normal along the segment axis
    t1[flat] = np.cross(normals[flat], [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return np.stack([t1, np.cross(normals, t1)], axis=1)


def build_body(
    markerset: MarkerSet, height_mm: float | None = None, subject: Subject | None = None
) -> Body:
    """The body of a subject of `height_mm` (default: the marker set's own stature); a varied
    `subject` (qtm_live.synth.subject) also changes segment lengths, widths and marker
    placement, and gives the markers soft-tissue motion. Its stature wins over `height_mm`."""
    if subject is not None:
        height_mm = subject.height_mm
    ms = markerset if height_mm is None else markerset.scaled(height_mm)
    k = ms.reference_height_mm / REFERENCE_HEIGHT_MM
    # The marker set may be a scaled one already; joint centres follow its stature.
    joints = np.array([j for _, _, j in _TREE], float) * k
    parents = np.array([-1 if p is None else SEG_INDEX[p] for _, p, _ in _TREE])
    tpose = ms.tpose_array
    seg_idx = []
    for m in ms.markers:
        if m.segment not in SEG_INDEX:
            raise ValueError(f"marker {m.name}: segment {m.segment!r} is not a body segment")
        seg_idx.append(SEG_INDEX[m.segment])
    seg_idx_a = np.array(seg_idx)
    offset = tpose - joints[seg_idx_a]
    normals = np.empty_like(offset)
    for i, s in enumerate(seg_idx_a):
        axis = np.array(_AXIS[SEGMENTS[s]], float)
        v = offset[i] - np.dot(offset[i], axis) * axis
        if np.linalg.norm(v) < 1e-6:
            v = np.array([0.0, 0.0, 1.0])
        normals[i] = v / np.linalg.norm(v)
    if "left_hand" in SEG_INDEX:
        # Hand markers sit on the back of the hand (palm down in the T-pose): normal up.
        for i, s in enumerate(seg_idx_a):
            if SEGMENTS[s] in ("left_hand", "right_hand"):
                normals[i] = (0.0, 0.0, 1.0)
    foot = np.array([[_FOOT_POINTS["heel"], _FOOT_POINTS["toe"]]] * 2, float) * k
    if subject is None or not subject.varied:
        return Body(ms, joints, parents, seg_idx_a, offset, normals, foot, subject)
    joints = _varied_joints(joints, parents, subject)
    scaled = np.array([_segment_scaling(SEGMENTS[s], subject) for s in seg_idx_a])
    offset = offset * scaled
    if subject.placement_mm is not None:
        axes = np.array([_AXIS[SEGMENTS[s]] for s in seg_idx_a], float)
        offset += np.einsum("mk,mkj->mj", subject.placement_mm, _tangents(normals, axes))
    if subject.standoff_mm is not None:
        offset += subject.standoff_mm[:, None] * normals
    if subject.along_mm is not None:
        axes = np.array([_AXIS[SEGMENTS[s]] for s in seg_idx_a], float)
        # Away from the segment's joint: the side of the axis the marker already sits on.
        away = np.where(np.einsum("mj,mj->m", offset, axes) < 0, -1.0, 1.0)[:, None] * axes
        length = np.array([subject.length(SEGMENTS[s]) for s in seg_idx_a])
        offset += (subject.along_mm * k * length)[:, None] * away
    foot = foot * subject.length("left_foot")
    return Body(
        ms,
        joints,
        parents,
        seg_idx_a,
        offset,
        normals,
        foot,
        subject,
        subject.soft_tissue_mm,
        subject.soft_direction,
    )
