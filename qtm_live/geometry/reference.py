"""The geometry the chain compares against: marker-set T-pose, or the subject's calibration.

A calibration (`qtm_live.calibration`: a labelled trial, or a saved YAML) gives not only the
subject's own distances and angles but their variation over the trial, from which `tolerances`
derives the per-constraint tolerances. The T-pose has no variation (std 0): the thesis's fixed
tolerances are then used. A static trial's spread is noise: its lengths are used with the
spread of the synthetic swimmer's range of motion at the subject's size (`variation`, the
reference used without a calibration), and no tolerance below the thesis's (`thesis_floor`).
A marker the trial lacked keeps its mirrored partner's lengths; one placed from the T-pose (not
measured, nor mirrored: a marker labs place per side, say) takes the lengths and spread the
stage uses without a calibration, the synthetic swimmer's at the subject's size (`defaults`):
the T-pose's place is a guess whose spread is unknown, and checked with no spread it would
never be labelled (the tibia marker of a self-calibration that never saw it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.c3dio import Recording
from qtm_live.calibration import Calibration, SubjectCalibration, from_trial
from qtm_live.geometry.match import signed_plane_distance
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
    # whose spread stands in where the subject's was not measured (a static trial)
    variation: Reference | None = None
    # whose statistics stand in for the markers the calibration placed from the T-pose
    defaults: Reference | None = None

    @classmethod
    def from_markerset(cls, ms: MarkerSet) -> Reference:
        return cls(ms, ms.tpose_array[None].astype(np.float64), "tpose")

    @classmethod
    def from_calibration(
        cls, ms: MarkerSet, cal: Calibration | Recording, name: str = ""
    ) -> Reference:
        """The subject's calibration (a labelled trial Recording is calibrated first)."""
        if isinstance(cal, Recording):
            cal = from_trial(cal, ms, source=name or cal.source)
        sc = cal.subject
        sc.check_markerset(ms)
        poses = cal.trial.positions if cal.trial is not None else sc.body_positions[None]
        variation = defaults = None
        if sc.static or sc.guessed.any():
            from qtm_live.geometry.calibration import synthetic_calibration

            rom = synthetic_calibration(ms, ms.reference_height_mm * sc.scale)
            defaults = cls.from_calibration(ms, rom, "synthetic swimmer")
            variation = defaults if sc.static else None
        src = f"calibration:{name or sc.source}" + (
            " (static: spread of the synthetic swimmer)" if sc.static else ""
        )
        return cls(ms, np.asarray(poses, dtype=np.float64), src, 1.0, sc, variation, defaults)

    # -- statistics -----------------------------------------------------------------------
    def _stand_in(self, *markers: int) -> Reference | None:
        """The defaults' reference when one of `markers` was placed from the T-pose."""
        if self.defaults is None or self.subject is None:
            return None
        return self.defaults if any(self.subject.guessed[m] for m in markers) else None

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
        marker the calibration placed from the T-pose takes the defaults' (`defaults`), one
        never seen otherwise the T-pose scaled to the subject."""
        if (d := self._stand_in(a, b)) is not None:
            mean, sd = d.distance(a, b)
            return mean * self.scale, sd * self.scale
        if not (self._seen(a) and self._seen(b)):
            t = self.markerset.tpose_array
            return float(np.linalg.norm(t[a] - t[b]) * self._tpose_scale() * self.scale), 0.0
        if self.subject is not None:
            sd = float(self.subject.distance_sd[a, b])
            if not np.isfinite(sd):
                sd = self.variation.distance(a, b)[1] if self.variation is not None else 0.0
            return float(self.subject.distance_mean[a, b]) * self.scale, sd * self.scale
        d = np.linalg.norm(self.positions[:, a] - self.positions[:, b], axis=-1)
        mean, std, _ = nan_mean_std(d)
        return float(mean) * self.scale, float(std) * self.scale

    def angle(self, vertex: int, p: int, q: int) -> tuple[float, float]:
        """Mean and std (deg) of the angle at `vertex` in triangle (vertex, p, q)."""
        if (d := self._stand_in(vertex, p, q)) is not None:
            return d.angle(vertex, p, q)
        if not all(self._seen(m) for m in (vertex, p, q)):
            t = self.markerset.tpose_array
            return float(angle_at(t[vertex], t[p], t[q])), 0.0
        if self.subject is not None:
            names = self.markerset.labels
            a = self.subject.angle(names[vertex], names[p], names[q])
            if a is not None:
                if a.sd_deg is None:
                    return a.mean_deg, self.variation.angle(vertex, p, q)[
                        1
                    ] if self.variation is not None else 0.0
                return a.mean_deg, a.sd_deg
        a = angle_at(self.positions[:, vertex], self.positions[:, p], self.positions[:, q])
        mean, std, _ = nan_mean_std(a)
        return float(mean), float(std)

    def plane(self, m: int) -> tuple[float, float, int]:
        """Signed distance (mm) of marker m from the pelvis plane (normal cross(LWAIST - SPINE,
        RWAIST - SPINE)) over the reference's poses: mean, std (the variation's where it stands
        in) and the number of poses showing it (0: mean and std are 0)."""
        if (d := self._stand_in(m)) is not None:
            mean, std, n = d.plane(m)
            return mean * self.scale, std * self.scale, n
        ix = self.markerset.index
        p = self.positions
        if self.subject is not None and p.shape[0] == 1 and not self.subject.guessed[m]:
            # a saved calibration: its mean pose, and the spread it measured (the body frame's z
            # is the pelvis plane's normal)
            mean, std = self.subject.plane(self.markerset.labels[m])
            if std is None:
                std = self.variation.plane(m)[1] if self.variation is not None else 0.0
            return mean * self.scale, std * self.scale, 1
        sd = signed_plane_distance(
            p[:, m][:, None, :], p[:, ix["SPINE"]], p[:, ix["LWAIST"]], p[:, ix["RWAIST"]]
        )[:, 0]
        sd = sd[~np.isnan(sd)] * self.scale
        if sd.size == 0:
            return 0.0, 0.0, 0
        std = float(np.std(sd))
        if self.variation is not None:
            std = max(std, self.variation.plane(m)[1])
        return float(np.mean(sd)), std, int(sd.size)

    @property
    def has_variation(self) -> bool:
        """Whether the reference has a spread to derive tolerances from (the T-pose has not)."""
        if self.subject is not None:
            return not self.subject.static or self.variation is not None
        return self.positions.shape[0] > 1

    @property
    def thesis_floor(self) -> bool:
        """No tolerance below the thesis's: the spread is not the subject's own (static trial)."""
        return self.variation is not None

    # -- subject scale ----------------------------------------------------------------------
    def pelvis_size(self) -> float:
        """Perimeter (mm) of the SPINE-LWAIST-RWAIST triangle in the reference."""
        ix = self.markerset.index
        s, lw, rw = ix["SPINE"], ix["LWAIST"], ix["RWAIST"]
        if self.subject is not None:  # each side from the frames where its pair is seen
            d = self.subject.distance_mean
            return float(d[s, lw] + d[s, rw] + d[lw, rw])
        p = self.positions
        per = (
            np.linalg.norm(p[:, s] - p[:, lw], axis=-1)
            + np.linalg.norm(p[:, s] - p[:, rw], axis=-1)
            + np.linalg.norm(p[:, lw] - p[:, rw], axis=-1)
        )
        return float(np.nanmean(per))

    def scale_from_pelvis_size(self, measured: float) -> float:
        ref = self.pelvis_size()
        return float(measured / ref) if ref > 0 and np.isfinite(measured) else 1.0
