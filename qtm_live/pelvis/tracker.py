"""The pelvis tracker: finds the pelvis, keeps its identity through tracklet breaks, decides sides.

Per frame (usable points only):
1. the window takes the frame;
2. with an identity, each of SPINE/LWAIST/RWAIST is looked up by its key (stitched track id or
   trajectory id); a point that jumped too far or breaks the triangle's lengths is dropped;
3. missing markers are predicted (`motion.PelvisMotion`: the visible ones, the points that moved
   rigidly with the pelvis, a spin prior) and re-acquired when a point appears where one is
   predicted, with the triangle's own lengths to the others and, if it was seen before, a steady
   distance to them: this is how identity survives a tracklet break with no stitching. A point
   more than `reacquire_tight_mm` off the prediction (a ghost beside a hidden marker) is on
   probation for `probation_frames` before it is reported;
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

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qtm_live.pelvis import side
from qtm_live.pelvis.candidates import FastMatch, Triangle, find_triangles
from qtm_live.pelvis.estimate import PelvisState
from qtm_live.pelvis.evidence import SideEvidence
from qtm_live.pelvis.majority_axis import majority_axis_ok
from qtm_live.pelvis.motion import PelvisMotion
from qtm_live.pelvis.reference import PelvisReference
from qtm_live.pelvis.tolerances import Tolerances
from qtm_live.pelvis.window import PointWindow

SPINE, LEFT, RIGHT = 0, 1, 2
# Index of the side between pelvis markers i < j in `lengths`: (0, 1), (0, 2), (1, 2).
_SIDE = {(0, 1): 0, (0, 2): 1, (1, 2): 2, (1, 0): 0, (2, 0): 1, (2, 1): 2}


def _norm(v: np.ndarray) -> float:
    """np.linalg.norm of a 1-D vector, bit for bit (it is sqrt of the same BLAS dot product),
    without its argument handling: called a dozen times a frame on 3-vectors."""
    return math.sqrt(v.dot(v))


@dataclass(frozen=True)
class TrackerConfig:
    """The tracker's settings, all required: made from the stage's parameters, where their
    defaults and units are declared (`qtm_live.stages.pelvis.tracker_config`); frame counts
    are those of the take's rate."""

    window_frames: int
    min_common_frames: int
    # A pelvis found with nothing tracked may be reported after this many frames together
    # (<= min_common_frames); its triangle is verified once it has min_common_frames of
    # history, and dropped and banned if it fails then (a provisional start).
    start_min_common_frames: int
    coast_frames: int
    forget_frames: int
    max_speed_mm_s: float
    rate: float
    reacquire_mm: float
    reacquire_tight_mm: float
    probation_frames: int
    template_cap_mm: float
    template_gate_mm: float
    # Completing a tracked pelvis (a marker returning) asks this of the body fit (None: the
    # template gate): an uncalibrated subject widens the gate for new identities, not here.
    completion_gate_mm: float | None
    # Searching this long with no identity (frames; 0: never) widens the template gate of a
    # new identity by patient_gate_extra_mm: an unusual body is found late rather than never,
    # while a usual one is not mistaken for a wrong triangle that happens to pass a wide gate.
    patience_frames: int
    patient_gate_extra_mm: float
    # Within the patient gate, a candidate whose body template fits this much better than any
    # other set of points tried is taken without waiting (0: always wait).
    clear_winner_mm: float
    template_strong_mm: float
    template_scale_mm: float
    translation_scale_mm: float
    translation_max_gap_frames: int
    travel_min_speed_mm_s: float
    travel_weight: float
    side_every: int  # weigh the sides (template, labels, travel) every this many frames
    use_majority_axis: bool
    majority_axis_max_points: int
    size_range: tuple[float, float]
    decoy_margin_mm: float
    anchor_fit_mm: float
    anchor_rigid_sd_mm: float
    max_slots: int
    # Short cut with a calibrated subject (0 frames = off): a triangle matching the subject's
    # pelvis within fast_side_mm / fast_angle_deg on fast_min_common frames together, passing
    # the majority-axis checks, with the body template within fast_template_mm, is taken
    # without the full history.
    fast_min_common: int
    fast_side_mm: float
    fast_angle_deg: float
    fast_template_mm: float
    # An uncalibrated subject's first pelvis may be the wrong triangle (SPINE and the hips of a
    # narrow pelvis look like a wider one). Every challenge_every frames (0: never) a tracked
    # pelvis whose body template fits worse than challenge_above_mm is challenged: a disjoint
    # or different candidate whose template fits within challenge_ratio of its score, and
    # challenge_gain_mm better, takes over as a new identity.
    challenge_every: int
    # How many of the best-shaped triangles a search tries against the body. An uncalibrated
    # subject's pelvis has no known shape, so its triangle may rank well below the first few.
    start_candidates: int
    challenge_above_mm: float
    challenge_ratio: float
    challenge_gain_mm: float
    # Body sizes to try against a new pelvis, relative to its triangle's size: without a
    # calibration the pelvis width says the body's size only to within the subjects' spread
    # (a narrow pelvis on a tall body), so the template is fitted at each and the best kept.
    template_size_ratios: tuple[float, ...]


