"""The subject's pelvis geometry and body template, from the marker set or a calibration trial.

Everything the detector compares against lives here: the three side lengths and angles of the
SPINE / LWAIST / RWAIST triangle (thesis table 4-2), the tilt of that triangle inside the body
frame (so the body frame built from the triangle has +z up, not along the triangle's normal),
and the body-frame positions of the other markers (the template the side test fits).

Body frame: origin at the pelvis centre (mean of the three pelvis markers), +x forward, +y left,
+z up: the marker set's T-pose convention.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.c3dio import Recording
from qtm_live.calibration import Calibration, as_calibration
from qtm_live.errors import ConfigError
from qtm_live.markerset import MarkerSet, triangle_angles_deg
from qtm_live.triangle_frame import triangle_axes

PELVIS = ("SPINE", "LWAIST", "RWAIST")
# Markers whose body-frame position stays close to the template in most swimming poses: the
# hips ride just below the waists and the trunk rarely bends far; limbs are left out.
TEMPLATE_MARKERS = ("LHIP", "RHIP", "STOM", "CHST", "LSHO", "RSHO", "LHEAD", "RHEAD")
_TORSO = ("LSHO", "RSHO", "CHST", "LHEAD", "RHEAD", "STOM")


@dataclass(frozen=True)
class PelvisReference:
    """Reference pelvis of one subject (mm, degrees) and the scale against the marker set."""

    d_spine_left: float
    d_spine_right: float
    d_waists: float
    angles: tuple[float, float, float]  # at spine, left waist, right waist
    tilt: np.ndarray  # (3, 3) triangle axes expressed in the body frame
    template: np.ndarray  # (k, 3) body-frame positions of TEMPLATE_MARKERS
    template_names: tuple[str, ...]
    scale: float  # subject size / marker-set size (1 for the marker set itself)
    # The confusable triangle STOM / LWAIST / RWAIST (STOM mirrors SPINE across the waist line):
    # its axes in the body frame and its centre in body coordinates, None without STOM.
    decoy_tilt: np.ndarray | None = None
    decoy_offset: np.ndarray | None = None
    distance_sd: float = 0.0  # measured SDs over the calibration trial (0 if not measured)
    angle_sd: float = 0.0
    source: str = "markerset"

    @property
    def d_spine_waist(self) -> float:
        return 0.5 * (self.d_spine_left + self.d_spine_right)

    @property
    def spine_dominant(self) -> bool:
        """Thesis rule: the spine angle exceeds the two waist angles together. True for the
        swimmer set (103 > 77 degrees); false for sets with waists at the ASIS (about 60 > 120)."""
        return self.angles[0] > self.angles[1] + self.angles[2]


def _body_axes_from_labelled(pos: np.ndarray, ms: MarkerSet) -> np.ndarray:
    """(F, 3, 3) body axes (columns) of labelled frames: y along the waist line, z towards the
    trunk markers (the head direction), x = y cross z."""
    i = ms.index
    s, lw, rw = pos[:, i["SPINE"]], pos[:, i["LWAIST"]], pos[:, i["RWAIST"]]
    centre = (s + lw + rw) / 3.0
    torso = np.nanmean(np.stack([pos[:, i[n]] for n in _TORSO], axis=1), axis=1)
    y = lw - rw
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    up = torso - centre
    z = up - np.sum(up * y, axis=-1, keepdims=True) * y
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def _tpose_correction(ms: MarkerSet) -> np.ndarray:
    """Rotation making the trunk-based axes of the T-pose equal the T-pose axes, so that a
    calibration trial's body frame follows the marker set's convention (+z up when upright)."""
    return _body_axes_from_labelled(ms.tpose_array[None], ms)[0].T


def _from_positions(pos: np.ndarray, ms: MarkerSet, source: str) -> PelvisReference:
    """Reference from labelled positions (F, n_markers, 3), F >= 1 (T-pose is one frame)."""
    i = ms.index
    s, lw, rw = pos[:, i["SPINE"]], pos[:, i["LWAIST"]], pos[:, i["RWAIST"]]
    ok = np.isfinite(s[:, 0]) & np.isfinite(lw[:, 0]) & np.isfinite(rw[:, 0])
    if not ok.any():
        raise ConfigError(f"{source}: no frame has SPINE, LWAIST and RWAIST together")
    pos, s, lw, rw = pos[ok], s[ok], lw[ok], rw[ok]
    d_sl = np.linalg.norm(s - lw, axis=-1)
    d_sr = np.linalg.norm(s - rw, axis=-1)
    d_ww = np.linalg.norm(lw - rw, axis=-1)
    ang = triangle_angles_deg(s, lw, rw)
    if source == "markerset":
        body = np.broadcast_to(np.eye(3), (len(pos), 3, 3))  # the T-pose is the body frame
    else:
        body = _body_axes_from_labelled(pos, ms) @ _tpose_correction(ms)
    centre = (s + lw + rw) / 3.0
    tri = triangle_axes(s, lw, rw)
    # Triangle axes in body coordinates, averaged over frames and re-orthonormalised.
    tilt_f = np.einsum("fji,fjk->fik", body, tri)
    u, _, vt = np.linalg.svd(tilt_f.mean(axis=0))
    tilt = u @ vt
    local = np.einsum("fji,fnj->fni", body, pos - centre[:, None, :])
    names = tuple(n for n in TEMPLATE_MARKERS if n in i)
    template = np.nanmean(local[:, [i[n] for n in names]], axis=0)
    keep = np.isfinite(template[:, 0])
    decoy_tilt = decoy_offset = None
    if "STOM" in i:
        st = pos[:, i["STOM"]]
        okd = np.isfinite(st[:, 0])
        if okd.any():
            dtri = triangle_axes(st[okd], lw[okd], rw[okd])
            u, _, vt = np.linalg.svd(np.einsum("fji,fjk->fik", body[okd], dtri).mean(axis=0))
            decoy_tilt = u @ vt
            dc = (st[okd] + lw[okd] + rw[okd]) / 3.0 - centre[okd]
            decoy_offset = np.einsum("fji,fj->fi", body[okd], dc).mean(axis=0)
    ms_ref = reference_from_markerset(ms) if source != "markerset" else None
    d_mean = float((d_sl.mean() + d_sr.mean() + d_ww.mean()) / 3.0)
    scale = (
        1.0
        if ms_ref is None
        else d_mean / ((ms_ref.d_spine_left + ms_ref.d_spine_right + ms_ref.d_waists) / 3.0)
    )
    return PelvisReference(
        d_spine_left=float(d_sl.mean()),
        d_spine_right=float(d_sr.mean()),
        d_waists=float(d_ww.mean()),
        angles=tuple(float(a) for a in ang.mean(axis=0)),  # type: ignore[arg-type]
        tilt=tilt,
        template=template[keep],
        template_names=tuple(n for n, k in zip(names, keep) if k),
        scale=float(scale),
        decoy_tilt=decoy_tilt,
        decoy_offset=decoy_offset,
        distance_sd=float(max(d_sl.std(), d_sr.std(), d_ww.std())) if len(d_sl) > 1 else 0.0,
        angle_sd=float(ang.std(axis=0).max()) if len(d_sl) > 1 else 0.0,
        source=source,
    )


def reference_from_markerset(ms: MarkerSet) -> PelvisReference:
    """The marker set's own pelvis (its T-pose), scale 1."""
    for name in PELVIS + _TORSO:
        if name not in ms.index:
            raise ConfigError(f"marker set {ms.name}: pelvis detection needs marker {name}")
    return _from_positions(ms.tpose_array[None], ms, "markerset")


