"""Training windows for the LSTM labeller, from synthetic takes and labelled C3D files.

A `LabelledTake` is a raw take (every trajectory / tracklet its own column, NaN where absent)
plus, per column, the marker index it truly is (-1 = not a marker), and the true pelvis
triangle per frame (for the body-frame alignment the live pelvis stage provides).

Raw takes come from the synthetic swimmer's noise model (`qtm_live.synth`: occlusion
tracklets, ghosts, noise points, extraneous markers, reorientation), for synthetic takes and
for corrupted copies of labelled C3D files alike. `build_windows` computes the per-frame
features of every present point (features.frame_features, exactly as the stage does live)
and indexes windows of one tracklet's consecutive frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from qtm_live.labeller.features import (
    Normaliser,
    frame_features,
    n_features,
    track_kinematics,
)
from qtm_live.triangle_frame import waist_frame

PELVIS = ("SPINE", "LWAIST", "RWAIST")


@dataclass
class LabelledTake:
    """A raw take with truth: positions (T, P, 3) world mm, NaN where absent."""

    positions: np.ndarray
    point_label: np.ndarray  # (P,) marker index or -1
    pelvis: np.ndarray  # (T, 3, 3) true SPINE, LWAIST, RWAIST world positions (NaN if unknown)
    rate: float
    name: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])


def _pack(intervals: list[tuple[int, int]]) -> list[int]:
    """Column index per [start, stop) interval so intervals sharing a column are separated by
    at least one empty frame (each stays its own tracklet); keeps short noise compact."""
    order = sorted(range(len(intervals)), key=lambda i: intervals[i][0])
    ends: list[int] = []
    col = [0] * len(intervals)
    for i in order:
        s, e = intervals[i]
        for c, last in enumerate(ends):
            if last < s:
                col[i] = c
                ends[c] = e
                break
        else:
            col[i] = len(ends)
            ends.append(e)
    return col


def _flicker_columns(t_len: int, n: int, lo, hi, rng: np.random.Generator) -> list[np.ndarray]:
    """n random points living 1-5 frames inside the box [lo, hi], packed into few columns."""
    if n == 0:
        return []
    starts = rng.integers(0, t_len, n)
    lens = rng.integers(1, 6, n)
    base = rng.uniform(lo, hi, (n, 3))
    iv = [(int(s), int(min(t_len, s + ln))) for s, ln in zip(starts, lens)]
    col_of = _pack(iv)
    cols = [np.full((t_len, 3), np.nan, dtype=np.float32) for _ in range(max(col_of) + 1)]
    for (s, e), c, b in zip(iv, col_of, base):
        cols[c][s:e] = b + rng.normal(0, 2.0, (e - s, 3))
    return cols


def add_clutter(
    take: LabelledTake,
    rng: np.random.Generator,
    noise_points: float = 15.0,
    ghost_rate: float = 4.0,
) -> LabelledTake:
    """Extra short-lived random points (mean `noise_points` per frame) and ghosts next to
    markers (`ghost_rate` per second), appended as new non-marker trajectories."""
    pos = take.positions
    t_len = pos.shape[0]
    mk = np.flatnonzero(take.point_label >= 0)
    flat = pos[:, mk].reshape(-1, 3)
    lo = np.nanmin(flat, axis=0) - 300
    hi = np.nanmax(flat, axis=0) + 300
    cols = []
    cols = _flicker_columns(t_len, int(rng.poisson(noise_points * t_len / 3.0)), lo, hi, rng)
    for _ in range(rng.poisson(ghost_rate * t_len / take.rate)):
        m = int(rng.choice(mk))
        s = int(rng.integers(t_len))
        e = min(t_len, s + int(rng.integers(3, 41)))
        off = rng.normal(0, 1, 3)
        off *= rng.uniform(5, 60) / np.linalg.norm(off)
        col = np.full((t_len, 3), np.nan, dtype=np.float32)
        col[s:e] = pos[s:e, m] + off
        cols.append(col)
    if not cols:
        return take
    new = np.concatenate([pos, np.stack(cols, axis=1)], axis=1)
    lab = np.concatenate([take.point_label, np.full(len(cols), -1, dtype=np.int64)])
    return LabelledTake(new, lab, take.pelvis, take.rate, take.name + "+clutter")


def from_synth(take, markerset) -> LabelledTake:
    """A `qtm_live.synth` SynthTake as a LabelledTake (raw positions, truth labels, true pelvis)."""
    raw = take.raw
    clean = take.clean
    idx = [clean.labels.index(n) for n in PELVIS]
    pelvis = clean.positions[:, idx, :].astype(np.float64)
    return LabelledTake(
        raw.positions.astype(np.float32),
        np.asarray(take.truth.point_label, dtype=np.int64),
        pelvis,
        float(raw.rate),
        getattr(raw, "source", "") or "synth",
    )


def aligned_positions(
    take: LabelledTake,
    rot_jitter_deg: float = 0.0,
    rng: np.random.Generator | None = None,
    pelvis_noise_mm: float = 0.0,
) -> np.ndarray:
    """Raw positions in the per-frame pelvis body frame (T, P, 3); frames whose pelvis is
    unknown reuse the last known frame (as the live stage does). `rot_jitter_deg` adds a
    slowly varying error to the alignment, the way a live pelvis estimate wobbles."""
    p = take.pelvis
    if pelvis_noise_mm > 0 and rng is not None:
        # the live pelvis is measured: per-frame noise on its points jitters the frame
        p = p + rng.normal(0.0, pelvis_noise_mm, p.shape)
    t = waist_frame(p[:, 0], p[:, 1], p[:, 2])
    ok = ~np.isnan(t[:, 0, 0])
    if not ok.any():
        raise ValueError(f"{take.name}: pelvis never visible, cannot align")
    last = t[int(np.argmax(ok))]
    for i in range(len(t)):
        if ok[i]:
            last = t[i]
        else:
            t[i] = last
    if rot_jitter_deg > 0 and rng is not None:
        n = len(t)
        knots = max(2, n // 50 + 2)
        rv = rng.normal(0, np.deg2rad(rot_jitter_deg), (knots, 3))
        xs = np.linspace(0, n - 1, knots)
        rvi = np.stack([np.interp(np.arange(n), xs, rv[:, k]) for k in range(3)], axis=1)
        jit = Rotation.from_rotvec(rvi).as_matrix()
        t[:, :3, :] = np.einsum("tij,tjk->tik", jit, t[:, :3, :])
    pos = take.positions
    return (np.einsum("tij,tpj->tpi", t[:, :3, :3], pos) + t[:, None, :3, 3]).astype(np.float32)


@dataclass
class WindowSet:
    """Per present sample features (N, F) float16, labels (N,), and tracklet spans."""

    feats: np.ndarray
    labels: np.ndarray  # (N,) class: marker index, or n_markers for "not a marker"
    spans: np.ndarray  # (S, 2) [start, stop) rows of one tracklet's consecutive frames
    n_classes: int

    def concat(self, other: WindowSet) -> WindowSet:
        off = len(self.feats)
        return WindowSet(
            np.concatenate([self.feats, other.feats]),
            np.concatenate([self.labels, other.labels]),
            np.concatenate([self.spans, other.spans + off]),
            self.n_classes,
        )


def take_features(
    take: LabelledTake,
    aligned: np.ndarray,
    k: int,
    norm: Normaliser,
    five_input: bool,
    n_markers: int,
) -> WindowSet:
    """Features of every present sample, exactly as the live stage computes them."""
    # speeds and accelerations from world positions: their relative magnitudes do not depend
    # on the frame, and the live body frame jitters with the measured pelvis (1 mm on the
    # waist markers turns the frame by ~0.4 deg, which differentiated twice swamps them)
    vel, acc = track_kinematics(take.positions, take.rate)
    present = ~np.isnan(aligned[..., 0])
    nf = n_features(k, five_input)
    # rows ordered by point then frame, so one tracklet's consecutive frames are contiguous
    pp, tt = np.nonzero(present.T)
    row_of = np.full(present.shape, -1, dtype=np.int64)
    row_of[tt, pp] = np.arange(len(pp))
    feats = np.zeros((len(pp), nf), dtype=np.float16)
    for t in range(present.shape[0]):
        cols = np.flatnonzero(present[t])
        if len(cols):
            feats[row_of[t, cols]] = frame_features(
                aligned[t, cols], vel[t, cols], acc[t, cols], k, norm, five_input
            )
    lab = np.where(take.point_label >= 0, take.point_label, n_markers)
    labels = lab[pp]
    # a span ends where the point changes or a frame is skipped
    brk = np.flatnonzero((np.diff(pp) != 0) | (np.diff(tt) != 1)) + 1
    starts = np.concatenate([[0], brk]) if len(pp) else np.zeros(0, dtype=np.int64)
    stops = np.concatenate([brk, [len(pp)]]) if len(pp) else np.zeros(0, dtype=np.int64)
    spans = (
        np.stack([starts, stops], axis=1).astype(np.int64)
        if len(pp)
        else np.zeros((0, 2), np.int64)
    )
    return WindowSet(feats, labels.astype(np.int64), spans, n_markers + 1)


def fit_normaliser(takes: list[LabelledTake], k: int) -> Normaliser:
    """Scales from the training takes: mean relative distance component, speed, acceleration
    over the markers' k nearest markers, and mean / SD of the markers' own aligned positions."""
    rel_abs, spd, ac, own = [], [], [], []
    for take in takes:
        al = aligned_positions(take)
        mk = al[:, take.point_label >= 0]
        vel, acc = track_kinematics(take.positions[:, take.point_label >= 0], take.rate)
        step = max(1, mk.shape[0] // 200)
        for t in range(0, mk.shape[0], step):
            ok = ~np.isnan(mk[t, :, 0])
            p = mk[t, ok]
            if len(p) < 2:
                continue
            rel = p[None] - p[:, None]
            rel_abs.append(np.abs(rel).reshape(-1))
            spd.append(np.linalg.norm(vel[t, ok][None] - vel[t, ok][:, None], axis=2).reshape(-1))
            ac.append(np.linalg.norm(acc[t, ok][None] - acc[t, ok][:, None], axis=2).reshape(-1))
            own.append(p)
    own_a = np.concatenate(own)
    return Normaliser(
        pos_scale=float(np.mean(np.concatenate(rel_abs))),
        vel_scale=max(1.0, float(np.mean(np.concatenate(spd)))),
        acc_scale=max(1.0, float(np.mean(np.concatenate(ac)))),
        own_mean=tuple(float(v) for v in own_a.mean(axis=0)),  # type: ignore[arg-type]
        own_scale=tuple(float(v) for v in np.maximum(own_a.std(axis=0), 1.0)),  # type: ignore[arg-type]
    )


def statistic_pairs(markerset) -> list[tuple[int, int]]:
    """Marker pairs whose distance statistics are kept: every pair within a segment, and the
    pairs of the marker set's triangles that join two segments (a joint marker and its
    neighbour segment's markers, such as knee-calf-ankle: quasi-rigid for a marker at the
    joint axis, which only a subject's calibration can tell; see `quasi_rigid_triangles`)."""
    out = set()
    for members in markerset.segment_members.values():
        for i, a in enumerate(members):
            for b in members[i + 1 :]:
                out.add((min(a, b), max(a, b)))
    for tri in markerset.triangles:
        idx = [markerset.index[n] for n in tri]
        for i in range(3):
            for j in range(i + 1, 3):
                out.add((min(idx[i], idx[j]), max(idx[i], idx[j])))
    return sorted(out)


