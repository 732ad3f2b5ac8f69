"""A subject's calibration: the body the stages compare against, from a labelled trial or a YAML.

`SubjectCalibration` (pydantic, saved as YAML) holds what every stage needs of one subject: the
markers' mean positions in the pelvis body frame (`triangle_frame.waist_frame`: origin at the
waist midpoint, +y to the left waist, +z the pelvis plane's normal), the mean and SD of every
pairwise distance and of the marker set's triangle angles, which markers were measured and
which assumed, and whether the trial was static. `Calibration` pairs it with the trial it came
from (filled in, marker-set order), which only the labeller's fine-tuning needs; from a YAML
there is none.

A trial as users have them (`from_trial`):
- a marker it lacks is assumed: a left or right marker whose partner was measured takes the
  partner's offset from its chain parent, mirrored across the body's midplane, in every frame
  (a left hand at the mirrored right forearm), unless the marker set says labs place it per
  side (`along_mm`, the tibia marker: its partner's height says nothing of its own); any other
  marker (and a per-side one) takes the marker set's T-pose
  offsets from its measured neighbours, scaled to the subject (the median ratio of the measured
  bone lengths to the T-pose's), carried with them frame by frame;
- a pelvis never whole in one frame is assembled: each side length from the frames where that
  pair is seen; each frame's missing corner from a rigid fit of the pelvis-and-trunk template,
  itself fitted (generalised Procrustes) over the frames that show two pelvis markers and the
  trunk;
- a static trial (three markers in four move less than STATIC_MOTION_MM RMS relative to the
  pelvis) gives positions and lengths but no variation: its SDs are stored as unknown (None),
  as are those involving an assumed marker, and each stage then uses the variation it assumes
  without a calibration. An error only when no frame shows enough of the pelvis to place a body.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import cached_property
from itertools import combinations, pairwise
from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict

from qtm_live.c3dio import Recording, read_c3d
from qtm_live.config_io import load_yaml_model
from qtm_live.errors import ConfigError, InputFileError
from qtm_live.markerset import MarkerSet, triangle_angles_deg
from qtm_live.triangle_frame import waist_frame

FORMAT = "qtm-live-calibration/1"
PELVIS = ("SPINE", "LWAIST", "RWAIST")
# Markers that move with the pelvis closely enough to fix its rotation when a corner is hidden.
# (The hip markers ride on the thighs, which swing: not in it.)
_PELVIS_TEMPLATE = PELVIS + ("STOM", "CHST", "LSHO", "RSHO")
_TRUNK_WEIGHT = 0.1  # the pelvis corners weigh 1: the fit goes through them
INTERPOLATE_S = 0.05  # a corner hidden this briefly is interpolated between its neighbours
# Static: the markers hardly move relative to the pelvis. The measure is the RMS motion of the
# marker at this percentile (the trunk of a walk can be stiff, its limbs are not): 128 mm on the
# real gait trial in ../shared, 3 mm on one of its frames held still with 0.5 mm jitter.
MOTION_PERCENTILE = 75.0
STATIC_MOTION_MM = 10.0
MAX_FRAMES = 3000  # a longer trial is subsampled: the statistics need no more


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MarkerCalibration(_Strict):
    name: str
    # measured in the trial, or assumed: mirrored from its left/right partner, or placed from
    # the marker set's T-pose scaled to the subject (lengths to it are then a guess)
    placed: Literal["measured", "mirrored", "markerset"] = "measured"
    mirror_of: str | None = None
    frames: int = 0  # frames of the trial that saw it
    body_mm: tuple[float, float, float]  # mean position in the pelvis body frame
    body_sd_mm: tuple[float, float, float] | None = None  # None: variation not measured


class DistanceStat(_Strict):
    a: str
    b: str
    mean_mm: float
    sd_mm: float | None = None  # None: not measured (static trial, assumed marker)


class AngleStat(_Strict):
    at: str  # the vertex
    p: str
    q: str
    mean_deg: float
    sd_deg: float | None = None


class SubjectCalibration(_Strict):
    """One subject's body geometry; `qtm-live calibrate --save-calibration` writes it."""

    format: Literal["qtm-live-calibration/1"] = FORMAT
    markerset: str
    source: str
    frames: int
    rate: float
    static: bool
    motion_mm: float  # RMS motion relative to the pelvis of the 75th-percentile marker
    scale: float  # subject size / marker-set size (median ratio of measured bone lengths)
    pelvis_assembled: bool = False  # no frame had the whole pelvis
    markers: list[MarkerCalibration]
    distances: list[DistanceStat]
    angles: list[AngleStat]

    # -- views in marker-set order ------------------------------------------------------------
    @cached_property
    def names(self) -> list[str]:
        return [m.name for m in self.markers]

    @cached_property
    def index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.names)}

    @property
    def measured(self) -> list[str]:
        return [m.name for m in self.markers if m.placed == "measured"]

    @property
    def assumed(self) -> list[str]:
        return [m.name for m in self.markers if m.placed != "measured"]

    @cached_property
    def guessed(self) -> np.ndarray:
        """(M,) bool: placed from the marker set's T-pose (not measured, not mirrored): lengths
        to such a marker are the marker set's, not the subject's."""
        return np.array([m.placed == "markerset" for m in self.markers])

    @cached_property
    def body_positions(self) -> np.ndarray:
        """(M, 3) mean positions in the pelvis body frame (mm)."""
        return np.array([m.body_mm for m in self.markers], dtype=np.float64)

    @cached_property
    def body_sd(self) -> np.ndarray:
        """(M, 3) SDs of the body-frame positions, NaN where not measured."""
        return np.array([m.body_sd_mm or (np.nan,) * 3 for m in self.markers], dtype=np.float64)

    @cached_property
    def distance_mean(self) -> np.ndarray:
        """(M, M) mean distances (mm), symmetric, NaN on the diagonal."""
        return self._pair_matrix(lambda d: d.mean_mm)

    @cached_property
    def distance_sd(self) -> np.ndarray:
        """(M, M) distance SDs (mm), NaN where the variation was not measured."""
        return self._pair_matrix(lambda d: np.nan if d.sd_mm is None else d.sd_mm)

    def _pair_matrix(self, value) -> np.ndarray:
        n = len(self.markers)
        out = np.full((n, n), np.nan)
        for d in self.distances:
            i, j = self.index[d.a], self.index[d.b]
            out[i, j] = out[j, i] = value(d)
        return out

    @cached_property
    def _angles(self) -> dict[tuple[str, str, str], AngleStat]:
        out = {}
        for a in self.angles:
            out[(a.at, a.p, a.q)] = out[(a.at, a.q, a.p)] = a
        return out

    def angle(self, at: str, p: str, q: str) -> AngleStat | None:
        """The angle at `at` in triangle (at, p, q), if it is one of the marker set's."""
        return self._angles.get((at, p, q))

    def plane(self, name: str) -> tuple[float, float | None]:
        """Signed distance (mm) of a marker from the pelvis plane, on the side of
        cross(LWAIST - SPINE, RWAIST - SPINE) (the body frame's -z), and its SD (None: unknown)."""
        m = self.markers[self.index[name]]
        return -m.body_mm[2], None if m.body_sd_mm is None else m.body_sd_mm[2]

    def check_markerset(self, ms: MarkerSet, where: str = "") -> None:
        """The calibration must be of this marker set, with its markers in its order."""
        if self.markerset != ms.name or self.names != list(ms.labels):
            raise ConfigError(
                f"{where or self.source}: calibration is of marker set {self.markerset!r} "
                f"({len(self.names)} markers), not {ms.name!r} ({ms.n_markers})"
            )

    # -- files --------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        text = yaml.safe_dump(
            self.model_dump(mode="json"), sort_keys=False, width=120, default_flow_style=None
        )
        try:
            Path(path).write_text(_HEADER + text, encoding="utf-8")
        except OSError as exc:
            raise InputFileError(f"{path}: cannot write ({exc.strerror or exc})") from None

    @classmethod
    def load(cls, path: str | Path) -> SubjectCalibration:
        return load_yaml_model(path, cls)


