"""A whole take as tracklets: every raw trajectory (C3D point) is one tracklet of samples."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.c3dio import Recording


@dataclass
class Take:
    """Dense positions (frames, tracklets, 3) float32 mm with NaN where a tracklet is absent."""

    positions: np.ndarray
    rate: float
    labels: list[str]
    residuals: np.ndarray | None = None
    first_frame: int = 1

    @classmethod
    def from_recording(cls, rec: Recording) -> Take:
        return cls(
            positions=np.asarray(rec.positions, dtype=np.float32),
            rate=float(rec.rate),
            labels=list(rec.labels),
            residuals=np.asarray(rec.residuals, dtype=np.float32),
            first_frame=rec.first_frame,
        )

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_tracklets(self) -> int:
        return int(self.positions.shape[1])

    @property
    def present(self) -> np.ndarray:
        return ~np.isnan(self.positions[..., 0])

    def span(self, t: int) -> tuple[int, int]:
        """First and last frame index where tracklet t is present ((-1, -1) if never)."""
        f = np.flatnonzero(self.present[:, t])
        return (int(f[0]), int(f[-1])) if f.size else (-1, -1)


def distances(cand: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per-frame distance (frames, k) between candidate tracks (frames, k, 3) and one marker
    trajectory (frames, 3); NaN where either is missing."""
    return np.linalg.norm(cand - ref[:, None, :], axis=2)


def nan_mean_std(x: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, population std (as the thesis's DIST) and count over non-NaN entries; NaN if none."""
    ok = ~np.isnan(x)
    n = ok.sum(axis=axis)
    xs = np.where(ok, x, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = xs.sum(axis=axis) / n
        dev = np.where(ok, x - np.expand_dims(mean, axis), 0.0)
        std = np.sqrt((dev * dev).sum(axis=axis) / n)
    return mean, std, n


def angle_at(vertex: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Interior angle (deg) at `vertex` of triangle (vertex, p, q); broadcasts over (..., 3)."""
    u, v = p - vertex, q - vertex
    nu, nv = np.linalg.norm(u, axis=-1), np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(u * v, axis=-1) / (nu * nv)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