def segment_statistics(clean_list: list[np.ndarray], markerset) -> dict:
    """Mean and SD of every `statistic_pairs` distance over clean labelled takes (T, M, 3);
    NaN for the pairs not kept (different segments, no triangle)."""
    n = markerset.n_markers
    sums = np.zeros((n, n))
    sq = np.zeros((n, n))
    cnt = np.zeros((n, n))
    pairs = statistic_pairs(markerset)
    for clean in clean_list:
        for a, b in pairs:
            d = np.linalg.norm(clean[:, a] - clean[:, b], axis=1)
            d = d[~np.isnan(d)]
            sums[a, b] += d.sum()
            sq[a, b] += (d**2).sum()
            cnt[a, b] += len(d)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / cnt
        sd = np.sqrt(np.maximum(sq / cnt - mean**2, 0.0))
    mean = np.where(cnt > 0, mean, np.nan)
    sd = np.where(cnt > 0, sd, np.nan)
    mean = np.fmax(mean, mean.T)
    sd = np.fmax(sd, sd.T)
    return {"mean": mean.tolist(), "sd": sd.tolist(), "count": int(cnt.max())}


def quasi_rigid_triangles(markerset, sd: np.ndarray, max_sd_mm: float) -> list[list[int]]:
    """The marker set's triangles spanning two segments whose three distances all vary by at
    most `max_sd_mm` (SD) in the statistics `sd`: for a subject's calibration, the joints
    whose marker sits on the axis (knee-calf-ankle), usable as extra rigid groups. Statistics
    pooled over many subjects (a training set) vary with stature and give none."""
    seg_of = {m: s for s, members in enumerate(markerset.segment_members.values()) for m in members}
    out = []
    for tri in markerset.triangles:
        idx = [markerset.index[n] for n in tri]
        if len({seg_of[i] for i in idx}) < 2:
            continue  # within one segment: already a segment check
        sds = [sd[idx[i], idx[j]] for i in range(3) for j in range(i + 1, 3)]
        if all(np.isfinite(v) and v <= max_sd_mm for v in sds):
            out.append(idx)
    return out


