"""The geometry the chain compares against: marker-set T-pose, or the subject's calibration.

A calibration (`qtm_live.calibration`: a labelled trial, or a saved YAML) gives not only the
subject's own distances and angles but their variation over the trial, from which `tolerances`
derives the per-constraint tolerances. The T-pose has no variation (std 0), nor has a static
trial (its spread is noise): the thesis's fixed tolerances are then used. A marker the trial
lacked keeps its mirrored partner's lengths, or, placed from the T-pose, the scaled T-pose's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.c3dio import Recording
from qtm_live.calibration import Calibration, SubjectCalibration, from_trial
from qtm_live.geometry.take import angle_at, nan_mean_std
from qtm_live.markerset import MarkerSet


@dataclass
class Reference:
    """Labelled poses (frames, markers, 3) of the reference body in marker-set order (one frame
    for the T-pose or a saved calibration: its mean body-frame pose) and, from a calibration,
    the subject's statistics. `source` says which ("tpose", "calibration:<file>")."""

    markerset: MarkerSet
    positions: np.ndarray
    source: str
    scale: float = 1.0
    subject: SubjectCalibration | None = None

    @classmethod
    def from_markerset(cls, ms: MarkerSet) -> Reference:
        return cls(ms, ms.tpose_array[None].astype(np.float64), "tpose")

    @classmethod
    def from_calibration(cls, ms: MarkerSet, cal: Calibration | Recording, name: str = "") -> Reference:
        """The subject's calibration (a labelled trial Recording is calibrated first)."""
        if isinstance(cal, Recording):
            cal = from_trial(cal, ms, source=name or cal.source)
        sc = cal.subject
        sc.check_markerset(ms)
        poses = cal.trial.positions if cal.trial is not None else sc.body_positions[None]
        return cls(ms, np.asarray(poses, dtype=np.float64), f"calibration:{name or sc.source}", 1.0, sc)

    # -- statistics -----------------------------------------------------------------------
    def _seen(self, m: int) -> bool:
        if self.subject is not None and self.subject.guessed[m]:
            return False  # placed from the T-pose: the scaled T-pose's lengths, no spread
        return bool(np.any(~np.isnan(self.positions[:, m, 0])))

    def _tpose_scale(self) -> float:
        """Stature ratio of the reference to the marker set, from the pelvis triangle."""
        t = Reference.from_markerset(self.markerset).pelvis_size()
        return self.pelvis_size() / t if t > 0 and np.isfinite(self.pelvis_size()) else 1.0

    def distance(self, a: int, b: int) -> tuple[float, float]:
        """Mean and std (mm) of the distance between markers a and b over the reference; a
        marker the calibration never saw falls back to the T-pose scaled to the subject."""
        if not (self._seen(a) and self._seen(b)):
            t = self.markerset.tpose_array
            return float(np.linalg.norm(t[a] - t[b]) * self._tpose_scale() * self.scale), 0.0
        if self.subject is not None:
            sd = self.subject.distance_sd[a, b]
            return float(self.subject.distance_mean[a, b]) * self.scale, (float(sd) if np.isfinite(sd) else 0.0) * self.scale
        d = np.linalg.norm(self.positions[:, a] - self.positions[:, b], axis=-1)
        mean, std, _ = nan_mean_std(d)
        return float(mean) * self.scale, float(std) * self.scale

    def angle(self, vertex: int, p: int, q: int) -> tuple[float, float]:
        """Mean and std (deg) of the angle at `vertex` in triangle (vertex, p, q)."""
        if not all(self._seen(m) for m in (vertex, p, q)):
            t = self.markerset.tpose_array
            return float(angle_at(t[vertex], t[p], t[q])), 0.0
        if self.subject is not None:
            names = self.markerset.labels
            a = self.subject.angle(names[vertex], names[p], names[q])
            if a is not None:
                return a.mean_deg, a.sd_deg or 0.0
        a = angle_at(self.positions[:, vertex], self.positions[:, p], self.positions[:, q])
        mean, std, _ = nan_mean_std(a)
        return float(mean), float(std)

    @property
    def has_variation(self) -> bool:
        """Whether the reference's spread measures the subject's (not a T-pose or static trial)."""
        if self.subject is not None:
            return not self.subject.static
        return self.positions.shape[0] > 1

    # -- subject scale ----------------------------------------------------------------------
    def pelvis_size(self) -> float:
        """Perimeter (mm) of the SPINE-LWAIST-RWAIST triangle in the reference."""
        ix = self.markerset.index
        s, lw, rw = ix["SPINE"], ix["LWAIST"], ix["RWAIST"]
        if self.subject is not None:  # each side from the frames where its pair is seen
            d = self.subject.distance_mean
            return float(d[s, lw] + d[s, rw] + d[lw, rw])
        p = self.positions
        per = (np.linalg.norm(p[:, s] - p[:, lw], axis=-1) + np.linalg.norm(p[:, s] - p[:, rw], axis=-1)
               + np.linalg.norm(p[:, lw] - p[:, rw], axis=-1))
        return float(np.nanmean(per))

    def scale_from_pelvis_size(self, measured: float) -> float:
        ref = self.pelvis_size()
        return float(measured / ref) if ref > 0 and np.isfinite(measured) else 1.0