_HEADER = (
    "# qtm-live subject calibration (qtm_live/calibration.py). Positions in mm in the pelvis body\n"
    "# frame (origin at the waist midpoint, +y to LWAIST, +z the pelvis plane's normal); an SD of\n"
    "# null was not measured (static trial or assumed marker): the stages use their defaults.\n"
)


@dataclass(frozen=True)
class Calibration:
    """What the stages get: the subject's geometry and, from a trial, the trial itself in
    marker-set order with assumed markers and hidden pelvis corners filled in (for fine-tuning)."""

    subject: SubjectCalibration
    trial: Recording | None = None

    @property
    def static(self) -> bool:
        return self.subject.static

    def summary(self) -> str | None:
        """One line for the user saying what was assumed, or None when nothing was."""
        sc = self.subject
        parts = []
        if sc.assumed:
            how = [
                f"{m.name} mirrored from {m.mirror_of}"
                for m in sc.markers
                if m.placed == "mirrored"
            ]
            guessed = [m.name for m in sc.markers if m.placed == "markerset"]
            if guessed:
                how.append(
                    f"{', '.join(guessed)} from the marker set, scaled to the subject (x{sc.scale:.2f})"
                )
            parts.append(f"{', '.join(sc.assumed)} missing; " + ", ".join(how))
        if sc.pelvis_assembled:
            parts.append(
                "no frame shows SPINE, LWAIST and RWAIST together; the pelvis triangle "
                "assembled from its pairs across frames"
            )
        if sc.static:
            parts.append(
                f"static trial (markers move {sc.motion_mm:.1f} mm relative to the pelvis): "
                "its lengths and positions used, their variation taken from the defaults, no fine-tuning"
            )
        return f"calibration {sc.source}: " + "; ".join(parts) if parts else None


