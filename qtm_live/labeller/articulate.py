"""A static pose made to move, for fine-tuning: copies of the subject whose limbs swing.

A static trial shows where the subject's markers sit, not how they move, and fine-tuning on
copies of one pose teaches the network to expect that pose (on the real gait take in
../shared: 95-97 % against 99.4 % with a walking trial). Instead each copy swings the limbs of
the subject's mean body-frame pose about the marker nearest their joint (shoulder marker for
the upper arm, elbow for the hand, hip for the thigh, knee for the shank), left and right in
antiphase at a gait-like rate with moderate amplitudes, while the body travels forward; the
noise model (`dataset.c3d_takes`) then corrupts and reorients them like any trial. Every
within-segment distance stays the subject's.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from qtm_live.c3dio import Recording
from qtm_live.calibration import SubjectCalibration

# (pivot, moved markers, body-frame axis, amplitude, mean angle (deg), phase (rad)) of the left
# side, "L" prefixes swapped for the right, half a cycle later. Distal swings come first so the
# proximal ones carry them. Flexion is about the body's lateral axis (+y): a positive angle
# takes a hanging shank backwards, a negative one a hanging forearm forwards.
_Y, _X = (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)
SWINGS = (
    ("LKNEE", ("LCALF", "LANKLE"), _Y, 35.0, 35.0, 1.2),
    ("LHIP", ("LKNEE", "LCALF", "LANKLE"), _Y, 30.0, 0.0, np.pi),
    ("LELBOW", ("LHAND",), _Y, 25.0, -25.0, 2.0 + np.pi),
    ("LSHO", ("LELBOW", "LHAND"), _X, 5.0, 5.0, 0.5),  # a little abduction
    ("LSHO", ("LELBOW", "LHAND"), _Y, 35.0, 0.0, 0.0),
)
CYCLES_PER_S = (0.7, 1.2)  # drawn per copy
SPEED_MM_S = (200.0, 1200.0)


def _mirror(name: str) -> str:
    return "R" + name[1:] if name.startswith("L") else name


def articulated_trials(
    sc: SubjectCalibration, n: int = 8, seconds: float = 2.0, rate: float = 100.0, seed: int = 0
) -> list[Recording]:
    """`n` recordings of the subject's mean pose with its limbs swinging (body frame, marker-set
    order); empty when the marker set has none of the swing markers."""
    index = sc.index
    swings = []
    for pivot, moved, axis, amp, mean, phase in SWINGS:
        for side, extra in (("L", 0.0), ("R", np.pi)):
            names = [pivot, *moved] if side == "L" else [_mirror(x) for x in (pivot, *moved)]
            if all(x in index for x in names):
                sign = 1.0 if side == "L" or axis == _Y else -1.0  # abduction mirrored
                swings.append(
                    (
                        index[names[0]],
                        [index[x] for x in names[1:]],
                        np.array(axis) * sign,
                        amp,
                        mean,
                        phase + extra,
                    )
                )
    if not swings:
        return []
    rng = np.random.default_rng(seed)
    frames = max(2, round(seconds * rate))
    t = np.arange(frames) / rate
    pose = sc.body_positions
    out = []
    for k in range(n):
        cycle = 2 * np.pi * rng.uniform(*CYCLES_PER_S) * t + rng.uniform(0, 2 * np.pi)
        pos = np.repeat(pose[None], frames, axis=0)
        for pivot, moved, axis, amp, mean, phase in swings:
            angle = np.radians(mean + amp * np.sin(cycle + phase))
            rot = Rotation.from_rotvec(angle[:, None] * axis).as_matrix()
            rel = pos[:, moved] - pos[:, pivot, None]
            pos[:, moved] = np.einsum("fij,fmj->fmi", rot, rel) + pos[:, pivot, None]
        pos += (t * rng.uniform(*SPEED_MM_S))[:, None, None] * np.array(_X)
        res = np.where(np.isnan(pos[..., 0]), -1.0, 0.5).astype(np.float32)
        out.append(
            Recording(
                list(sc.names),
                rate,
                pos.astype(np.float32),
                res,
                1,
                f"{sc.source} (articulated copy {k})",
            )
        )
    return out