class _Start(NamedTuple):
    """A candidate to start an identity from: its rank (lower is better), frame indices
    (spine, waist 1, waist 2), side evidence, pelvis size, body ratio, template score at the
    triangle's size, and its triangle."""

    rank: float
    idx: list[int]
    delta: float
    size: float
    ratio: float
    score: float
    tri: Triangle


class _AxisVerdict:
    """Whether a candidate passes the majority-axis checks, worked out on first use (they cost
    about 0.1 ms a candidate, and a search completing a tracked pelvis asks for few of them)."""

    __slots__ = ("_ok", "_tracker", "_tri")

    def __init__(self, tracker: PelvisTracker, tri: Triangle) -> None:
        self._tracker, self._tri, self._ok = tracker, tri, None

    def __bool__(self) -> bool:
        if self._ok is None:
            t = self._tracker
            self._ok = majority_axis_ok(t.window, self._tri, t.tol, t.cfg.majority_axis_max_points)[
                0
            ]
        return bool(self._ok)


@dataclass
class PelvisResult:
    """What the tracker says about the newest frame."""

    state: PelvisState
    points: tuple[int, int, int]  # indices into the frame's usable-point arrays, -1 if absent
    keys: tuple[int, int, int]
    positions: np.ndarray | None  # (3, 3) float64 spine, left, right (measured or carried)
    measured: int
    age_frames: int  # frames since a pelvis marker was last measured
    side_confidence: float
    side_evidence: str
    # Identities replaced by a better-fitting triangle so far (`challenge_every`): a later
    # stage that built state in the old body frame starts that state over when it changes.
    challenges: int = 0