def reference_from_calibration(cal: Calibration | Recording, ms: MarkerSet) -> PelvisReference:
    """The subject's pelvis from its calibration (a labelled trial Recording is calibrated
    first): the side lengths and angles measured (each side from the frames where that pair is
    seen), the tilt, template and decoy from the mean body-frame positions. Markers the trial
    lacked and the calibration placed from the marker set's T-pose are left out of the template
    and the decoy (their place on this subject is a guess)."""
    calibration = as_calibration(cal, ms)
    assert calibration is not None
    sc = calibration.subject
    sc.check_markerset(ms)
    i = ms.index
    s, lw, rw = i["SPINE"], i["LWAIST"], i["RWAIST"]
    dm, dsd = sc.distance_mean, sc.distance_sd
    pos = sc.body_positions.copy()
    pos[sc.guessed & ~np.isin(np.arange(ms.n_markers), [s, lw, rw])] = np.nan
    angles = []
    for at, p, q in (
        ("SPINE", "LWAIST", "RWAIST"),
        ("LWAIST", "RWAIST", "SPINE"),
        ("RWAIST", "SPINE", "LWAIST"),
    ):
        a = sc.angle(at, p, q)
        angles.append(a)
    if any(a is None for a in angles):
        ang = triangle_angles_deg(pos[s], pos[lw], pos[rw])
        ang_mean, ang_sd = [float(v) for v in ang], 0.0
    else:
        ang_mean = [a.mean_deg for a in angles]
        sds = [a.sd_deg for a in angles if a.sd_deg is not None]
        ang_sd = max(sds) if sds else 0.0
    body = _body_axes_from_labelled(pos[None], ms)[0] @ _tpose_correction(ms)
    centre = (pos[s] + pos[lw] + pos[rw]) / 3.0
    tilt = body.T @ triangle_axes(pos[s], pos[lw], pos[rw])
    names = tuple(n for n in TEMPLATE_MARKERS if n in i and np.isfinite(pos[i[n], 0]))
    template = (pos[[i[n] for n in names]] - centre) @ body
    decoy_tilt = decoy_offset = None
    if "STOM" in i and np.isfinite(pos[i["STOM"], 0]):
        st = pos[i["STOM"]]
        decoy_tilt = body.T @ triangle_axes(st, pos[lw], pos[rw])
        decoy_offset = ((st + pos[lw] + pos[rw]) / 3.0 - centre) @ body
    ms_ref = reference_from_markerset(ms)
    d_sl, d_sr, d_ww = float(dm[s, lw]), float(dm[s, rw]), float(dm[lw, rw])
    scale = (d_sl + d_sr + d_ww) / (ms_ref.d_spine_left + ms_ref.d_spine_right + ms_ref.d_waists)
    side_sd = [float(dsd[a, b]) for a, b in ((s, lw), (s, rw), (lw, rw)) if np.isfinite(dsd[a, b])]
    return PelvisReference(
        d_spine_left=d_sl,
        d_spine_right=d_sr,
        d_waists=d_ww,
        angles=tuple(ang_mean),  # type: ignore[arg-type]
        tilt=tilt,
        template=template,
        template_names=names,
        scale=float(scale),
        decoy_tilt=decoy_tilt,
        decoy_offset=decoy_offset,
        distance_sd=max(side_sd) if side_sd else 0.0,
        angle_sd=float(ang_sd),
        source=f"calibration {sc.source}",
    )
