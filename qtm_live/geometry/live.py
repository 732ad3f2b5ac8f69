"""The chain of section 4.3.3 on one frame: the causal core of the `label_geometry` stage.

Offline the chain compares whole-take means; live only the current frame is known, so each step
compares the frame's own distances with the reference's per-frame spread (a calibration trial's,
or the synthetic swimmer's), and the stage smooths decisions over time by votes per identity.
Targets and references follow the offline steps (thesis tables 4-3 to 4-11), with the pelvis
plane's side to tell a point from its mirror image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.frame import Frame
from qtm_live.geometry.reference import Reference
from qtm_live.geometry.tolerances import ToleranceParams
from qtm_live.kernels.geometry import chain_labels
from qtm_live.pelvis.estimate import PelvisEstimate, pelvis_of

# (targets, {target: [(reference, rigid)]}) in chain order; pairs are solved jointly.
LIVE_CHAIN: list[tuple[tuple[str, ...], dict[str, list[tuple[str, bool]]]]] = [
    (
        ("LSHO", "RSHO"),
        {
            "LSHO": [("SPINE", False), ("LWAIST", False), ("RWAIST", False)],
            "RSHO": [("SPINE", False), ("RWAIST", False), ("LWAIST", False)],
        },
    ),
    (("CHST",), {"CHST": [("LSHO", False), ("RSHO", False), ("SPINE", False)]}),
    (
        ("STOM",),
        {"STOM": [("SPINE", False), ("CHST", False), ("LWAIST", False), ("RWAIST", False)]},
    ),
    (
        ("LHIP", "RHIP"),
        {
            "LHIP": [("SPINE", False), ("LWAIST", False), ("RWAIST", False)],
            "RHIP": [("SPINE", False), ("RWAIST", False), ("LWAIST", False)],
        },
    ),
    (
        ("LKNEE", "RKNEE"),
        {
            "LKNEE": [("LHIP", True), ("LWAIST", False)],
            "RKNEE": [("RHIP", True), ("RWAIST", False)],
        },
    ),
    (
        ("LCALF", "RCALF"),
        {"LCALF": [("LKNEE", True), ("LHIP", False)], "RCALF": [("RKNEE", True), ("RHIP", False)]},
    ),
    (
        ("LANKLE", "RANKLE"),
        {
            "LANKLE": [("LCALF", True), ("LKNEE", True)],
            "RANKLE": [("RCALF", True), ("RKNEE", True)],
        },
    ),
    (
        ("LHEAD", "RHEAD"),
        {"LHEAD": [("LSHO", False), ("RSHO", False)], "RHEAD": [("RSHO", False), ("LSHO", False)]},
    ),
    (
        ("LELBOW", "RELBOW"),
        {"LELBOW": [("LSHO", True), ("RSHO", False)], "RELBOW": [("RSHO", True), ("LSHO", False)]},
    ),
    (
        ("LHAND", "RHAND"),
        {
            "LHAND": [("LELBOW", True), ("LSHO", False)],
            "RHAND": [("RELBOW", True), ("RSHO", False)],
        },
    ),
]
PELVIS = ("SPINE", "LWAIST", "RWAIST")


@dataclass
class LiveCheck:
    ref: int
    expected: float
    tol: float


@dataclass
class LiveTarget:
    marker: int
    checks: list[LiveCheck]
    plane_expected: float  # signed distance from the pelvis plane in the reference
    plane_tol: float


def chain_roles() -> set[str]:
    """Every marker name the geometry chain reasons about (the swimmer roles of thesis ch. 4)."""
    names = set(PELVIS)
    for targets, refs in LIVE_CHAIN:
        names.update(targets)
        for t in targets:
            names.update(r for r, _ in refs[t])
    return names


def pelvis_inputs(frame: Frame) -> tuple[list[int], np.ndarray | None]:
    """The pelvis stage's estimate on `frame` as the chain takes it: the pelvis points'
    indices (-1 absent; all -1 if one is out of range) and the carried positions (3, 3)."""
    pel = pelvis_of(frame) or PelvisEstimate()
    pts = list(pel.points)
    if any(i >= frame.n for i in pts):
        pts = [-1, -1, -1]
    carried = pel.positions
    carried = None if carried is None else np.asarray(carried, dtype=np.float64).reshape(3, 3)
    return pts, carried


def missing_roles(markerset) -> list[str]:
    """The chain's roles a marker set lacks (the geometry labeller needs them all)."""
    return sorted(chain_roles() - set(markerset.labels))


