"""Frame streams with pelvis truth, for the pelvis tests and benchmark.

A `Scenario` is a list of frames plus, per frame, the true marker index of every point (-1 for
noise) and the true SPINE / LWAIST / RWAIST positions (from the clean labelled take, so they
exist even where the raw points are occluded). Two sources:

- `from_synth(take)`: a `qtm_live.synth` take (raw points, truth per trajectory, clean take);
- `from_labelled(rec, ...)`: a real labelled take made hard: turned through odd attitudes over
  time (upside down, horizontal, rolling), every marker's trajectory broken into tracklets with
  new trajectory ids after short gaps, and noise points added (static ghosts, drifting ghosts,
  short-lived flickers) around the body.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from qtm_live.c3dio import Recording
from qtm_live.frame import Frame
from qtm_live.markerset import MarkerSet

PELVIS_NAMES = ("SPINE", "LWAIST", "RWAIST")


@dataclass
class Scenario:
    name: str
    rate: float
    frames: list[Frame]
    point_truth: list[np.ndarray]  # per frame, (n,) marker index or -1
    pelvis_true: np.ndarray  # (F, 3, 3) spine, left, right; NaN where unknown
    calibration: Recording | None = None
    info: dict = field(default_factory=dict)


def _pelvis_from(rec: Recording, ms: MarkerSet) -> np.ndarray:
    idx = {lab: k for k, lab in enumerate(rec.labels)}
    out = np.full((rec.n_frames, 3, 3), np.nan)
    for r, name in enumerate(PELVIS_NAMES):
        if name in idx:
            out[:, r] = rec.positions[:, idx[name]]
    return out


def from_synth(take, ms: MarkerSet, name: str = "synth") -> Scenario:
    """Scenario of a synthetic take: raw points in, truth from take.truth and take.clean."""
    raw = take.raw
    labels = np.asarray(take.truth.point_label, np.int64)
    # The truth indexes its own label list; map to this marker set's indices.
    to_ms = np.array([ms.index.get(n, -1) for n in take.truth.labels], np.int64)
    frames, truth = [], []
    period = 1e6 / raw.rate
    present = raw.present
    for i in range(raw.n_frames):
        cols = np.flatnonzero(present[i])
        frames.append(
            Frame(
                number=raw.first_frame + i,
                timestamp_us=round(i * period),
                positions=raw.positions[i, cols],
                ids=cols,
                residuals=raw.residuals[i, cols],
            )
        )
        lab = labels[cols]
        truth.append(np.where(lab >= 0, to_ms[np.maximum(lab, 0)], -1))
    return Scenario(
        name,
        raw.rate,
        frames,
        truth,
        _pelvis_from(take.clean, ms),
        info=dict(getattr(take, "info", {})),
    )


def tumbling_attitudes(
    n: int, rate: float, rng: np.random.Generator, deg_per_s: float = 45.0
) -> np.ndarray:
    """(n, 3, 3) world-from-take rotations: a random start (often far from upright) turning
    about a slowly wandering axis."""
    start = Rotation.random(random_state=int(rng.integers(2**31)))
    axis = rng.normal(size=3)
    rots = [start]
    step = np.radians(deg_per_s) / rate
    for _ in range(n - 1):
        axis = axis + rng.normal(scale=0.05, size=3)
        a = axis / np.linalg.norm(axis)
        rots.append(Rotation.from_rotvec(a * step) * rots[-1])
    return np.stack([r.as_matrix() for r in rots])


def from_labelled(
    rec: Recording,
    ms: MarkerSet,
    seed: int,
    *,
    name: str = "real",
    n_noise: int = 30,
    mean_tracklet_s: float = 0.8,
    max_gap_s: float = 0.15,
    deg_per_s: float = 45.0,
    calibration: Recording | None = None,
) -> Scenario:
    """A labelled take (names as in `ms`) turned through odd attitudes, fragmented and noised."""
    rng = np.random.default_rng(seed)
    idx = {lab: k for k, lab in enumerate(rec.labels)}
    cols = [idx[n] for n in ms.labels if n in idx]
    marker_of = np.array([ms.index[rec.labels[c]] for c in cols])
    pos = rec.positions[:, cols].astype(np.float64)
    n = rec.n_frames
    # Rotate about the take's own centre, then place in the pool.
    centre = np.nanmean(pos.reshape(-1, 3), axis=0)
    att = tumbling_attitudes(n, rec.rate, rng, deg_per_s)
    world = np.einsum("fij,fmj->fmi", att, pos - centre) + np.array([0.0, 0.0, 2000.0])
    pelvis = np.full((n, 3, 3), np.nan)
    for r, nm in enumerate(PELVIS_NAMES):
        if nm in ms.index and ms.index[nm] in marker_of:
            pelvis[:, r] = world[:, list(marker_of).index(ms.index[nm])]
    # Fragment: per marker, tracklets with new ids separated by gaps.
    next_id = 0
    traj_id = np.full((n, len(cols)), -1, np.int64)
    for m in range(len(cols)):
        t = 0
        while t < n:
            length = max(3, int(rng.exponential(mean_tracklet_s * rec.rate)))
            traj_id[t : t + length, m] = next_id
            next_id += 1
            t += length + int(rng.integers(1, max(2, int(max_gap_s * rec.rate)) + 1))
    traj_id[~np.isfinite(world[..., 0])] = -1
    # Noise: static ghosts, drifting ghosts and flickers around the body.
    body_c = np.nanmean(world, axis=1)  # (F, 3)
    noise_pos = np.full((n, n_noise, 3), np.nan)
    noise_id = np.full((n, n_noise), -1, np.int64)
    for k in range(n_noise):
        kind = k % 3
        t = int(rng.integers(0, max(1, n // 4)))
        while t < n:
            life = (
                int(rng.integers(5, 40)) if kind == 2 else int(rng.integers(int(0.5 * rec.rate), n))
            )
            end = min(n, t + life)
            offset = rng.normal(scale=600.0, size=3)
            if kind == 0:  # static in the world
                p = np.repeat((body_c[t] + offset)[None], end - t, 0)
            else:  # rides with the body, drifting
                drift = np.cumsum(rng.normal(scale=3.0, size=(end - t, 3)), axis=0)
                p = body_c[t:end] + offset + drift
            noise_pos[t:end, k] = p
            noise_id[t:end, k] = next_id
            next_id += 1
            t = end + int(rng.integers(1, int(0.3 * rec.rate) + 2))
    frames, truth = [], []
    period = 1e6 / rec.rate
    for i in range(n):
        mk = traj_id[i] >= 0
        nk = noise_id[i] >= 0
        p = np.concatenate([world[i, mk], noise_pos[i, nk]])
        ids = np.concatenate([traj_id[i, mk], noise_id[i, nk]])
        tr = np.concatenate([marker_of[mk], np.full(int(nk.sum()), -1)])
        order = rng.permutation(len(ids))  # points arrive in no particular order
        frames.append(
            Frame(number=i + 1, timestamp_us=round(i * period), positions=p[order], ids=ids[order])
        )
        truth.append(tr[order].astype(np.int64))
    return Scenario(
        name,
        rec.rate,
        frames,
        truth,
        pelvis,
        calibration=calibration,
        info={"seed": seed, "tracklets": int(traj_id.max() + 1)},
    )


def with_noise_points(
    frames: list[Frame], n_noise: int, seed: int, spread_mm: float = 800.0
) -> list[Frame]:
    """The same frames with n_noise extra unflagged points near the body (for the cost figure)."""
    rng = np.random.default_rng(seed)
    out = []
    base = 10**6
    anchor = None
    for f in frames:
        if len(f):
            anchor = f.positions.mean(axis=0)
        c = np.zeros(3) if anchor is None else anchor
        extra = c + rng.normal(scale=spread_mm, size=(n_noise, 3))
        out.append(
            f.evolve(
                positions=np.concatenate([f.positions, extra.astype(np.float32)]),
                ids=np.concatenate([f.ids, base + np.arange(n_noise)]),
                residuals=None,
                flags=None,
                track_ids=None,
                labels=None,
                confidences=None,
                status=None,
            )
        )
    return out