# -- data sources -------------------------------------------------------------------------


def synth_takes(
    n: int, seconds: float, seed: int, markerset, *, clutter: bool = True
) -> list[LabelledTake]:
    """`n` synthetic takes: the synthetic swimmer's random training takes
    (`qtm_live.synth.sets.training_spec`: 1-4 actions of any family, random height, noise
    rates varied per take). Each spec sets its own length: `seconds` is not used.
    With `clutter`, every other take gets extra flickering noise points and ghosts on top
    (`add_clutter`), so the network meets the dense clutter of an unclean stream.
    """
    from qtm_live.synth.sets import training_spec

    out = []
    for i in range(n):
        take = from_synth(training_spec(seed, i).generate(markerset), markerset)
        if np.isnan(take.pelvis[..., 0]).any(axis=1).all():
            continue  # a pelvis marker dropped for the whole take: no alignment, as live
        if clutter and i % 2 == 1:
            take = add_clutter(take, np.random.default_rng([seed, i]))
        out.append(take)
    return out


def labelled_clean(rec, markerset) -> np.ndarray:
    """(T, M, 3) positions of a labelled recording in marker-set order (error names a missing label)."""
    from qtm_live.errors import InputFileError

    missing = [lab for lab in markerset.labels if lab not in rec.labels]
    if missing:
        raise InputFileError(
            f"{rec.source or 'recording'}: labelled trial lacks marker-set labels {', '.join(missing)}"
        )
    return rec.select_points(list(markerset.labels)).positions.astype(np.float64)


