"""Carrying the pelvis while some or all of its markers are hidden.

Two sources of what the visible markers cannot tell (with two visible, the turn about the line
through them; with one, the whole rotation; with none, everything):

- the anchor: at the last frame with all three measured, the points around the pelvis that
  moved rigidly with it over the window (weighted by how steady they were); their motion since
  then, fitted robustly, moves the anchor triangle. Referenced to that frame, errors do not add
  up from frame to frame;
- the spin prior: the last angular velocity of the triangle, decaying, when the points around
  moved on their own (a turn bends every joint).
With none visible and no anchor, the median motion of the points around moves it.

Per-frame work on one 3x3 (the rotation vector) is plain float arithmetic: numpy's per-call
cost would be most of its time.
"""

from __future__ import annotations

import numpy as np

from qtm_live.pelvis.reductions import cross3, dist3, masked_std0
from qtm_live.pelvis.window import PointWindow
from qtm_live.triangle_frame import triangle_axes


class PelvisMotion:
    """Predicts the three pelvis positions of the newest frame from the measured ones."""

    def __init__(self, window: PointWindow, scale: float, cfg) -> None:
        self.window, self.scale, self.cfg = window, scale, cfg
        self.t = -1
        self._pel_slots: list[int] = []
        self.spin = np.zeros(3)
        # The anchor is stored on every frame with all three measured but read only when a
        # marker hides: kept as what it is made from (`_anchor_raw`) and made on first read.
        self._anchor: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._anchor_raw: tuple | None = None
        self._rigid_keys: np.ndarray | None = None
        self._rigid_list: list[int] = []
        self._rigid_w = np.zeros(0)
        self._anchor_w = np.zeros(0)
        self._anchor_t = -(10**9)
        self._prev_axes: np.ndarray | None = None
        self._prev_axes_t = -(10**9)

    def _neighbours(self, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions before and now of the keyed points seen in both of the last two frames
        near the pelvis (hips, trunk, thighs): they carry the pelvis while it is hidden."""
        w = self.window
        if w.filled < 2:
            return np.zeros((0, 3)), np.zeros((0, 3))
        now, before = w.pos[w.row], w.pos[w.row_at(1)]
        both = np.isfinite(now[:, 0]) & np.isfinite(before[:, 0])
        d = np.linalg.norm(before - centre, axis=1)
        near = both & (d < 450.0 * self.scale)
        near[self._pelvis_slots()] = False
        return before[near].astype(np.float64), now[near].astype(np.float64)

    def _pelvis_slots(self) -> list[int]:
        return self._pel_slots

    def _learn_spin(self, full: np.ndarray) -> None:
        """Angular velocity (rotation vector per frame, smoothed) from consecutive frames with
        all three pelvis markers measured: the prior for the rotation nobody can see."""
        axes = triangle_axes(full[0], full[1], full[2])
        if np.isnan(axes[0, 0]):  # collinear or coincident: no rotation to learn from
            return
        if self._prev_axes is not None and self._prev_axes_t == self.t - 1:
            self.spin = 0.7 * self.spin + 0.3 * _rotvec(axes @ self._prev_axes.T)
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
            f0, f1, f2 = full
            near = np.isfinite(now[:, 0]) & (
                dist3(now, (f0 + f1 + f2) / 3.0) < 450.0 * self.scale  # full.mean(axis=0)
            )
            pel = self._pelvis_slots()
            near[pel] = False
            sl = np.flatnonzero(near)
            keys = np.zeros(0, np.int64)
            sds = np.zeros(0)
            if len(sl) and len(pel) == 3:
                hist = w.ordered(np.concatenate([np.array(pel), sl])).astype(
                    np.float64
                )  # (F, 3 + m, 3)
                d = dist3(hist[:, 3:, None, :], hist[:, None, :3, :])  # (F, m, 3)
                fin = np.isfinite(d)
                seen = fin[..., 0] & fin[..., 1] & fin[..., 2]
                cnt = np.add.reduce(seen, axis=0)
                # np.nanstd of d where seen
                sd3 = masked_std0(d, seen[..., None], cnt[:, None])
                sd = np.maximum(np.maximum(sd3[:, 0], sd3[:, 1]), sd3[:, 2])  # .max(axis=1)
                rigid = (cnt >= self.cfg.min_common_frames) & (
                    sd < self.cfg.anchor_rigid_sd_mm * self.scale
                )
                # Too few rigid ones (a turn bends every joint): all of them, the fit's residual
                # test then keeps those that moved together.
                pick = rigid if np.count_nonzero(rigid) >= 3 else np.ones(len(sl), bool)
                keys = w.slot_key[sl[pick]].copy()
                sds = sd[pick]
                sds = np.where(np.isnan(sds), 50.0, sds)  # nan_to_num: sd is never infinite
            self._rigid_keys = keys
            self._rigid_list = keys.tolist()
            # The steadier a point was, the more it says about the pelvis (weights ~ 1 / sd^2).
            self._rigid_w = 1.0 / (sds + 2.0 * self.scale) ** 2
        get = w.slot_of.get
        slots = [get(k, -1) for k in self._rigid_list]
        # What the anchor is made of, taken now (the window row is overwritten later).
        self._anchor_raw = (
            full.copy(),
            self._rigid_keys,
            self._rigid_w,
            slots,
            now[slots] if slots else None,
        )
        self._anchor = None

    @property
    def anchor(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(pelvis triangle, keys, positions) at the last anchor frame, of the rigid points
        seen then (their weights in `_anchor_w`, made with it)."""
        if self._anchor is None and self._anchor_raw is not None:
            self._make_anchor()
        return self._anchor

    def _make_anchor(self) -> None:
        full, keys, weights, slot_list, raw = self._anchor_raw  # type: ignore[misc]
        slots = np.array(slot_list, np.int64)
        ok = slots >= 0
        if len(slots):
            # A key without a slot read the last slot's row above: left out here by `ok`.
            pos = raw.astype(np.float64)
            ok &= np.isfinite(pos[:, 0])
        else:
            pos = np.zeros((0, 3))
        self._anchor = (full, keys[ok], pos[ok])
        self._anchor_w = weights[ok]
        self._anchor_raw = None

    def _anchor_pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Anchor positions, current positions and weights of the anchor's points seen now."""
        if self.anchor is None:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        _, keys, before = self.anchor
        w = self.window
        now = w.pos[w.row]
        get = w.slot_of.get
        slots = np.array([get(k, -1) for k in keys.tolist()], np.int64)
        ok = slots >= 0
        if ok.any():
            cur = now[np.maximum(slots, 0)].astype(np.float64)
            ok &= np.isfinite(cur[:, 0])
        else:
            cur = np.zeros((len(keys), 3))
        return before[ok], cur[ok], self._anchor_w[ok]

    def _predict_from_anchor(
        self, meas: list[np.ndarray | None], vis: list[int]
    ) -> np.ndarray | None:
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
                phi = float(
                    np.arctan2(
                        np.sum(wk * (cross3(u, v) @ axis)), np.sum(wk * np.sum(u * v, axis=1))
                    )
                )
                r = _rotmat(axis * phi)
                res = np.linalg.norm((nb - m1) @ r.T + m1 - nb1, axis=1)
                keep = res < self.cfg.anchor_fit_mm * self.scale
                if keep.sum() < 3:
                    return (
                        None  # the points around move on their own: no better than the spin prior
                    )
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
        keep = res < self.cfg.anchor_fit_mm * self.scale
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
            if res.max() > self.cfg.anchor_fit_mm * self.scale:
                return None
        out = tri0 @ rot.T + tr
        if len(vis) == 1:
            out += meas[vis[0]] - out[vis[0]]
        return out

    def predict(
        self,
        t: int,
        prev: np.ndarray,
        meas: list[np.ndarray | None],
        pelvis_slots: list[int],
        learn: bool = True,
    ) -> np.ndarray:
        """Positions of all three from the measured ones: from the anchor frame and the points
        around the pelvis when enough of them are seen, else the previous estimate turned by the
        last angular velocity (a decaying constant-spin prior) and then moved the least that puts
        it on the visible markers (none visible: the median motion of the points around it)."""
        self.t, self._pel_slots = t, pelvis_slots
        vis = [i for i in range(3) if meas[i] is not None]
        if len(vis) == 3:
            full = np.array(meas, dtype=np.float64)
            if learn:  # not from a triangle holding a point still on probation
                self._learn_spin(full)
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


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (small angles in practice), from its nine entries."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
    c = (r00 + r11 + r22 - 1.0) / 2.0
    c = -1.0 if c < -1.0 else min(c, 1.0)  # a NaN stays NaN (first argument), as with np.clip
    angle = float(np.arccos(c))
    v0, v1, v2 = r21 - r12, r02 - r20, r10 - r01
    if angle < 1e-9:
        return np.array([0.5 * v0, 0.5 * v1, 0.5 * v2])
    if angle > np.pi - 1e-3:  # a half turn between frames is no motion a body makes
        return np.zeros(3)
    k = float(angle / (2.0 * np.sin(angle)))
    return np.array([v0 * k, v1 * k, v2 * k])


def _rotmat(rv: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.eye(3)
    k = rv / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * kx @ kx


def _kabsch(
    src: np.ndarray, dst: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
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
