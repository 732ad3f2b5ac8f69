"""The geometry the chain compares against: marker-set T-pose, or a labelled calibration trial.

A calibration trial gives not only the subject's own distances and angles but their variation
over the trial, from which `tolerances` derives the per-constraint tolerances. The T-pose has
no variation (std 0): the thesis's fixed tolerances are then used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.c3dio import Recording
from qtm_live.errors import InputFileError
from qtm_live.geometry.take import angle_at, nan_mean_std
from qtm_live.markerset import MarkerSet

_MAX_CAL_FRAMES = 3000  # a longer trial is subsampled: statistics need no more, and stay fast


@dataclass
class Reference:
    """Per-frame labelled positions (frames, markers, 3) of the reference body, in marker-set
    order; one frame for the T-pose. `source` says which ("tpose", "calibration:<file>")."""

    markerset: MarkerSet
    positions: np.ndarray
    source: str
    scale: float = 1.0

    @classmethod
    def from_markerset(cls, ms: MarkerSet) -> Reference:
        return cls(ms, ms.tpose_array[None].astype(np.float64), "tpose")

    @classmethod
    def from_calibration(cls, ms: MarkerSet, rec: Recording, name: str = "") -> Reference:
        """Use a labelled trial (our labels; markers it lacks fall back to the scaled T-pose)."""
        idx = {lab.strip().upper(): i for i, lab in enumerate(rec.labels)}
        found = [lab for lab in ms.labels if lab.upper() in idx]
        if len(found) < 3:
            raise InputFileError(
                f"calibration {name or rec.source}: has {len(found)} of the {ms.n_markers} marker-set "
                f"labels ({', '.join(ms.labels[:4])}, ...); a labelled trial is needed"
            )
        step = max(1, rec.n_frames // _MAX_CAL_FRAMES)
        pos = np.full((len(range(0, rec.n_frames, step)), ms.n_markers, 3), np.nan)
        for m, lab in enumerate(ms.labels):
            if lab.upper() in idx:
                pos[:, m] = rec.positions[::step, idx[lab.upper()]]
        return cls(ms, pos, f"calibration:{name or rec.source}")

    # -- statistics -----------------------------------------------------------------------
    def _seen(self, m: int) -> bool:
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
        d = np.linalg.norm(self.positions[:, a] - self.positions[:, b], axis=-1)
        mean, std, _ = nan_mean_std(d)
        return float(mean) * self.scale, float(std) * self.scale

    def angle(self, vertex: int, p: int, q: int) -> tuple[float, float]:
        """Mean and std (deg) of the angle at `vertex` in triangle (vertex, p, q)."""
        if not all(self._seen(m) for m in (vertex, p, q)):
            t = self.markerset.tpose_array
            return float(angle_at(t[vertex], t[p], t[q])), 0.0
        a = angle_at(self.positions[:, vertex], self.positions[:, p], self.positions[:, q])
        mean, std, _ = nan_mean_std(a)
        return float(mean), float(std)

    @property
    def has_variation(self) -> bool:
        return self.positions.shape[0] > 1

    # -- subject scale ----------------------------------------------------------------------
    def pelvis_size(self) -> float:
        """Perimeter (mm) of the SPINE-LWAIST-RWAIST triangle in the reference."""
        ix = self.markerset.index
        s, lw, rw = ix["SPINE"], ix["LWAIST"], ix["RWAIST"]
        p = self.positions
        per = (np.linalg.norm(p[:, s] - p[:, lw], axis=-1) + np.linalg.norm(p[:, s] - p[:, rw], axis=-1)
               + np.linalg.norm(p[:, lw] - p[:, rw], axis=-1))
        return float(np.nanmean(per))

    def scale_from_pelvis_size(self, measured: float) -> float:
        ref = self.pelvis_size()
        return float(measured / ref) if ref > 0 and np.isfinite(measured) else 1.0