# -- building from a trial ------------------------------------------------------------------------
def from_trial(rec: Recording, ms: MarkerSet, source: str = "") -> Calibration:
    """The calibration of a labelled trial (labels matched to the marker set ignoring case)."""
    source = source or rec.source or "(recording)"
    idx = {lab.strip().upper(): i for i, lab in enumerate(rec.labels)}
    cols = {m: idx.get(name.upper()) for m, name in enumerate(ms.labels)}
    found = [
        m for m, c in cols.items() if c is not None and np.isfinite(rec.positions[:, c, 0]).any()
    ]
    if len(found) < 3:
        raise InputFileError(
            f"calibration {source}: has {len(found)} of the {ms.n_markers} marker-set labels "
            f"({', '.join(ms.labels[:4])}, ...) with data; a labelled trial is needed"
        )
    step = max(1, -(-rec.n_frames // MAX_FRAMES))
    n_f = len(range(0, rec.n_frames, step))
    pos = np.full((n_f, ms.n_markers, 3), np.nan)
    for m in found:
        pos[:, m] = rec.positions[::step, cols[m]]
    measured = np.zeros(ms.n_markers, bool)
    measured[found] = True
    scale = _subject_scale(pos, ms)
    pelvis, assembled = _assemble_pelvis(pos, measured, ms, scale, rec.rate / step)
    if not np.isfinite(pelvis[..., 0]).all(axis=1).any():
        raise InputFileError(
            f"calibration {source}: no frame shows enough of the pelvis (two of SPINE, LWAIST, "
            "RWAIST and the trunk) to place the body"
        )
    body = waist_frame(pelvis[:, 0], pelvis[:, 1], pelvis[:, 2])
    filled, how = _assume_missing(pos, measured, pelvis, body, ms, scale)
    sc = _statistics(filled, measured, how, body, ms, scale, assembled, rec.rate / step, source)
    trial_pos = filled.copy()
    ip = [ms.index[n] for n in PELVIS]
    trial_pos[:, ip] = np.where(np.isnan(trial_pos[:, ip]), pelvis, trial_pos[:, ip])
    trial = Recording(
        labels=list(ms.labels),
        rate=rec.rate / step,
        positions=trial_pos.astype(np.float32),
        residuals=np.where(np.isnan(trial_pos[..., 0]), -1.0, 0.5).astype(np.float32),
        first_frame=rec.first_frame,
        source=source,
    )
    return Calibration(sc, trial)


def _subject_scale(pos: np.ndarray, ms: MarkerSet) -> float:
    """Subject size over marker-set size: the median ratio of measured bone lengths."""
    t = ms.tpose_array
    ratios = []
    for a, b in ms.bone_indices:
        d = np.linalg.norm(pos[:, a] - pos[:, b], axis=-1)
        d = d[np.isfinite(d)]
        if d.size:
            ratios.append(float(np.mean(d)) / float(np.linalg.norm(t[a] - t[b])))
    return float(np.median(ratios)) if ratios else 1.0


def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations R (F, 3, 3) and translations t (F, 3) minimising sum_k w |R src_k + t - dst_k|^2
    per frame: src (K, 3) or (F, K, 3), dst (F, K, 3), weights w (F, K) (0 where a point is
    missing; its dst may then be NaN). One batched SVD for every frame."""
    w = w / w.sum(axis=-1, keepdims=True)
    src = np.broadcast_to(src, dst.shape)
    dst = np.where(w[..., None] > 0, dst, 0.0)
    cs = np.einsum("fk,fkj->fj", w, src)
    cd = np.einsum("fk,fkj->fj", w, dst)
    h = np.einsum("fk,fki,fkj->fij", w, src - cs[:, None], dst - cd[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    d[d == 0] = 1.0
    fix = np.ones((len(d), 3))
    fix[:, 2] = d
    r = np.swapaxes(vt, 1, 2) @ (fix[:, :, None] * np.swapaxes(u, 1, 2))
    return r, cd - np.einsum("fij,fj->fi", r, cs)


def _assemble_pelvis(
    pos: np.ndarray, measured: np.ndarray, ms: MarkerSet, scale: float, rate: float
) -> tuple[np.ndarray, bool]:
    """(F, 3, 3) SPINE, LWAIST, RWAIST per frame, hidden corners filled (interpolated across
    gaps up to INTERPOLATE_S, else by a rigid fit of the pelvis-and-trunk template where the
    frame shows enough of it); and whether no frame had the whole pelvis. Frames that show all
    three are returned as they are."""
    ip = [ms.index[n] for n in PELVIS]
    pel = pos[:, ip].copy()
    seen = np.isfinite(pel[..., 0])
    whole = seen.all(axis=1)
    if whole.all():
        return pel, False
    names = [n for n in _PELVIS_TEMPLATE if n in ms.index]
    it = [ms.index[n] for n in names]
    w = np.array([1.0 if n in PELVIS else _TRUNK_WEIGHT for n in names])
    pts = pos[:, it]
    vis = np.isfinite(pts[..., 0])
    n_pel = vis[:, :3].sum(axis=1)
    # Enough to fix the pelvis: two corners and a third point (or three corners).
    usable = (n_pel >= 2) & (vis.sum(axis=1) >= 3)
    # Template in the T-pose frame, scaled; measured markers then refitted to the data.
    template = ms.tpose_array[it] * scale
    weight = np.where(vis, w, 0.0)[usable]
    dst, use = pts[usable], vis[usable]
    for _ in range(8):
        r, t = _kabsch(template, dst, weight)
        local = np.einsum("fji,fkj->fki", r, dst - t[:, None])  # into template coordinates
        cnt = use.sum(axis=0)
        got = (cnt > 0) & measured[it]
        new = template.copy()
        new[got] = np.where(use[..., None], local, 0.0).sum(axis=0)[got] / cnt[got, None]
        done = np.abs(new - template).max() < 0.01
        template = new
        if done:
            break
    r, t = _kabsch(template, dst, weight)
    fitted = np.einsum("fij,kj->fki", r, template[:3]) + t[:, None]
    pel[usable] = np.where(seen[usable][..., None], pel[usable], fitted)
    gap = max(1, round(INTERPOLATE_S * rate))
    for j in range(3):
        pel[:, j] = _interpolate_short_gaps(pos[:, ip[j]], pel[:, j], gap)
    return pel, not whole.any()


def _interpolate_short_gaps(seen: np.ndarray, fallback: np.ndarray, max_gap: int) -> np.ndarray:
    """`seen` (F, 3) with gaps of at most `max_gap` frames linearly interpolated; longer gaps
    and the ends take `fallback`."""
    out = np.where(np.isnan(seen), fallback, seen)
    ok = np.flatnonzero(np.isfinite(seen[:, 0]))
    for a, b in pairwise(ok):
        if 1 < b - a <= max_gap + 1:
            w = (np.arange(a + 1, b) - a)[:, None] / (b - a)
            out[a + 1 : b] = seen[a] * (1 - w) + seen[b] * w
    return out


def _depths(ms: MarkerSet) -> dict[int, int]:
    """Bone-graph distance of every marker from SPINE (chain parents are one step closer)."""
    nb: dict[int, list[int]] = {i: [] for i in range(ms.n_markers)}
    for a, b in ms.bone_indices:
        nb[a].append(b)
        nb[b].append(a)
    start = ms.index.get("SPINE", 0)
    depth = {start: 0}
    queue = deque([start])
    while queue:
        a = queue.popleft()
        for b in nb[a]:
            if b not in depth:
                depth[b] = depth[a] + 1
                queue.append(b)
    return depth


def _partner(ms: MarkerSet, m: int) -> int | None:
    name = ms.labels[m]
    side = ms.markers[m].side
    if side == "centre" or name[:1] not in ("L", "R"):
        return None
    other = ("R" if name[0] == "L" else "L") + name[1:]
    return ms.index.get(other)


def _assume_missing(
    pos: np.ndarray,
    measured: np.ndarray,
    pelvis: np.ndarray,
    body: np.ndarray,
    ms: MarkerSet,
    scale: float,
) -> tuple[np.ndarray, dict[int, str]]:
    """Positions with every unmeasured marker filled in, frame by frame, and how each was
    ("mirror:<partner>" or "markerset"; a pelvis corner never measured is the assembled
    pelvis's, from the template fit)."""
    filled = pos.copy()
    how: dict[int, str] = {}
    for j, name in enumerate(PELVIS):
        m = ms.index[name]
        if not measured[m]:
            filled[:, m] = pelvis[:, j]
            how[m] = "markerset"
    rot, trans = body[:, :3, :3], body[:, :3, 3]
    local = np.einsum("fij,fmj->fmi", rot, filled) + trans[:, None]  # world -> body
    depth = _depths(ms)
    nb: dict[int, set[int]] = {i: set() for i in range(ms.n_markers)}
    for a, b in ms.bone_indices:
        nb[a].add(b)
        nb[b].add(a)
    seg_of = {i: m.segment for i, m in enumerate(ms.markers)}
    tb = _tpose_body(ms)
    have = measured.copy()
    have[list(how)] = True
    # placed per side by labs (along_mm): its partner's place says nothing of its own
    per_side = [mk.along_mm is not None for mk in ms.markers]
    for m in sorted(
        set(np.flatnonzero(~measured).tolist()) - set(how), key=lambda i: depth.get(i, 99)
    ):
        m = int(m)
        parent = min((b for b in nb[m] if have[b]), key=lambda b: depth.get(b, 99), default=None)
        # mirrored from a measured place: past a parent guessed per side (an ankle under a
        # tibia marker never seen hangs from the knee)
        while parent is not None and per_side[parent] and not measured[parent]:
            parent = min(
                (b for b in nb[parent] if have[b] and depth.get(b, 99) < depth.get(parent, 99)),
                key=lambda b: depth.get(b, 99),
                default=None,
            )
        mate = _partner(ms, m)
        pp = (
            None
            if (mate is None or parent is None)
            else (_partner(ms, parent) if ms.markers[parent].side != "centre" else parent)
        )
        if mate is not None and measured[mate] and pp is not None and have[pp] and not per_side[m]:
            off = local[:, mate] - local[:, pp]
            off[:, 1] *= -1.0  # across the midplane (body y)
            local[:, m] = local[:, parent] + off
            how[m] = f"mirror:{ms.labels[mate]}"
        else:
            anchors = sorted(
                (nb[m] | {i for i, s in seg_of.items() if s == seg_of[m] and i != m})
                & set(np.flatnonzero(have))
            )
            if not anchors:
                anchors = [ms.index[n] for n in PELVIS]
            mean_a = np.nanmean(local[:, anchors], axis=0)
            target = _tpose_placement(tb, m, anchors, mean_a, scale)
            local[:, m] = target
            a_pts = local[:, anchors]
            ok = np.isfinite(a_pts[..., 0])
            fit = (
                ok.sum(axis=1) >= 3
            )  # frames where the anchors carry it, else rigid with the pelvis
            if fit.any():
                r, t = _kabsch(mean_a, a_pts[fit], ok[fit].astype(float))
                local[fit, m] = np.einsum("fij,j->fi", r, target) + t
            how[m] = "markerset"
        back = np.einsum("fji,fj->fi", rot, local[:, m] - trans)  # body -> world: R^T (p - t)
        filled[:, m] = back
        have[m] = True
    return filled, how


def _tpose_placement(
    tb: np.ndarray, m: int, anchors: list[int], mean_a: np.ndarray, scale: float
) -> np.ndarray:
    """Body-frame position of marker m from the scaled T-pose `tb`, placed on the subject's mean
    anchor positions: a rigid fit of the T-pose anchors (nearest weigh most) when there are
    three, else the T-pose offsets from each anchor, averaged."""
    src = scale * tb[anchors]
    if len(anchors) >= 3:
        w = 1.0 / np.maximum(np.sum((src - scale * tb[m]) ** 2, axis=1), 1.0)
        r, t = _kabsch(src, mean_a[None], w[None])
        return r[0] @ (scale * tb[m]) + t[0]
    return np.mean(mean_a + scale * (tb[m] - tb[anchors]), axis=0)


def _tpose_body(ms: MarkerSet) -> np.ndarray:
    """(M, 3) the marker set's T-pose in its own pelvis body frame."""
    t = ms.tpose_array
    ip = [ms.index[n] for n in PELVIS]
    b = waist_frame(t[ip[0]], t[ip[1]], t[ip[2]])
    return t @ b[:3, :3].T + b[:3, 3]


def _statistics(
    filled: np.ndarray,
    measured: np.ndarray,
    how: dict[int, str],
    body: np.ndarray,
    ms: MarkerSet,
    scale: float,
    assembled: bool,
    rate: float,
    source: str,
) -> SubjectCalibration:
    from qtm_live.geometry.take import nan_mean_std

    local = np.einsum("fij,fmj->fmi", body[:, :3, :3], filled) + body[:, None, :3, 3]
    centre = np.nanmean(local, axis=0)
    dev = np.sqrt(np.nanmean(np.sum((local - centre) ** 2, axis=-1), axis=0))
    motion = float(np.nanpercentile(dev[measured], MOTION_PERCENTILE)) if measured.any() else 0.0
    n_frames = filled.shape[0]
    static = bool(n_frames < 2 or motion < STATIC_MOTION_MM)
    varied = not static
    labels = ms.labels
    seen = np.isfinite(filled[..., 0])
    markers = []
    for m, name in enumerate(labels):
        sd = np.nanstd(local[:, m], axis=0)
        placed = "measured" if measured[m] else how[m].split(":")[0].replace("mirror", "mirrored")
        markers.append(
            MarkerCalibration(
                name=name,
                placed=placed,
                mirror_of=how[m].split(":")[1] if placed == "mirrored" else None,
                frames=int(seen[:, m].sum()) if measured[m] else 0,
                body_mm=tuple(_r(v) for v in centre[m]),
                body_sd_mm=tuple(_r(v) for v in sd) if varied and measured[m] else None,
            )
        )
    distances = []
    for a, b in combinations(range(ms.n_markers), 2):
        d = np.linalg.norm(filled[:, a] - filled[:, b], axis=-1)
        mean, sd, n = nan_mean_std(d)
        if n == 0:  # both assumed from frames that never meet: the T-pose, scaled
            mean = float(np.linalg.norm(ms.tpose_array[a] - ms.tpose_array[b])) * scale
        known = varied and measured[a] and measured[b] and n > 1
        distances.append(
            DistanceStat(
                a=labels[a], b=labels[b], mean_mm=_r(mean), sd_mm=_r(sd) if known else None
            )
        )
    angles = []
    for tri in ms.triangles:
        ix = [ms.index[n] for n in tri]
        ang = triangle_angles_deg(filled[:, ix[0]], filled[:, ix[1]], filled[:, ix[2]])
        ok = np.isfinite(ang[:, 0])
        if ok.any():
            mean, sd = ang[ok].mean(axis=0), ang[ok].std(axis=0)
        else:  # the triangle never whole in a frame: from its mean side lengths
            mean, sd = _angles_from_sides(filled, ix), np.full(3, np.nan)
        known = varied and all(measured[i] for i in ix) and ok.sum() > 1
        for k in range(3):
            at, p, q = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            angles.append(
                AngleStat(
                    at=at, p=p, q=q, mean_deg=_r(mean[k]), sd_deg=_r(sd[k]) if known else None
                )
            )
    return SubjectCalibration(
        markerset=ms.name,
        source=source,
        frames=n_frames,
        rate=float(rate),
        static=bool(static),
        motion_mm=_r(motion),
        scale=_r(scale),
        pelvis_assembled=assembled,
        markers=markers,
        distances=distances,
        angles=angles,
    )


def _r(v) -> float:
    """Stored to 1e-5 mm (or degree): readable, and far below the float32 trial's own precision."""
    return round(float(v), 5)


def _angles_from_sides(pos: np.ndarray, ix: list[int]) -> np.ndarray:
    """Angles (deg) at the three corners from the mean side lengths (law of cosines)."""

    def side(i, j):
        return float(np.nanmean(np.linalg.norm(pos[:, ix[i]] - pos[:, ix[j]], axis=-1)))

    a, b, c = side(1, 2), side(0, 2), side(0, 1)  # opposite corners 0, 1, 2
    out = []
    for opp, s1, s2 in ((a, b, c), (b, a, c), (c, a, b)):
        out.append(
            np.degrees(np.arccos(np.clip((s1 * s1 + s2 * s2 - opp * opp) / (2 * s1 * s2), -1, 1)))
        )
    return np.array(out)


# -- files ----------------------------------------------------------------------------------------
def load_calibration(path: str | Path, ms: MarkerSet) -> Calibration:
    """A labelled trial (.c3d) or a saved calibration (.yaml / .yml) for marker set `ms`."""
    p = Path(path)
    if p.suffix.lower() in (".yaml", ".yml"):
        sc = SubjectCalibration.load(p)
        sc.check_markerset(ms, str(p))
        return Calibration(sc, None)
    if not p.exists():
        raise InputFileError(f"{p}: no such file")
    return from_trial(read_c3d(p), ms, source=str(p))


def as_calibration(value: Calibration | Recording | None, ms: MarkerSet) -> Calibration | None:
    """A Calibration from what a caller holds: itself, or a labelled trial Recording."""
    if value is None or isinstance(value, Calibration):
        return value
    if isinstance(value, Recording):
        return from_trial(value, ms)
    raise TypeError(
        f"calibration must be a Calibration or a labelled Recording, not {type(value).__name__}"
    )
