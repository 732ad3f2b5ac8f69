"""The pelvis tracker: finds the pelvis, keeps its identity through tracklet breaks, decides sides.

Per frame (usable points only):
1. the window takes the frame;
2. with an identity, each of SPINE/LWAIST/RWAIST is looked up by its key (stitched track id or
   trajectory id); a point that jumped too far or breaks the triangle's lengths is dropped;
3. missing markers are predicted from the motion of the visible ones (two visible: the rigid
   motion of their segment; one: its translation; none: the median motion of the keyed points
   around the pelvis) and re-acquired when a new point appears where one is predicted with the
   right lengths to the others: this is how identity survives a tracklet break with no stitching;
4. whenever fewer than three are measured, candidate triangles are searched (algorithms 4 and 5,
   then the template gate); a candidate that extends the tracked markers completes them, and with
   nothing tracked the best candidate starts a new identity, its sides from the translation
   (algorithm 6) from the last pelvis seen, the template/chirality test and the travel direction;
5. with three measured, the side evidence keeps accumulating, and swaps the waists if it turns.

States: `searching` (no identity yet, or forgotten), `found` (identity held and a pelvis marker
measured, or coasting on predicted positions up to `coast_frames`), `lost` (identity held, none
measured for longer; the positions stay as last carried, for the labeller).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from qtm_live.pelvis import side
from qtm_live.pelvis.candidates import Triangle, find_triangles
from qtm_live.pelvis.evidence import SideEvidence
from qtm_live.pelvis.majority_axis import majority_axis_ok
from qtm_live.pelvis.reference import PelvisReference, cross3, triangle_axes
from qtm_live.pelvis.tolerances import Tolerances
from qtm_live.pelvis.window import PointWindow

SPINE, LEFT, RIGHT = 0, 1, 2


@dataclass(frozen=True)
class TrackerConfig:
    window_frames: int = 20
    min_common_frames: int = 10
    coast_frames: int = 50
    forget_frames: int = 500
    max_speed_mm_s: float = 4000.0
    rate: float = 100.0
    reacquire_mm: float = 40.0
    reacquire_tight_mm: float = 8.0
    probation_frames: int = 3
    template_cap_mm: float = 120.0
    template_gate_mm: float = 80.0
    template_strong_mm: float = 40.0
    template_scale_mm: float = 20.0
    translation_scale_mm: float = 30.0
    translation_max_gap_frames: int = 100
    travel_min_speed_mm_s: float = 400.0
    travel_weight: float = 0.3
    side_every: int = 2
    use_majority_axis: bool = True
    majority_axis_max_points: int = 25
    size_range: tuple[float, float] = (1.0, 1.0)
    decoy_margin_mm: float = 5.0
    anchor_fit_mm: float = 15.0
    anchor_rigid_sd_mm: float = 15.0
    max_slots: int = 256


@dataclass
class PelvisResult:
    """What the tracker says about the newest frame."""

    state: str
    points: tuple[int, int, int]  # indices into the frame's usable-point arrays, -1 if absent
    keys: tuple[int, int, int]
    positions: np.ndarray | None  # (3, 3) float64 spine, left, right (measured or carried)
    measured: int
    age_frames: int  # frames since a pelvis marker was last measured
    side_confidence: float
    side_evidence: str


class PelvisTracker:
    def __init__(self, ref: PelvisReference, tol: Tolerances, cfg: TrackerConfig):
        self.ref, self.tol, self.cfg = ref, tol, cfg
        self.reset()

    def reset(self) -> None:
        self.window = PointWindow(self.cfg.window_frames, self.cfg.max_slots)
        self.keys = np.full(3, -1, np.int64)
        self.est: np.ndarray | None = None  # (3, 3)
        self.seen_t = np.full(3, -(10**9), np.int64)  # frame each marker was last measured
        self.evidence = SideEvidence()
        self.has_identity = False
        self.last_full: np.ndarray | None = None  # (3, 3) last frame all three were measured
        self.last_full_t = -(10**9)
        self.bad_template = 0
        self.size = 1.0
        self.lengths: np.ndarray | None = None  # the tracked triangle's own side lengths
        self.probation = np.zeros(3, np.int64)  # frames a re-acquired point has been on probation
        self.banned: dict[int, int] = {}  # keys shown not to be pelvis markers, until frame
        self.centres: deque[np.ndarray] = deque(maxlen=11)
        self.spin = np.zeros(3)
        self.anchor: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._rigid_keys: np.ndarray | None = None
        self._rigid_w = np.zeros(0)
        self._anchor_w = np.zeros(0)
        self._anchor_t = -(10**9)
        self._prev_axes: np.ndarray | None = None
        self._prev_axes_t = -(10**9)
        self.t = -1

    # -- helpers --------------------------------------------------------------------------
    def _dt(self) -> float:
        return 1.0 / self.cfg.rate

    def _len_check(self, i: int, j: int, d: float, strict: bool) -> bool:
        """Whether d is a plausible length between pelvis markers i and j: against the tracked
        triangle's own lengths once learned (a rigid body: within 2.5 SD tolerances), else
        against the reference (within the side tolerance, twice that when not strict)."""
        k = {(0, 1): 0, (0, 2): 1, (1, 2): 2}[(min(i, j), max(i, j))]
        if self.lengths is not None:
            return abs(d - self.lengths[k]) < 2.5 * self.tol.sd_distance_mm
        return abs(d - self._ref_len(i, j)) < (1.0 if strict else 2.0) * self.tol.side_mm

    def _learn_lengths(self, full: np.ndarray) -> None:
        d = np.array([np.linalg.norm(full[0] - full[1]), np.linalg.norm(full[0] - full[2]), np.linalg.norm(full[1] - full[2])])
        self.lengths = d if self.lengths is None else 0.9 * self.lengths + 0.1 * d

    def _ref_len(self, i: int, j: int) -> float:
        r = self.ref
        table = {(0, 1): r.d_spine_left, (0, 2): r.d_spine_right, (1, 2): r.d_waists}
        return table[(min(i, j), max(i, j))] * self.size

    def _neighbours(self, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions before and now of the keyed points seen in both of the last two frames
        near the pelvis (hips, trunk, thighs): they carry the pelvis while it is hidden."""
        w = self.window
        if w.filled < 2:
            return np.zeros((0, 3)), np.zeros((0, 3))
        now, before = w.pos[w.row], w.pos[w.row_at(1)]
        both = np.isfinite(now[:, 0]) & np.isfinite(before[:, 0])
        d = np.linalg.norm(before - centre, axis=1)
        near = both & (d < 450.0 * self.ref.scale)
        near[self._pelvis_slots()] = False
        return before[near].astype(np.float64), now[near].astype(np.float64)

    def _pelvis_slots(self) -> list[int]:
        return [self.window.slot_of[int(k)] for k in self.keys if k >= 0 and int(k) in self.window.slot_of]

    def _learn_spin(self, full: np.ndarray) -> None:
        """Angular velocity (rotation vector per frame, smoothed) from consecutive frames with
        all three pelvis markers measured: the prior for the rotation nobody can see."""
        axes = triangle_axes(full[0], full[1], full[2])
        if self._prev_axes is not None and self._prev_axes_t == self.t - 1:
            rv = _rotvec(axes @ self._prev_axes.T)
            self.spin = 0.7 * self.spin + 0.3 * rv
        self._prev_axes, self._prev_axes_t = axes, self.t

    def _store_anchor(self, full: np.ndarray) -> None:
        """At a frame with all three measured, remember the points that move rigidly with the
        pelvis (their distances to the three pelvis markers steady over the window): while some
        pelvis markers are hidden, their motion since then (not since the previous frame, so
        errors do not add up) fixes what the visible markers cannot. Points that merely travel
        with the body (noise riding along, swinging limbs) are not rigid and are left out."""
        w = self.window
        now = w.pos[w.row]
        if self.t % 5 == 0 or self._rigid_keys is None:
            near = np.isfinite(now[:, 0]) & (np.linalg.norm(now - full.mean(axis=0), axis=1) < 450.0 * self.ref.scale)
            pel = self._pelvis_slots()
            near[pel] = False
            sl = np.flatnonzero(near)
            keys = np.zeros(0, np.int64)
            sds = np.zeros(0)
            if len(sl) and len(pel) == 3:
                hist = w.ordered(np.concatenate([np.array(pel), sl])).astype(np.float64)  # (F, 3 + m, 3)
                d = np.linalg.norm(hist[:, 3:, None, :] - hist[:, None, :3, :], axis=-1)  # (F, m, 3)
                seen = np.isfinite(d).all(axis=2)
                cnt = seen.sum(axis=0)
                with np.errstate(invalid="ignore"):
                    sd = np.nanstd(np.where(seen[..., None], d, np.nan), axis=0).max(axis=1)
                rigid = (cnt >= self.cfg.min_common_frames) & (sd < self.cfg.anchor_rigid_sd_mm * self.ref.scale)
                # Too few rigid ones (a turn bends every joint): all of them, the fit's residual
                # test then keeps those that moved together.
                pick = rigid if rigid.sum() >= 3 else np.ones(len(sl), bool)
                keys = w.slot_key[sl[pick]].copy()
                sds = np.nan_to_num(sd[pick], nan=50.0)
            self._rigid_keys = keys
            # The steadier a point was, the more it says about the pelvis (weights ~ 1 / sd^2).
            self._rigid_w = 1.0 / (sds + 2.0 * self.ref.scale) ** 2
        keys = self._rigid_keys
        slots = np.array([w.slot_of.get(int(k), -1) for k in keys], np.int64)
        ok = slots >= 0
        pos = now[np.maximum(slots, 0)].astype(np.float64) if len(slots) else np.zeros((0, 3))
        ok &= np.isfinite(pos[:, 0]) if len(slots) else ok
        self.anchor = (full.copy(), keys[ok], pos[ok])
        self._anchor_w = self._rigid_w[ok]

    def _anchor_pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Anchor positions, current positions and weights of the anchor's points seen now."""
        if self.anchor is None:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        _, keys, before = self.anchor
        w = self.window
        now = w.pos[w.row]
        slots = np.array([w.slot_of.get(int(k), -1) for k in keys], np.int64)
        ok = slots >= 0
        if ok.any():
            cur = now[np.maximum(slots, 0)].astype(np.float64)
            ok &= np.isfinite(cur[:, 0])
        else:
            cur = np.zeros((len(keys), 3))
        return before[ok], cur[ok], self._anchor_w[ok]

    def _predict_from_anchor(self, meas: list[np.ndarray | None], vis: list[int]) -> np.ndarray | None:
        """The anchor triangle moved onto the visible markers, the rest of its motion from the
        surrounding points (robust rigid fit); None when too few surrounding points remain."""
        if self.anchor is None or self.t - self._anchor_t > self.cfg.coast_frames:
            return None
        tri0 = self.anchor[0]
        nb0, nb1, nbw = self._anchor_pairs()
        if len(vis) == 2:
            a, b = vis
            if len(nb0) < 3:
                return None
            rot = _min_rotation(tri0[b] - tri0[a], meas[b] - meas[a])
            m0, m1 = 0.5 * (tri0[a] + tri0[b]), 0.5 * (meas[a] + meas[b])
            tri = (tri0 - m0) @ rot.T + m1
            nb = (nb0 - m0) @ rot.T + m1
            axis = meas[b] - meas[a]
            axis = axis / (np.linalg.norm(axis) + 1e-12)
            keep = np.ones(len(nb), bool)
            phi = 0.0
            for _ in range(2):  # fit, drop the points that moved on their own, refit
                u = nb[keep] - m1
                v = nb1[keep] - m1
                u -= np.outer(u @ axis, axis)
                v -= np.outer(v @ axis, axis)
                wk = nbw[keep]
                phi = float(np.arctan2(np.sum(wk * (cross3(u, v) @ axis)), np.sum(wk * np.sum(u * v, axis=1))))
                r = _rotmat(axis * phi)
                res = np.linalg.norm((nb - m1) @ r.T + m1 - nb1, axis=1)
                keep = res < self.cfg.anchor_fit_mm * self.ref.scale
                if keep.sum() < 3:
                    return None  # the points around move on their own: no better than the spin prior
            r = _rotmat(axis * phi)
            return (tri - m1) @ r.T + m1
        src = nb0
        dst = nb1
        wts = nbw / max(float(nbw.max()), 1e-12) if len(nbw) else nbw
        if len(vis) == 1:
            src = np.concatenate([tri0[vis], nb0])
            dst = np.concatenate([meas[vis[0]][None], nb1])
            wts = np.concatenate([[10.0], wts])
        if len(src) < 3:
            return None
        fit = _kabsch(src, dst, wts)
        if fit is None:
            return None
        rot, tr = fit
        res = np.linalg.norm(src @ rot.T + tr - dst, axis=1)
        keep = res < self.cfg.anchor_fit_mm * self.ref.scale
        if len(vis) == 1:
            keep[0] = True
        if keep.sum() < 3:
            return None
        if keep.sum() < len(keep):
            fit = _kabsch(src[keep], dst[keep], wts[keep])
            if fit is None:
                return None
            rot, tr = fit
            res = np.linalg.norm(src[keep] @ rot.T + tr - dst[keep], axis=1)
            if res.max() > self.cfg.anchor_fit_mm * self.ref.scale:
                return None
        out = tri0 @ rot.T + tr
        if len(vis) == 1:
            out += meas[vis[0]] - out[vis[0]]
        return out

    def _predict(self, meas: list[np.ndarray | None], learn: bool = True) -> np.ndarray:
        """Positions of all three from the measured ones: from the anchor frame and the points
        around the pelvis when enough of them are seen, else the previous estimate turned by the
        last angular velocity (a decaying constant-spin prior) and then moved the least that puts
        it on the visible markers (none visible: the median motion of the points around it)."""
        prev = self.est
        vis = [i for i in range(3) if meas[i] is not None]
        if len(vis) == 3:
            full = np.array(meas, dtype=np.float64)
            if learn:  # not from a triangle holding a point still on probation
                self._learn_spin(full)
                self._learn_lengths(full)
                self._store_anchor(full)
                self._anchor_t = self.t
            return full
        self.spin *= 0.99
        out = self._predict_from_anchor(meas, vis)
        if out is None:
            c = prev.mean(axis=0)
            out = (prev - c) @ _rotmat(self.spin).T + c
            if len(vis) == 2:
                a, b = vis
                rot = _min_rotation(out[b] - out[a], meas[b] - meas[a])
                m0, m1 = 0.5 * (out[a] + out[b]), 0.5 * (meas[a] + meas[b])
                out = (out - m0) @ rot.T + m1
            elif len(vis) == 1:
                out = out + (meas[vis[0]] - out[vis[0]])
            else:
                nb_before, nb_now = self._neighbours(c)
                if len(nb_now):
                    out = out + np.median(nb_now - nb_before, axis=0)
        for i in vis:
            out[i] = meas[i]
        return out

    # -- the step -------------------------------------------------------------------------
    def step(self, keys: np.ndarray, pos: np.ndarray, labels: np.ndarray | None = None, label_index=None) -> PelvisResult:
        self.t += 1
        self._keys_now = keys
        if len(self.banned) > 16:  # bounded: forget bans that ran out
            self.banned = {k: u for k, u in self.banned.items() if u >= self.t}
        slots = self.window.push(keys, pos)
        pos64 = pos.astype(np.float64)
        index_of = {int(k): i for i, k in enumerate(keys.tolist())}
        points = [-1, -1, -1]
        if self.has_identity:
            points = self._follow(index_of, pos64)
        measured = sum(p >= 0 for p in points)
        if measured < 3:
            points = self._search(slots, pos64, keys, points, measured, labels, label_index)
            measured = sum(p >= 0 for p in points)
        if measured == 3 and self.has_identity and self.t % self.cfg.side_every == 0:
            self._check_body(pos64, points, labels, label_index)
            points = [-1 if k < 0 else index_of.get(int(k), -1) for k in self.keys]
            measured = sum(p >= 0 for p in points)
        if self.est is not None:
            self.centres.append(self.est.mean(axis=0))
        return self._result(points, measured)

    def _follow(self, index_of: dict[int, int], pos: np.ndarray) -> list[int]:
        points = [index_of.get(int(k), -1) if k >= 0 else -1 for k in self.keys]
        meas: list[np.ndarray | None] = [pos[p] if p >= 0 else None for p in points]
        # A point that moved faster than a body can, or breaks the triangle, is not ours.
        for i in range(3):
            if meas[i] is None:
                continue
            gap = self.t - self.seen_t[i]
            limit = self.cfg.max_speed_mm_s * self._dt() * max(gap, 1) + 40.0 * self.ref.scale
            if np.linalg.norm(meas[i] - self.est[i]) > limit:
                meas[i], points[i] = None, -1
                self._drop(i)
        vis = [i for i in range(3) if meas[i] is not None]
        for a in vis:
            for b in vis:
                if (
                    a < b
                    and meas[a] is not None
                    and meas[b] is not None
                    and not self._len_check(a, b, float(np.linalg.norm(meas[a] - meas[b])), strict=False)
                ):
                    # Drop the one farther from where it was expected (a point on probation first).
                    da, db = np.linalg.norm(meas[a] - self.est[a]), np.linalg.norm(meas[b] - self.est[b])
                    worse = a if (self.probation[a], da) > (self.probation[b], db) else b
                    meas[worse], points[worse] = None, -1
                    self._drop(worse)
        # Points on probation shape the estimate (a ghost is at most a couple of cm off) but are
        # neither reported nor labelled until they have kept the triangle's lengths long enough.
        pending = [-1, -1, -1]
        for i in range(3):
            if self.probation[i] and points[i] >= 0:
                self.probation[i] += 1
                if self.probation[i] > self.cfg.probation_frames:
                    self.probation[i] = 0
                else:
                    pending[i], points[i] = points[i], -1
            elif self.probation[i]:
                self._drop(i)
        self.est = self._predict(meas, learn=max(pending) < 0)
        # Re-acquire missing markers at their predicted positions.
        taken = {p for p in points + pending if p >= 0}
        for i in range(3):
            if points[i] >= 0:
                continue
            gap = self.t - self.seen_t[i]
            radius = min(self.cfg.reacquire_mm + 2.0 * gap, 3.0 * self.cfg.reacquire_mm) * self.ref.scale
            # Where the prediction is good a returning marker lands on it; a point merely near it
            # (a ghost a few cm off) must keep the triangle's lengths for a few frames first.
            tight = self.cfg.reacquire_tight_mm * self.ref.scale
            d = np.linalg.norm(pos - self.est[i], axis=1)
            for p in np.argsort(d)[:4]:
                if d[p] > radius:
                    break
                if int(p) in taken or self._is_banned(int(self._keys_now[p])):
                    continue
                if pending[i] >= 0 and d[p] > tight:
                    break  # keep the one on probation rather than start another
                if all(
                    self._len_check(i, j, float(np.linalg.norm(pos[p] - pos[points[j]])), strict=True)
                    for j in range(3)
                    if points[j] >= 0
                ) and self._rigid_history(int(self._keys_now[p]), [int(self.keys[j]) for j in range(3) if points[j] >= 0]):
                    taken.add(int(p))
                    self.keys[i] = self._key_at(p)
                    if d[p] <= tight:
                        points[i], self.probation[i] = int(p), 0
                        self.est[i] = pos[p]
                    else:
                        self.probation[i] = 1
                    break
        for i in range(3):
            if points[i] >= 0:
                self.seen_t[i] = self.t
        if all(p >= 0 for p in points):
            self.last_full, self.last_full_t = self.est.copy(), self.t
        if self.t - int(self.seen_t.max()) > self.cfg.forget_frames:
            self.has_identity = False
        return points

    def _drop(self, i: int) -> None:
        """Forget the key of pelvis marker i (it is predicted until re-acquired)."""
        self.keys[i] = -1
        self.probation[i] = 0

    def _rigid_history(self, key: int, pelvis_keys: list[int]) -> bool:
        """A point about to be taken as a returning pelvis marker: if it was already seen in the
        window beside the visible pelvis markers, its distances to them must have been steady
        (a ghost drifting near the body happens to be where a marker is predicted, but does not
        move rigidly with the pelvis). A brand-new point has no history and passes."""
        w = self.window
        slots = [w.slot_of.get(k, -1) for k in [key, *pelvis_keys]]
        if min(slots) < 0:
            return True
        hist = w.ordered(np.array(slots)).astype(np.float64)
        d = np.linalg.norm(hist[:, 1:] - hist[:, :1], axis=-1)  # (F, visible)
        seen = np.isfinite(d).all(axis=1)
        if seen.sum() < 3:
            return True
        return bool((d[seen].std(axis=0) < self.tol.sd_distance_mm).all())

    def _is_banned(self, key: int) -> bool:
        until = self.banned.get(key)
        if until is None:
            return False
        if until < self.t:
            del self.banned[key]
            return False
        return True

    def _key_at(self, p: int) -> int:
        return int(self._keys_now[p])

    def _body_fit(self, pos: np.ndarray, idx: list[int], size: float) -> tuple[bool, float, float, float]:
        """Whether (spine, waist 1, waist 2) at these frame indices fits a body: the template gate
        and the STOM decoy test. Returns (ok, side evidence mm, template score, decoy margin)."""
        others = np.ones(len(pos), bool)
        others[idx] = False
        s_, w1, w2 = pos[idx[0]], pos[idx[1]], pos[idx[2]]
        cap = self.cfg.template_cap_mm * self.ref.scale * size
        delta, score = side.template_evidence(pos[others], s_, w1, w2, self.ref, cap, size)
        decoy = side.decoy_margin(pos[others], s_, w1, w2, self.ref, cap, size)
        ok = score <= self.cfg.template_gate_mm * self.ref.scale * size and decoy <= self.cfg.decoy_margin_mm * self.ref.scale
        return ok, delta, score, decoy

    def _candidates(self, slots: np.ndarray) -> list[tuple[Triangle, bool]]:
        """Triangles passing algorithm 4, each with whether it passed the majority-axis checks
        of algorithm 5 (True when those are switched off)."""
        tris = find_triangles(self.window, slots[slots >= 0], self.ref, self.tol, self.cfg.min_common_frames,
                              size_range=self.cfg.size_range)
        if not self.cfg.use_majority_axis:
            return [(t, True) for t in tris]
        return [(t, majority_axis_ok(self.window, t, self.tol, self.cfg.majority_axis_max_points)[0]) for t in tris]

    def _fits(self, pos: np.ndarray, idx: list[int], size: float, axis_ok: bool) -> tuple[bool, float, float]:
        """The body test of a candidate: the template gate and decoy test, and the majority-axis
        verdict, which a body template fitting closely overrides (the thesis's axis rules assume
        its actions: arms overhead in a glide shift the centroid past 14.5 cm)."""
        ok, delta, score, _ = self._body_fit(pos, idx, size)
        if ok and not axis_ok:
            ok = score <= self.cfg.template_strong_mm * self.ref.scale * size
        return ok, delta, score

    def _search(self, slots, pos, keys, points, measured, labels, label_index) -> list[int]:
        tris = self._candidates(slots)
        if not tris:
            return points
        slot_to_idx = {int(s): i for i, s in enumerate(slots.tolist()) if s >= 0}
        if self.has_identity and measured > 0:
            # Complete the tracked markers from a candidate holding them in the same roles.
            for tri, axis_ok in tris:
                idx = [slot_to_idx[s] for s in tri.slots]
                for order in ((0, 1, 2), (0, 2, 1)):
                    cand = [idx[order[0]], idx[order[1]], idx[order[2]]]
                    if all(points[i] < 0 or points[i] == cand[i] for i in range(3)):
                        if any(self._is_banned(int(keys[c])) for c in cand):
                            continue
                        if not self._fits(pos, cand, self.size, axis_ok)[0]:
                            continue
                        for i in range(3):
                            if points[i] < 0:
                                self.keys[i] = int(keys[cand[i]])
                                tight = self.cfg.reacquire_tight_mm * self.ref.scale
                                if np.linalg.norm(pos[cand[i]] - self.est[i]) <= tight:
                                    points[i], self.probation[i] = cand[i], 0
                                    self.seen_t[i] = self.t
                                    self.est[i] = pos[cand[i]]
                                else:  # not where the marker was expected: on probation first
                                    self.probation[i] = 1
                        if all(p >= 0 for p in points):
                            self.last_full, self.last_full_t = self.est.copy(), self.t
                        return points
            return points
        # Nothing tracked: start an identity from the best candidate that fits a body.
        best = None
        for tri, axis_ok in tris[:8]:
            idx = [slot_to_idx[s] for s in tri.slots]
            ok, delta, score = self._fits(pos, idx, tri.size, axis_ok)
            if not ok:
                continue  # no body around it, or the apex is more likely STOM than SPINE
            total = tri.cost + score / (self.cfg.template_cap_mm * self.ref.scale * tri.size)
            if best is None or total < best[0]:
                best = (total, idx, delta, tri.size)
        if best is None:
            return points
        _, idx, delta, self.size = best
        s_, w1, w2 = pos[idx[0]], pos[idx[1]], pos[idx[2]]
        value = delta / self.cfg.template_scale_mm
        source = "template"
        if labels is not None and label_index is not None:
            lab = side.labelled_evidence(pos, labels, s_, w1, w2, self.ref, label_index)
            if lab:
                value += lab / self.cfg.template_scale_mm
                source = "labels+template"
        gap = self.t - self.last_full_t
        if self.last_full is not None and gap <= self.cfg.translation_max_gap_frames:
            tr = side.translation_evidence(*self.last_full, s_, w1, w2)
            weight = float(np.exp(-gap / max(self.cfg.translation_max_gap_frames / 3.0, 1.0)))
            value += weight * tr / self.cfg.translation_scale_mm
            source += "+translation"
        trav = self._travel(s_, w1, w2)
        if trav:
            value += self.cfg.travel_weight * trav
            source += "+travel"
        swap = self.evidence.start(value, source)
        if swap:
            idx = [idx[0], idx[2], idx[1]]
        self.keys = np.array([int(keys[i]) for i in idx], np.int64)
        self.est = np.array([pos[i] for i in idx])
        self.seen_t[:] = self.t
        self.has_identity = True
        self.lengths = None
        self.probation[:] = 0
        self.bad_template = 0
        self.last_full, self.last_full_t = self.est.copy(), self.t
        return list(idx)

    def _travel(self, s, w1, w2) -> float:
        if len(self.centres) < self.centres.maxlen:
            return 0.0
        v = (self.centres[-1] - self.centres[0]) / ((len(self.centres) - 1) * self._dt())
        return side.travel_evidence(v, s, w1, w2, self.ref, self.cfg.travel_min_speed_mm_s)

    def _check_body(self, pos, points, labels, label_index) -> None:
        """With all three measured: keep weighing the sides (template, labels, travel), and
        drop an identity whose surroundings stopped looking like a body for a while."""
        s_, l_, r_ = (pos[p] for p in points)
        if self.cfg.size_range != (1.0, 1.0):
            r = self.ref
            k = (np.linalg.norm(s_ - l_) + np.linalg.norm(s_ - r_) + np.linalg.norm(l_ - r_)) / (r.d_spine_left + r.d_spine_right + r.d_waists)
            self.size = float(np.clip(0.98 * self.size + 0.02 * k, *self.cfg.size_range))
        _, delta, score, decoy = self._body_fit(pos, list(points), self.size)
        if decoy > 4.0 * self.cfg.decoy_margin_mm * self.ref.scale:
            # Clearly STOM taken for SPINE (a completion gone wrong): the waists stay.
            self.banned[int(self.keys[SPINE])] = self.t + self.cfg.forget_frames
            self._drop(SPINE)
            self.seen_t[SPINE] = self.t - 1
            return
        if score > self.cfg.template_gate_mm * self.ref.scale * self.size * 1.25:
            self.bad_template += 1
            if self.bad_template * self.cfg.side_every > self.cfg.coast_frames:
                self.has_identity = False
                self.keys[:] = -1
                self.probation[:] = 0
                return
        else:
            self.bad_template = 0
        value = delta / self.cfg.template_scale_mm
        if labels is not None and label_index is not None:
            value += side.labelled_evidence(pos, labels, s_, l_, r_, self.ref, label_index) / self.cfg.template_scale_mm
        value += self.cfg.travel_weight * self._travel(s_, l_, r_)
        if self.evidence.add(value, "template"):
            self.keys[[LEFT, RIGHT]] = self.keys[[RIGHT, LEFT]]
            self.est[[LEFT, RIGHT]] = self.est[[RIGHT, LEFT]]
            self.seen_t[[LEFT, RIGHT]] = self.seen_t[[RIGHT, LEFT]]
            self.probation[[LEFT, RIGHT]] = self.probation[[RIGHT, LEFT]]

    def _result(self, points: list[int], measured: int) -> PelvisResult:
        if not self.has_identity or self.est is None:
            state = "searching"
        else:
            age = self.t - int(self.seen_t.max())
            state = "found" if age <= self.cfg.coast_frames else "lost"
        age = 0 if self.est is None else int(self.t - int(self.seen_t.max()))
        return PelvisResult(
            state=state,
            points=tuple(points),  # type: ignore[arg-type]
            keys=tuple(int(k) for k in self.keys),  # type: ignore[arg-type]
            positions=None if self.est is None else self.est.copy(),
            measured=measured,
            age_frames=age,
            side_confidence=self.evidence.confidence if self.has_identity else 0.0,
            side_evidence=self.evidence.source if self.has_identity else "none",
        )


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (small angles in practice)."""
    angle = float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-9:
        return 0.5 * v
    if angle > np.pi - 1e-3:  # a half turn between frames is no motion a body makes
        return np.zeros(3)
    return v * (angle / (2.0 * np.sin(angle)))


def _rotmat(rv: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.eye(3)
    k = rv / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * kx @ kx


def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Weighted least-squares rigid motion (rot, t) with dst ~ src @ rot.T + t; None when the
    points are (nearly) collinear, so the rotation about their line is unknown."""
    w = w / w.sum()
    cs, cd = w @ src, w @ dst
    h = (src - cs).T @ ((dst - cd) * w[:, None])
    u, sv, vt = np.linalg.svd(h)
    if sv[1] < 1e-3 * max(sv[0], 1e-12):
        return None
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, cd - rot @ cs


def _min_rotation(u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction u0 to direction u1 (Rodrigues)."""
    a = u0 / (np.linalg.norm(u0) + 1e-12)
    b = u1 / (np.linalg.norm(u1) + 1e-12)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -0.999999:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)