class FrameChain:
    """Per-frame chain built once from the reference (all tolerances fixed at construction)."""

    def __init__(self, ref: Reference, params: ToleranceParams | None = None):
        p = params or ToleranceParams()
        ms = ref.markerset
        ix = ms.index
        self.n_markers = ms.n_markers
        self.pelvis = [ix[n] for n in PELVIS]
        self.steps: list[list[LiveTarget]] = []
        varied = ref.has_variation
        for targets, refs in LIVE_CHAIN:
            step = []
            for t in targets:
                checks = []
                for r, rigid in refs[t]:
                    mean, std = ref.distance(ix[t], ix[r])
                    # Per-frame values: the reference's per-frame spread is the right scale.
                    fixed = 40.0 if rigid else 0.25 * mean + 40.0
                    tol = (p.k_std * std + p.distance_base_mm) if varied else fixed
                    if ref.thesis_floor:
                        tol = max(tol, fixed)
                    checks.append(LiveCheck(ix[r], mean, max(tol, p.distance_floor_mm)))
                mean, std, _ = ref.plane(ix[t])
                fixed = p.k_std * std + p.distance_base_mm + abs(mean) * 0.5
                tol = p.k_std * std + p.distance_base_mm + (0.0 if varied else abs(mean) * 0.5)
                step.append(LiveTarget(ix[t], checks, mean, fixed if ref.thesis_floor else tol))
            self.steps.append(step)
        self._flat = self._flatten()

    def label(
        self,
        positions: np.ndarray,
        usable: np.ndarray,
        pelvis_points: list[int],
        pelvis_positions: np.ndarray | None = None,
    ) -> np.ndarray:
        """Labels (n,) int16 for one frame given the pelvis point indices (-1 absent) and,
        for the absent ones, the pelvis stage's carried positions (3, 3); without the whole
        pelvis nothing else can be placed."""
        n = positions.shape[0]
        out = np.full(n, -1, dtype=np.int16)
        known = np.full((self.n_markers, 3), np.nan)
        free = usable.copy()
        for j, (m, p) in enumerate(zip(self.pelvis, pelvis_points)):
            if p >= 0:
                out[p] = m
                known[m] = positions[p]
                free[p] = False
            elif pelvis_positions is not None:
                known[m] = pelvis_positions[j]
        if np.isnan(known[self.pelvis, 0]).any():
            return out
        sp, lw, rw = known[self.pelvis[0]], known[self.pelvis[1]], known[self.pelvis[2]]
        normal = np.cross(lw - sp, rw - sp)
        normal = normal / (np.linalg.norm(normal) or 1.0)
        plane = (positions - sp) @ normal
        # the chain's steps in one compiled loop (qtm_live/kernels/geometry.py)
        chain_labels(np.asarray(positions, dtype=np.float64), plane, known, free, out, *self._flat)
        return out

    def label_frame(self, frame: Frame) -> np.ndarray:
        """Labels (n,) int16 of `frame`'s usable points from the pelvis stage's estimate."""
        pts, carried = pelvis_inputs(frame)
        return self.label(frame.positions.astype(np.float64), frame.flags == 0, pts, carried)

    def _flatten(self) -> tuple[np.ndarray, ...]:
        """The steps as arrays for the kernel: step -> targets -> checks, by start offsets."""
        step_start, t_check_start = [0], [0]
        t_marker, t_pe, t_pt, c_ref, c_exp, c_tol = [], [], [], [], [], []
        for step in self.steps:
            for t in step:
                t_marker.append(t.marker)
                t_pe.append(t.plane_expected)
                t_pt.append(t.plane_tol)
                for chk in t.checks:
                    c_ref.append(chk.ref)
                    c_exp.append(chk.expected)
                    c_tol.append(chk.tol)
                t_check_start.append(len(c_ref))
            step_start.append(len(t_marker))
        i64, f64 = np.int64, np.float64
        return (
            np.asarray(step_start, i64),
            np.asarray(t_marker, i64),
            np.asarray(t_pe, f64),
            np.asarray(t_pt, f64),
            np.asarray(t_check_start, i64),
            np.asarray(c_ref, i64),
            np.asarray(c_exp, f64),
            np.asarray(c_tol, f64),
        )