class PelvisTracker:
    def __init__(self, ref: PelvisReference, tol: Tolerances, cfg: TrackerConfig):
        self.ref, self.tol, self.cfg = ref, tol, cfg
        self.reset()

    def reset(self) -> None:
        c = self.cfg
        self._fast = (
            FastMatch(c.fast_min_common, c.fast_side_mm, c.fast_angle_deg)
            if 0 < c.fast_min_common < c.min_common_frames
            else None
        )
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
        self.body_ratio = 1.0  # the body template's size against the pelvis triangle's
        self.lengths: np.ndarray | None = None  # the tracked triangle's own side lengths
        self.probation = np.zeros(3, np.int64)  # frames a re-acquired point has been on probation
        self.banned: dict[int, int] = {}  # keys shown not to be pelvis markers, until frame
        self.centres: deque[np.ndarray] = deque(maxlen=11)
        self.motion = PelvisMotion(self.window, self.ref.scale, self.cfg)
        self.t = -1
        self.challenges = 0
        self.verify_at: int | None = None  # frame a provisional start is verified on
        self.identity_lost_t = 0  # the frame since which there has been no identity
        self._fit_axes: np.ndarray | None = None  # body axes of the last body fit's hypotheses
        # ((frame t, frames together asked for), that frame's candidates)
        self._candidates_of: tuple[tuple[int, int], list] | None = None
        # Per-frame constants, made once (the same expressions the checks used inline).
        self._dt_s = 1.0 / self.cfg.rate
        r = self.ref
        self._ref_lengths = (r.d_spine_left, r.d_spine_right, r.d_waists)

    def retune(self, ref: PelvisReference, tol: Tolerances, cfg: TrackerConfig) -> None:
        """A new reference, tolerances and settings (a calibration switch), keeping the
        tracked identity, its side evidence, the window and the motion state. The subject's
        size is then the reference's own (a calibrated size range is (1, 1))."""
        self.ref, self.tol, self.cfg = ref, tol, cfg
        self._fast = (
            FastMatch(cfg.fast_min_common, cfg.fast_side_mm, cfg.fast_angle_deg)
            if 0 < cfg.fast_min_common < cfg.min_common_frames
            else None
        )
        self.motion.scale, self.motion.cfg = ref.scale, cfg
        self._candidates_of = None
        self._dt_s = 1.0 / cfg.rate
        self._ref_lengths = (ref.d_spine_left, ref.d_spine_right, ref.d_waists)
        if cfg.size_range == (1.0, 1.0):
            self.size = 1.0
            self.body_ratio = 1.0

    # -- helpers --------------------------------------------------------------------------
    def _dt(self) -> float:
        return self._dt_s

    def _len_check(self, i: int, j: int, d: float, strict: bool) -> bool:
        """Whether d is a plausible length between pelvis markers i and j: against the tracked
        triangle's own lengths once learned (a rigid body: within 2.5 SD tolerances), else
        against the reference (within the side tolerance, twice that when not strict)."""
        k = _SIDE[(i, j)]
        if self.lengths is not None:
            return abs(d - self.lengths[k]) < 2.5 * self.tol.sd_distance_mm
        return (
            abs(d - self._ref_lengths[k] * self.size) < (1.0 if strict else 2.0) * self.tol.side_mm
        )

    def _pelvis_slots(self) -> list[int]:
        slot_of = self.window.slot_of
        return [slot_of[k] for k in self.keys.tolist() if k >= 0 and k in slot_of]

    def _learn_lengths(self, full: np.ndarray, sides: list[float] | None = None) -> None:
        """Running mean of the triangle's side lengths; `sides`: those lengths when the caller
        has them already."""
        if sides is None:
            a, b, c = full
            d = (_norm(a - b), _norm(a - c), _norm(b - c))
        else:
            d = tuple(sides)
        if self.lengths is None:
            self.lengths = np.array(d)
        else:  # the running mean in floats: the same arithmetic as on the arrays
            l0, l1, l2 = self.lengths.tolist()
            self.lengths = np.array(
                [0.9 * l0 + 0.1 * d[0], 0.9 * l1 + 0.1 * d[1], 0.9 * l2 + 0.1 * d[2]]
            )

    def _ref_len(self, i: int, j: int) -> float:
        r = self.ref
        table = {(0, 1): r.d_spine_left, (0, 2): r.d_spine_right, (1, 2): r.d_waists}
        return table[(min(i, j), max(i, j))] * self.size

    # -- the step -------------------------------------------------------------------------
    def step(
        self, keys: np.ndarray, pos: np.ndarray, labels: np.ndarray | None = None, label_index=None
    ) -> PelvisResult:
        self.t += 1
        self._keys_now = keys
        if len(self.banned) > 16:  # bounded: forget bans that ran out
            self.banned = {k: u for k, u in self.banned.items() if u >= self.t}
        slots = self.window.push(keys, pos)
        pos64 = pos.astype(np.float64)
        kl = keys.tolist()
        index_of = dict(zip(kl, range(len(kl))))  # a repeated key maps to its last index
        points = [-1, -1, -1]
        if self.has_identity:
            points = self._follow(index_of, pos64)
            if self.verify_at is not None and self.t >= self.verify_at:
                points = self._verify_start(points)
        measured = sum(p >= 0 for p in points)
        if measured < 3:
            points = self._search(slots, pos64, keys, points, measured, labels, label_index)
            measured = sum(p >= 0 for p in points)
        if measured == 3 and self.has_identity and self.t % self.cfg.side_every == 0:
            self._check_body(pos64, points, labels, label_index)
            points = [-1 if k < 0 else index_of.get(k, -1) for k in self.keys.tolist()]
            measured = sum(p >= 0 for p in points)
        every = self.cfg.challenge_every
        if measured >= 1 and self.has_identity and every and self.t % every == 0:
            points = self._challenge(slots, pos64, keys, points, labels, label_index)
        if self.has_identity:
            self.identity_lost_t = self.t
        if self.est is not None:
            e = self.est  # est.mean(axis=0): numpy sums the three rows in order
            self.centres.append((e[0] + e[1] + e[2]) / 3.0)
        return self._result(points, measured)

    def _follow(self, index_of: dict[int, int], pos: np.ndarray) -> list[int]:
        """Step 2-3 with an identity: the tracked markers looked up and checked, the estimate
        moved on, missing markers re-acquired -> frame index per pelvis marker (-1 missing)."""
        points, meas = self._look_up(index_of, pos)
        sides = self._keep_the_triangle(points, meas)
        pending = self._advance_probation(points)
        learn = max(pending) < 0
        self.est = self.motion.predict(self.t, self.est, meas, self._pelvis_slots(), learn)
        if learn and all(m is not None for m in meas):
            # The three measured: est holds them as measured, so its side lengths are the ones
            # just checked (the same subtraction and norm of the same numbers).
            self._learn_lengths(self.est, sides if len(sides) == 3 else None)
        self._reacquire(pos, points, pending)
        self._note_seen(points)
        return points

    def _look_up(
        self, index_of: dict[int, int], pos: np.ndarray
    ) -> tuple[list[int], list[np.ndarray | None]]:
        """Each tracked marker's point by its key, unless it moved faster than a body can (then
        its key is dropped) -> (frame index or -1, measured position or None) per marker."""
        points = [index_of.get(k, -1) if k >= 0 else -1 for k in self.keys.tolist()]
        meas: list[np.ndarray | None] = [pos[p] if p >= 0 else None for p in points]
        seen_t = self.seen_t.tolist()
        est = self.est
        for i in range(3):
            if meas[i] is None:
                continue
            gap = self.t - seen_t[i]
            limit = self.cfg.max_speed_mm_s * self._dt_s * max(gap, 1) + 40.0 * self.ref.scale
            if _norm(meas[i] - est[i]) > limit:
                meas[i], points[i] = None, -1
                self._drop(i)
        return points, meas

    def _keep_the_triangle(self, points: list[int], meas: list[np.ndarray | None]) -> list[float]:
        """Of two measured markers whose distance breaks the triangle, drop the one farther from
        where it was expected (a point on probation first). Updates `points` and `meas` in place
        -> the pair lengths checked, (0, 1), (0, 2), (1, 2) when all three were seen."""
        est = self.est
        vis = [i for i in range(3) if meas[i] is not None]
        sides: list[float] = []
        for a in vis:
            for b in vis:
                if a < b and meas[a] is not None and meas[b] is not None:
                    sides.append(_norm(meas[a] - meas[b]))
                if (
                    a < b
                    and meas[a] is not None
                    and meas[b] is not None
                    and not self._len_check(a, b, sides[-1], strict=False)
                ):
                    da, db = _norm(meas[a] - est[a]), _norm(meas[b] - est[b])
                    worse = a if (self.probation[a], da) > (self.probation[b], db) else b
                    meas[worse], points[worse] = None, -1
                    self._drop(worse)
        return sides

    def _advance_probation(self, points: list[int]) -> list[int]:
        """Points on probation shape the estimate (a ghost is at most a couple of cm off) but are
        neither reported nor labelled until they have kept the triangle's lengths long enough.
        Takes them out of `points` -> frame index per marker still on probation (-1 none)."""
        pending = [-1, -1, -1]
        for i in [i for i, p in enumerate(self.probation.tolist()) if p]:
            if points[i] >= 0:
                self.probation[i] += 1
                if self.probation[i] > self.cfg.probation_frames:
                    self.probation[i] = 0
                else:
                    pending[i], points[i] = points[i], -1
            elif self.probation[i]:
                self._drop(i)
        return pending

    def _reacquire(self, pos: np.ndarray, points: list[int], pending: list[int]) -> None:
        """Re-acquire missing markers at their predicted positions (updates `points`). Where the
        prediction is good a returning marker lands on it; a point merely near it (a ghost a few
        cm off) must keep the triangle's lengths for a few frames first (probation)."""
        taken = {p for p in points + pending if p >= 0}
        for i in range(3):
            if points[i] >= 0:
                continue
            gap = self.t - self.seen_t[i]
            radius = (
                min(self.cfg.reacquire_mm + 2.0 * gap, 3.0 * self.cfg.reacquire_mm) * self.ref.scale
            )
            tight = self.cfg.reacquire_tight_mm * self.ref.scale
            d = np.linalg.norm(pos - self.est[i], axis=1)
            for p in np.argsort(d)[:4]:
                if d[p] > radius:
                    break
                if int(p) in taken or self._is_banned(int(self._keys_now[p])):
                    continue
                if pending[i] >= 0 and d[p] > tight:
                    break  # keep the one on probation rather than start another
                if self._fits_the_others(i, int(p), pos, points):
                    taken.add(int(p))
                    self.keys[i] = self._key_at(p)
                    if d[p] <= tight:
                        points[i], self.probation[i] = int(p), 0
                        self.est[i] = pos[p]
                    else:
                        self.probation[i] = 1
                    break

    def _fits_the_others(self, i: int, p: int, pos: np.ndarray, points: list[int]) -> bool:
        """Whether point p, as pelvis marker i, keeps the triangle's lengths to the markers
        measured now, and (if seen before) moved rigidly with them."""
        return all(
            self._len_check(i, j, float(np.linalg.norm(pos[p] - pos[points[j]])), strict=True)
            for j in range(3)
            if points[j] >= 0
        ) and self._rigid_history(
            int(self._keys_now[p]), [int(self.keys[j]) for j in range(3) if points[j] >= 0]
        )

    def _note_seen(self, points: list[int]) -> None:
        """When each marker was last measured, the last full triangle, and the identity
        forgotten after `forget_frames` with none measured."""
        for i in range(3):
            if points[i] >= 0:
                self.seen_t[i] = self.t
        if all(p >= 0 for p in points):
            self.last_full, self.last_full_t = self.est.copy(), self.t
        if self.t - max(self.seen_t.tolist()) > self.cfg.forget_frames:
            self.has_identity = False

    def _drop(self, i: int) -> None:
        """Forget the key of pelvis marker i (it is predicted until re-acquired)."""
        self.keys[i] = -1
        self.probation[i] = 0

    def _verify_start(self, points: list[int]) -> list[int]:
        """A provisional start with its full history: the triangle must pass the candidate
        tests on min_common_frames together, as one found the slow way would; else the identity
        goes and its points are banned (a wrong triangle that looked rigid for a few frames)."""
        self.verify_at = None
        slots = [self.window.slot_of.get(int(k), -1) for k in self.keys.tolist()]
        if min(slots) < 0:
            return points  # a marker out of the window: tracked on, as any identity
        tris = find_triangles(
            self.window,
            np.array(slots),
            self.ref,
            self.tol,
            self.cfg.min_common_frames,
            size_range=self.cfg.size_range,
        )
        if any(set(t.slots) == set(slots) for t in tris):
            return points
        rows = self.window.ordered(np.array(slots))
        if int(np.isfinite(rows[..., 0]).all(axis=1).sum()) < self.cfg.min_common_frames:
            self.verify_at = self.t + 1  # not yet seen together long enough: ask again
            return points
        for k in self.keys.tolist():
            self.banned[int(k)] = self.t + self.cfg.forget_frames
        self._give_up_identity()
        return [-1, -1, -1]

    def _give_up_identity(self) -> None:
        """No identity: its keys forgotten (a search starts anew)."""
        self.has_identity = False
        self.keys[:] = -1
        self.probation[:] = 0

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

    def _body_fit(
        self,
        pos: np.ndarray,
        idx: list[int],
        size: float,
        gate_mm: float | None = None,
        ratio: float | None = None,
    ) -> tuple[bool, float, float, float]:
        """Whether (spine, waist 1, waist 2) at these frame indices fits a body: the template gate
        and the STOM decoy test. Returns (ok, side evidence mm, template score, decoy margin);
        the hypotheses' body axes are kept in `_fit_axes` for the travel evidence. The body is
        `ratio` (default: the tracked subject's) times the triangle's `size`."""
        size = size * (self.body_ratio if ratio is None else ratio)
        s_, w1, w2 = pos[idx[0]], pos[idx[1]], pos[idx[2]]
        cap = self.cfg.template_cap_mm * self.ref.scale * size
        delta, score, decoy, self._fit_axes = side.body_fit(
            pos, s_, w1, w2, self.ref, cap, size, exclude=idx
        )
        gate = self.cfg.template_gate_mm if gate_mm is None else gate_mm
        ok = (
            score <= gate * self.ref.scale * size
            and decoy <= self.cfg.decoy_margin_mm * self.ref.scale
        )
        return ok, delta, score, decoy

    def _candidates(
        self, slots: np.ndarray, min_common: int | None = None
    ) -> list[tuple[Triangle, _AxisVerdict | bool]]:
        """Triangles passing algorithm 4, each with whether it passed the majority-axis checks
        of algorithm 5 (True when those are switched off). The verdict is worked out when first
        asked (`_fits` asks only for a candidate that fits a body): the window does not change
        during a search, so it is the verdict the checks give at any point of it. Made once a
        frame: a search and a challenge in the same frame ask for the same candidates."""
        need = self.cfg.min_common_frames if min_common is None else min_common
        if self._candidates_of is not None and self._candidates_of[0] == (self.t, need):
            return self._candidates_of[1]
        tris = find_triangles(
            self.window,
            slots[slots >= 0],
            self.ref,
            self.tol,
            need,
            size_range=self.cfg.size_range,
            fast=self._fast,
        )
        if not self.cfg.use_majority_axis:
            out: list[tuple[Triangle, _AxisVerdict | bool]] = [(t, True) for t in tris]
        else:
            out = [(t, _AxisVerdict(self, t)) for t in tris]
        self._candidates_of = ((self.t, need), out)
        return out

    def _fits(
        self,
        pos: np.ndarray,
        idx: list[int],
        size: float,
        axis_ok: _AxisVerdict | bool,
        fast: bool = False,
        gate_mm: float | None = None,
        ratio: float | None = None,
    ) -> tuple[bool, float, float]:
        """The body test of a candidate: the template gate and decoy test, and the majority-axis
        verdict, which a body template fitting closely overrides (the thesis's axis rules assume
        its actions: arms overhead in a glide shift the centroid past 14.5 cm). A fast candidate
        (short history) must also fit the body template closely: its rigidity is barely tested."""
        ok, delta, score, _ = self._body_fit(pos, idx, size, gate_mm, ratio)
        body = size * (self.body_ratio if ratio is None else ratio)
        if ok and not bool(axis_ok):
            ok = score <= self.cfg.template_strong_mm * self.ref.scale * body
        if ok and fast:  # the majority axis must agree too: no template override
            ok = bool(axis_ok) and score <= self.cfg.fast_template_mm * self.ref.scale * body
        return ok, delta, score

    def _fits_any_body(
        self, pos: np.ndarray, idx: list[int], tri: Triangle, axis_ok, gate_mm: float | None
    ) -> tuple[bool, float, float, float]:
        """`_fits` of a new candidate at the body size that fits it best among
        `template_size_ratios`: (ok, side evidence, template score, ratio)."""
        best, best_key = None, None
        for ratio in self.cfg.template_size_ratios:
            ok, delta, score = self._fits(pos, idx, tri.size, axis_ok, tri.fast, gate_mm, ratio)
            # Passing first, then the lower score at the triangle's size (a smaller body's
            # distances are smaller).
            key = (ok, -score / ratio)
            if best_key is None or key > best_key:
                best, best_key = (ok, delta, score, ratio), key
        assert best is not None
        return best

    def _search(self, slots, pos, keys, points, measured, labels, label_index) -> list[int]:
        starting = not (self.has_identity and measured > 0)
        tris = self._candidates(slots, self.cfg.start_min_common_frames if starting else None)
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
                        gate = self.cfg.completion_gate_mm
                        if not self._fits(pos, cand, self.size, axis_ok, tri.fast, gate)[0]:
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
        best = self._best_start(tris, slot_to_idx, pos)
        if best is None:
            return points
        started = self._start(best, pos, keys, labels, label_index)
        together = len(best.tri.common_rows)
        self.verify_at = None
        if together < self.cfg.min_common_frames:
            self.verify_at = self.t + self.cfg.min_common_frames - together
        return started

    def _best_start(self, tris, slot_to_idx, pos) -> _Start | None:
        """The candidate to start an identity from, or None. The template gate holds at first; past it, within the patient gate, a candidate
        is taken once `patience_frames` went by, or at once when it is the clear winner: some
        other set of points was tried and fits the body `clear_winner_mm` worse."""
        wide = self.cfg.template_gate_mm + self.cfg.patient_gate_extra_mm
        best = best_wide = None
        runner_up = np.inf  # best template score among the candidates' point sets
        scores: list[tuple[float, frozenset]] = []
        for tri, axis_ok in tris[: self.cfg.start_candidates]:
            idx = [slot_to_idx[s] for s in tri.slots]
            ok, delta, score, ratio = self._fits_any_body(pos, idx, tri, axis_ok, wide)
            body = tri.size * ratio
            scores.append((score / ratio, frozenset(idx)))
            if not ok:
                continue  # no body around it, or the apex is more likely STOM than SPINE
            total = tri.cost + score / (self.cfg.template_cap_mm * self.ref.scale * body)
            entry = _Start(total, idx, delta, tri.size, ratio, score / ratio, tri)
            within_gate = score <= self.cfg.template_gate_mm * self.ref.scale * body
            if within_gate and (best is None or total < best.rank):
                best = entry
            # Past the gate only with the full rigidity history: an unusual body is taken
            # late, never on a few frames (its triangle may be any rigid-looking trio).
            full = len(tri.common_rows) >= self.cfg.min_common_frames
            if full and (best_wide is None or total < best_wide.rank):
                best_wide = entry
        if best is not None:
            return best
        if best_wide is None or not self.cfg.patient_gate_extra_mm:
            return None
        waited = self.t - self.identity_lost_t
        if self.cfg.patience_frames and waited > self.cfg.patience_frames:
            return best_wide
        if self.cfg.clear_winner_mm > 0:
            mine = frozenset(best_wide.idx)
            runner_up = min((s for s, pts in scores if pts != mine), default=np.inf)
            margin = self.cfg.clear_winner_mm * self.ref.scale * best_wide.size
            if runner_up - best_wide.score >= margin:
                return best_wide
        return None

    def _challenge(self, slots, pos, keys, points, labels, label_index) -> list[int]:
        """The tracked triangle against the current candidates (see `challenge_every`); a
        marker of it not measured this frame stands at its predicted position."""
        missing = [i for i in range(3) if points[i] < 0]
        now = list(points)
        if missing:
            extra = np.array([self.est[i] for i in missing])
            now_pos = np.vstack([pos, extra])
            for k, i in enumerate(missing):
                now[i] = len(pos) + k
        else:
            now_pos = pos
        _, _, score_now, _ = self._body_fit(now_pos, now, self.size)
        if score_now <= self.cfg.challenge_above_mm * self.ref.scale * self.size * self.body_ratio:
            return points
        slot_to_idx = {int(s): i for i, s in enumerate(slots.tolist()) if s >= 0}
        best = None
        for tri, axis_ok in self._candidates(slots)[:8]:
            idx = [slot_to_idx[s] for s in tri.slots]
            if len(set(idx) & {p for p in points if p >= 0}) >= 2:
                continue  # the same triangle, or a completion of it: not a rival
            ok, delta, score, ratio = self._fits_any_body(pos, idx, tri, axis_ok, None)
            # Both scores at their triangle's size (the tracked body's ratio, the rival's own).
            score, now = score / ratio, score_now / self.body_ratio
            better = (
                score < self.cfg.challenge_ratio * now
                and now - score > self.cfg.challenge_gain_mm * self.ref.scale
            )
            if ok and better and (best is None or score < best.rank):
                best = _Start(score, idx, delta, tri.size, ratio, score, tri)
        if best is None:
            return points
        self.last_full = None  # the old triangle's positions say nothing of the new one's sides
        self.challenges += 1
        return self._start(best, pos, keys, labels, label_index)

    def _start(self, best: _Start, pos, keys, labels, label_index) -> list[int]:
        """A new identity from `best`."""
        idx, delta, self.size, self.body_ratio = best.idx, best.delta, best.size, best.ratio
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

    def _travel(self, s, w1, w2, axes: np.ndarray | None = None) -> float:
        """Travel evidence for (s, w1, w2); `axes`: that triangle's hypotheses' body axes when
        the body fit just made them."""
        if len(self.centres) < self.centres.maxlen:
            return 0.0
        v = (self.centres[-1] - self.centres[0]) / ((len(self.centres) - 1) * self._dt())
        if axes is not None:
            return side.travel_from_axes(v, axes, self.cfg.travel_min_speed_mm_s)
        return side.travel_evidence(v, s, w1, w2, self.ref, self.cfg.travel_min_speed_mm_s)

    def _check_body(self, pos, points, labels, label_index) -> None:
        """With all three measured: keep weighing the sides (template, labels, travel), and
        drop an identity whose surroundings stopped looking like a body for a while."""
        s_, l_, r_ = (pos[p] for p in points)
        if self.cfg.size_range != (1.0, 1.0):
            r = self.ref
            k = (_norm(s_ - l_) + _norm(s_ - r_) + _norm(l_ - r_)) / (
                r.d_spine_left + r.d_spine_right + r.d_waists
            )
            self.size = float(np.clip(0.98 * self.size + 0.02 * k, *self.cfg.size_range))
        _, delta, score, decoy = self._body_fit(pos, list(points), self.size)
        if decoy > 4.0 * self.cfg.decoy_margin_mm * self.ref.scale:
            # Clearly STOM taken for SPINE (a completion gone wrong): the waists stay.
            self.banned[int(self.keys[SPINE])] = self.t + self.cfg.forget_frames
            self._drop(SPINE)
            self.seen_t[SPINE] = self.t - 1
            return
        if score > self.cfg.template_gate_mm * self.ref.scale * self.size * self.body_ratio * 1.25:
            self.bad_template += 1
            if self.bad_template * self.cfg.side_every > self.cfg.coast_frames:
                self._give_up_identity()
                return
        else:
            self.bad_template = 0
        value = delta / self.cfg.template_scale_mm
        if labels is not None and label_index is not None:
            value += (
                side.labelled_evidence(pos, labels, s_, l_, r_, self.ref, label_index)
                / self.cfg.template_scale_mm
            )
        value += self.cfg.travel_weight * self._travel(s_, l_, r_, self._fit_axes)
        if self.evidence.add(value, "template"):
            self.keys[[LEFT, RIGHT]] = self.keys[[RIGHT, LEFT]]
            self.est[[LEFT, RIGHT]] = self.est[[RIGHT, LEFT]]
            self.seen_t[[LEFT, RIGHT]] = self.seen_t[[RIGHT, LEFT]]
            self.probation[[LEFT, RIGHT]] = self.probation[[RIGHT, LEFT]]

    def _result(self, points: list[int], measured: int) -> PelvisResult:
        age = 0 if self.est is None else self.t - max(self.seen_t.tolist())
        state: PelvisState
        if not self.has_identity or self.est is None:
            state = "searching"
        else:
            state = "found" if age <= self.cfg.coast_frames else "lost"
        return PelvisResult(
            state=state,
            points=tuple(points),  # type: ignore[arg-type]
            keys=tuple(self.keys.tolist()),  # type: ignore[arg-type]
            positions=None if self.est is None else self.est.copy(),
            measured=measured,
            age_frames=age,
            side_confidence=self.evidence.confidence if self.has_identity else 0.0,
            side_evidence=self.evidence.source if self.has_identity else "none",
            challenges=self.challenges,
        )