def resample_to(clean: np.ndarray, rate: float, target: float = 100.0) -> np.ndarray:
    """(T, M, 3) positions linearly resampled from `rate` to `target` Hz (unchanged when the
    rates agree within 1 Hz), so windows and velocities mean the same time as in training."""
    if abs(rate - target) <= 1.0:
        return clean
    n = clean.shape[0]
    t_new = np.arange(0, n - 1, rate / target)
    i0 = np.floor(t_new).astype(int)
    fr = (t_new - i0)[:, None, None]
    return clean[i0] * (1 - fr) + clean[np.minimum(i0 + 1, n - 1)] * fr


def c3d_takes(recs, markerset, copies: int, seed: int) -> list[LabelledTake]:
    """`copies` corrupted, reoriented versions of each labelled recording, at 100 Hz.

    Each copy goes through the synthetic swimmer's own noise model
    (`qtm_live.synth.corrupt.corrupt_recording`: occlusion tracklets, ghosts, duplicates,
    outliers, extraneous markers, a dropped ankle or both hands, jitter, underwater
    reorientation), the one the base network is trained with. That matters for fine-tuning:
    a subject whose calf marker sits low on the shank looks like an ankle exactly when the
    ankle is missing, and only copies that drop it as often as the live stream does teach
    the network that subject's difference.
    """
    from qtm_live.c3dio import Recording
    from qtm_live.synth.corrupt import corrupt_recording

    rng = np.random.default_rng(seed)
    out = []
    for rec in recs:
        clean = resample_to(labelled_clean(rec, markerset), float(rec.rate))
        res = np.where(np.isnan(clean[..., 0]), -1.0, 0.5).astype(np.float32)
        r100 = Recording(
            list(markerset.labels), 100.0, clean.astype(np.float32), res, 1, rec.source
        )
        for _ in range(copies):
            take = from_synth(
                corrupt_recording(
                    r100, seed=int(rng.integers(2**31)), reorient=True, markerset=markerset
                ),
                markerset,
            )
            if np.isnan(take.pelvis[..., 0]).any(axis=1).all():
                continue  # no frame with the whole pelvis: nothing to align, as live
            out.append(take)
    return out


def windows_for(
    takes: list[LabelledTake],
    k: int,
    norm: Normaliser,
    five_input: bool,
    n_markers: int,
    seed: int,
    rot_jitter_deg: float = 4.0,
    pelvis_noise_mm: float = 1.0,
) -> WindowSet:
    """Features of all takes concatenated (alignment jittered as a live pelvis wobbles)."""
    rng = np.random.default_rng(seed)
    ws = None
    for take in takes:
        al = aligned_positions(take, rot_jitter_deg, rng, pelvis_noise_mm)
        w = take_features(take, al, k, norm, five_input, n_markers)
        ws = w if ws is None else ws.concat(w)
    assert ws is not None
    return ws


def synth_clean_for_stats(seed: int, markerset, n: int = 12) -> list[np.ndarray]:
    """Clean synthetic takes of varied subjects over the stature range, for default segment
    statistics (their spread is what an uncalibrated subject may differ by)."""
    from qtm_live.synth.chain import generate_motion
    from qtm_live.synth.motions import action_names
    from qtm_live.synth.subject import MAX_HEIGHT_MM, MIN_HEIGHT_MM
    from qtm_live.synth.take import subject_for

    names = action_names()
    rng = np.random.default_rng(seed + 99)
    out = []
    for _ in range(n):
        acts = [names[j] for j in rng.choice(len(names), 2, replace=False)]
        subject = subject_for(
            markerset, int(rng.integers(2**31)), float(rng.uniform(MIN_HEIGHT_MM, MAX_HEIGHT_MM))
        )
        m = generate_motion(
            acts, 3.0, int(rng.integers(2**31)), markerset=markerset, subject=subject
        )
        out.append(m.markers)
    return out
