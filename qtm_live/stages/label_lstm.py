"""Stage `label_lstm`: the causal LSTM labeller (thesis chapter 5, labelling each frame as it arrives).

Per frame: the usable points (flags == 0) are put in the pelvis body frame, their features
(labeller.features) step each track's LSTM state, the outputs accumulate as per-track
evidence, and a Hungarian assignment with hysteresis gives labels; rigid-segment checks and
a Procrustes fill follow. Tracks the model thinks are not markers get Flag.NOT_A_MARKER.
A label change on a track is reported as a `Revision` in `frame.meta["revisions"]`.

Alignment, in order of preference: the pelvis body frame of the pelvis stage's
`meta["pelvis"].positions` (a PelvisEstimate: measured or carried SPINE / LWAIST / RWAIST; else the
points it pins, `.points`): the frame the network was trained in; else `meta["transform"]`
from the align stage, else the last frame's transform. Until a first pelvis or transform
arrives the network is not stepped (features in an unaligned frame would only pollute the
tracks' evidence; `alignment_source` says "centroid"): points stay unlabelled, as in the
offline method, which needs its pelvis detection before labelling.

Cost (the stage runs on the latency path every frame, on tens of points): the per-point and
per-track arithmetic on small arrays (features, kinematics, the LSTM cell, evidence, the
assignment's gains, the rigid check's screen) runs in compiled loops (qtm_live/kernels, numba,
cached on disk; loaded when the stage loads), the matrix products in torch with one thread.
The kernels give the bits of the numpy code they replaced (tests/kernels), so labels, flags
and confidences are unchanged.

Track identity: `frame.track_ids` where known (stitched), else the source trajectory id.
The checkpoint: `context.extras["checkpoint"]` (a path or a loaded Checkpoint), else the
`checkpoint` parameter, else the shipped `qtm_live/models/default.pt`. With
`context.calibration` (qtm_live.calibration.Calibration), the segment statistics and reference
geometry come from it (labeller.calibrate: SDs it did not measure are the checkpoint's, lengths
to markers it placed from the T-pose are not checked, nor filled from) and, if
`calibration_finetune_s` > 0, the network is fine-tuned first on a moving trial
(labeller.calibrate.finetune_trials: not on a static trial, nor a saved calibration's YAML).
The calibration also tells which of the marker set's joint triangles are quasi-rigid for this
subject (knee-calf-ankle when the knee marker sits on the joint axis: distance SD of a few
mm); those join the rigid checks and the Procrustes fill, so a calf marker given a missing
ankle's label is caught by its distance to the knee, and a missing shank label can be filled.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
import torch

from qtm_live import triangle_frame
from qtm_live.corrections import OperatorPins
from qtm_live.frame import Flag, Frame
from qtm_live.kernels import warm_up as warm_up_kernels
from qtm_live.labeller.assign import assign_labels
from qtm_live.labeller.checkpoint import Checkpoint, load_checkpoint
from qtm_live.labeller.dataset import quasi_rigid_triangles
from qtm_live.labeller.evidence import Evidence
from qtm_live.labeller.features import KinematicsTracker, frame_features
from qtm_live.labeller.model import IncrementalLSTM
from qtm_live.labeller.postprocess import (
    procrustes_fill,
    rigid_check,
    segment_pairs,
    violation_table,
)
from qtm_live.labeller.slots import Slots
from qtm_live.markerset import markerset_checkpoint
from qtm_live.pelvis.estimate import alignment_of, pelvis_of
from qtm_live.session import Revision
from qtm_live.stages.base import Stage, StageParams, register_stage
from qtm_live.stitching.feedback import StitchFeedback

TRAIN_RATE = 100.0
_CKPT_CACHE: dict[str, Checkpoint] = {}


class LabelLstmParams(StageParams):
    checkpoint: str | None = None
    alignment: Literal["pelvis", "transform"] = "pelvis"
    decay: float = 0.998  # evidence decay per LSTM step
    min_prob: float = 0.3  # below this mean probability a track stays unlabelled
    hysteresis: float = 3.0  # evidence ratio needed to take a track's label away
    weight_cap: float = 30.0
    not_marker_prob: float = 0.6  # mean P(not a marker) above which NOT_A_MARKER is set
    rigid_check: bool = True
    rigid_k_sd: float = 3.0
    rigid_floor_mm: float = 10.0
    procrustes: bool = True
    procrustes_tol_mm: float = 25.0
    # triangles across a joint (knee-calf-ankle) whose distances vary by at most this SD in
    # the statistics (in practice only a subject's calibration) join the rigid checks and
    # the Procrustes fill, with a wider noise floor than within a segment
    joint_max_sd_mm: float = 8.0
    joint_floor_mm: float = 20.0
    forget_after_frames: int = 300  # state of a track unseen this long is dropped
    calibration_finetune_s: float = 90.0
    seed: int = 0


def _resolve_checkpoint(ref, param: str | None) -> Checkpoint:
    if isinstance(ref, Checkpoint):
        return ref
    path = str(ref) if ref is not None else param
    key = path or "<default>"
    if key not in _CKPT_CACHE:
        _CKPT_CACHE[key] = load_checkpoint(path)
    return _CKPT_CACHE[key]


class _Usable(NamedTuple):
    """A frame's usable points: their indices, whether that is every point (then no gathers
    or scatters), their keys and positions, and the frame's point count."""

    idx: np.ndarray
    whole: bool
    keys: np.ndarray
    positions: np.ndarray
    n: int

    def scatter(self, values: np.ndarray, fill, dtype) -> np.ndarray:
        """Per-usable-point `values` as per-point values of the frame (`fill` elsewhere)."""
        if self.whole:
            return values
        out = np.full(self.n, fill, dtype=dtype)
        out[self.idx] = values
        return out


@register_stage
class LabelLstm(Stage):
    name = "label_lstm"
    Params = LabelLstmParams

    def __init__(self, params=None, *, context=None):
        super_init = super().__init__
        self._ckpt: Checkpoint | None = None
        self._feedback: StitchFeedback | None = None  # wired by Pipeline.from_config
        self._operator = OperatorPins()  # the operator's corrections: the pipeline's
        super_init(params, context=context)

    def feed_labels_to(self, feedback: StitchFeedback) -> None:
        """After each frame, give `feedback` (the stitcher's) the labels of its tracks."""
        self._feedback = feedback

    def use_operator_pins(self, pins: OperatorPins) -> None:
        """Impose the operator's corrections in `pins` (wired by the Pipeline)."""
        self._operator = pins

    # -- setup -----------------------------------------------------------------------------
    def _load(self) -> None:
        torch.set_num_threads(1)  # shared cores: one thread is faster than two contending
        warm_up_kernels()  # compiled (first run) or loaded from numba's cache, not on frame 1
        p: LabelLstmParams = self.params  # type: ignore[assignment]
        ms = self.context.markerset
        ref = self.context.extras.get("checkpoint")
        if ref is None and p.checkpoint is None:
            ref = markerset_checkpoint(ms)  # the set's own network (None: the shipped default)
        ckpt = _resolve_checkpoint(ref, p.checkpoint)
        if list(ckpt.labels) != list(ms.labels):
            from qtm_live.errors import ConfigError

            raise ConfigError(
                f"label_lstm: checkpoint labels {ckpt.labels[:3]}... do not match marker set {ms.name}"
            )
        self._segments = [list(v) for v in ms.segment_members.values()]
        self._reference = np.asarray(ckpt.tpose, dtype=np.float64)
        self._mean, self._sd = ckpt.seg_mean(), ckpt.seg_sd()
        guessed: set[int] = set()
        if self.context.calibration is not None:
            from qtm_live.labeller.calibrate import calibrate

            ckpt = calibrate(
                ckpt,
                self.context.calibration,
                ms,
                seed=p.seed,
                seconds=p.calibration_finetune_s,
                progress=False,
            )
            self._reference = np.asarray(ckpt.tpose, dtype=np.float64)
            self._mean, self._sd = ckpt.seg_mean(), ckpt.seg_sd()
            guessed = set(np.flatnonzero(self.context.calibration.subject.guessed).tolist())
        self._ckpt = ckpt
        self._guessed = guessed
        self._build_rigid_checks()
        idx = ms.index
        self._pelvis_labels = [idx["SPINE"], idx["LWAIST"], idx["RWAIST"]]

    def _build_rigid_checks(self) -> None:
        """The rigid-check limits per marker pair from `_mean` and `_sd` (built once: the same
        every frame), the quasi-rigid joint triangles, and the groups checked and filled."""
        p = self.params
        ms = self.context.markerset
        self._table = violation_table(self._mean, self._sd, p.rigid_k_sd, p.rigid_floor_mm)
        joints = quasi_rigid_triangles(ms, self._sd, p.joint_max_sd_mm)
        if joints and self._table is not None:
            seg_of = {m: si for si, members in enumerate(self._segments) for m in members}
            lim = self._table[1]
            for tri in joints:
                for a in tri:
                    for b in tri:
                        if a != b and seg_of[a] != seg_of[b]:
                            lim[a][b] = p.rigid_k_sd * float(self._sd[a, b]) + p.joint_floor_mm
        elif joints:
            joints = []  # no table (non-float64 statistics): segments only
        self.joint_groups = joints
        self._rigid_groups = self._segments + joints
        # a marker the calibration placed from the T-pose has no trusted place to fill from
        fill_segments = [[m for m in g if m not in self._guessed] for g in self._segments]
        self._fill_groups = [g for g in fill_segments if len(g) >= 3] + joints
        self._pairs = segment_pairs(self._rigid_groups, self._table)

    def reset(self) -> None:
        if getattr(self, "_ckpt", None) is None:
            self._load()
        assert self._ckpt is not None
        self._forget_all()
        self._count = 0
        self._phase: int | None = None  # the frame count of the first aligned frame
        self._steps = 0
        self.alignment_source = "none"
        self._challenges = 0  # pelvis identities replaced, as last seen in the pelvis meta
        self._operator.clear()  # track keys of the last stream mean nothing in the next

    # -- helpers ---------------------------------------------------------------------------
    def _stride(self) -> int:
        return max(1, round(self.context.rate / TRAIN_RATE))

    def _align(self, frame: Frame, usable_idx: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Transform world->aligned for this frame (None before any pelvis) and the pinned
        labels (n,) per frame point."""
        n = len(frame.positions)
        pinned = np.full(n, -1, dtype=np.int64)
        meta = frame.meta
        pel = pelvis_of(frame)
        t = None
        if pel is not None:
            challenges = pel.challenges
            if challenges != self._challenges:
                # The pelvis was the wrong triangle: every track's evidence and memory were
                # built in a wrong body frame. Start them over (labels return within frames).
                self._forget_all()
                self._challenges = challenges
            pts = list(pel.points)
            for j, i in enumerate(pts):
                if 0 <= i < n:
                    pinned[i] = self._pelvis_labels[j]
            if self.params.alignment == "pelvis":  # type: ignore[attr-defined]
                ppos = pel.positions
                if ppos is None and all(0 <= i < n for i in pts):
                    ppos = frame.positions[pts]
                if ppos is not None:
                    ppos = np.asarray(ppos, dtype=np.float64).reshape(3, 3)
                    cand = triangle_frame.waist_frame(ppos[0], ppos[1], ppos[2])
                    if np.isfinite(cand).all():  # NaN: a degenerate triangle
                        t, self.alignment_source = cand, "pelvis"
        if t is None:
            al = alignment_of(frame)
            no_pelvis_yet = al is not None and al.source == "none"
            if meta.get("transform") is not None and not no_pelvis_yet:
                cand = np.asarray(meta["transform"], dtype=np.float64)
                if cand.shape == (4, 4) and np.isfinite(cand).all():
                    t, self.alignment_source = cand, "transform"
        if t is None and self._transform is not None:
            t, self.alignment_source = self._transform, "last"
        if t is None:
            self.alignment_source = "centroid"
            return None, pinned
        self._transform = t
        return t, pinned

    # -- the step --------------------------------------------------------------------------
    def step(self, frame: Frame) -> Frame:
        """One frame: the network's evidence per usable point, the assignment, the checks and
        fill, the operator's corrections, then the revisions and the labelled frame."""
        p: LabelLstmParams = self.params  # type: ignore[assignment]
        self._count += 1
        u = self._usable(frame)
        t, pinned_all = self._align(frame, u.idx)
        mlp, w = self._evidence_of(t, u)
        rows, current = self._rows_for(u.keys)
        pinned_u = pinned_all if u.whole else pinned_all[u.idx]
        ops = self._operator
        if ops:  # operator pins win over the pelvis stage's
            pinned_u = ops.merge(u.keys, pinned_u)
        lab_u, conf_u = assign_labels(
            mlp,
            w,
            current,
            pinned_u,
            min_prob=p.min_prob,
            hysteresis=p.hysteresis,
            weight_cap=p.weight_cap,
        )
        labels, conf = u.scatter(lab_u, -1, np.int64), u.scatter(conf_u, 0.0, np.float32)
        labels, conf, not_marker = self._checked(frame, u, labels, conf, mlp)
        if ops:  # after the checks and the fill, which know nothing of the operator
            labels, conf = ops.enforce(u.keys, labels, conf, None if u.whole else u.idx)
            not_marker &= labels < 0
        new_lab = labels if u.whole else labels[u.idx]
        revisions = self._revisions(frame.number, u.keys, current, new_lab)
        self._label[rows] = new_lab
        self._last_seen[rows] = self._count
        self._forget()
        if self._feedback is not None:
            self._feedback.update(frame.track_ids, labels)
        return self._labelled(frame, labels, conf, not_marker, revisions)

    # -- the step's phases ------------------------------------------------------------------
    def _usable(self, frame: Frame) -> _Usable:
        """The usable points (flags 0) with their keys (track id, else -(trajectory id + 2))."""
        uidx = (frame.flags == 0).nonzero()[0]
        # every point usable (the common frame): the usable subset is the frame itself, so
        # the gathers into it and the scatters back are skipped
        if len(uidx) == len(frame.positions):
            tid, upos, ids = frame.track_ids, frame.positions, frame.ids
            return _Usable(uidx, True, np.where(tid >= 0, tid, -(ids + 2)), upos, len(uidx))
        tid, upos = frame.track_ids[uidx], frame.positions[uidx]
        keys = np.where(tid >= 0, tid, -(frame.ids[uidx] + 2))
        return _Usable(uidx, False, keys, upos, len(frame.positions))

    def _evidence_of(self, t: np.ndarray | None, u: _Usable) -> tuple[np.ndarray, np.ndarray]:
        """(mean log-probabilities, weights) per usable point: the LSTM stepped on the
        training-rate grid (every other frame at 200 Hz: the network's dynamics and the
        velocity features are those of 100 Hz; the grid starts at the first aligned frame, so
        that frame is labelled at any rate), else the evidence so far."""
        ckpt = self._ckpt
        assert ckpt is not None
        stride = self._stride()
        if t is not None and self._phase is None:
            self._phase = self._count
        if t is None or (self._count - self._phase) % stride != 0:
            return self._evidence.mean_logp(u.keys)
        self._steps += 1
        pos = triangle_frame.apply(t, u.positions)
        # kinematics in the world frame: relative speed magnitudes do not depend on the
        # frame, and this way the body frame's jitter does not enter them
        vel, acc = self._kin.update(u.keys, u.positions, self._steps, stride / self.context.rate)
        cfg = ckpt.cfg
        feats = frame_features(pos, vel, acc, cfg.k, ckpt.normaliser, cfg.five_input)
        return self._evidence.add_mean(u.keys, self._lstm.step(u.keys, feats))

    def _rows_for(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each key's row of the per-track state (grown as needed; a row changes hands only
        when a new key gets it) and the label the track was published with (-1 none)."""
        rows, new = self._slots.rows(keys)
        if self._slots.capacity > len(self._label):
            grow = self._slots.capacity - len(self._label)
            self._label = np.concatenate([self._label, np.full(grow, -1, np.int64)])
            self._last_seen = np.concatenate([self._last_seen, np.zeros(grow, np.int64)])
            self._row_key = np.concatenate([self._row_key, np.zeros(grow, np.int64)])
        if new.any():
            self._label[rows[new]] = -1
            self._row_key[rows[new]] = keys[new]
        return rows, self._label.take(rows)

    def _checked(
        self, frame: Frame, u: _Usable, labels: np.ndarray, conf: np.ndarray, mlp: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rigid-segment checks, the not-a-marker flags and the Procrustes fill:
        (labels, confidences, not_marker) per point of the frame."""
        p: LabelLstmParams = self.params  # type: ignore[assignment]
        if p.rigid_check:
            labels = rigid_check(
                frame.positions,
                labels,
                conf,
                self._rigid_groups,
                self._mean,
                self._sd,
                k_sd=p.rigid_k_sd,
                floor_mm=p.rigid_floor_mm,
                table=self._table,
                pairs=self._pairs,
            )
            conf[labels < 0] = 0.0
        nm_u = np.exp(mlp[:, -1]) > p.not_marker_prob
        nm_u &= (labels if u.whole else labels[u.idx]) < 0
        not_marker = u.scatter(nm_u, False, bool)
        if p.procrustes:
            labels, filled = procrustes_fill(
                frame.positions,
                labels,
                frame.flags == 0,
                self._fill_groups,
                self._reference,
                self._mean,
                self._sd,
                tol_mm=p.procrustes_tol_mm,
                k_sd=p.rigid_k_sd,
                floor_mm=p.rigid_floor_mm,
                table=self._table,
            )
            for i, _m in filled:
                conf[i] = 0.5
                not_marker[i] = False
        return labels, conf, not_marker

    def _revisions(
        self, number: int, keys: np.ndarray, current: np.ndarray, new_lab: np.ndarray
    ) -> list[Revision]:
        """A present track whose label changes from one label to another, or to none (the
        operator's corrections left out: they were published as such)."""
        ops = self._operator
        names = self.context.markerset.labels
        out = []
        for j in ((current >= 0) & (new_lab != current)).nonzero()[0].tolist():
            old, nl = int(current[j]), int(new_lab[j])
            if ops and ops.explains(int(keys[j]), old, nl):
                continue
            out.append(
                Revision(
                    track_id=int(keys[j]),
                    from_frame=number,
                    old_label=names[old],
                    new_label=names[nl] if nl >= 0 else None,
                    reason="label_lstm: evidence" if nl >= 0 else "label_lstm: label dropped",
                )
            )
        return out

    @staticmethod
    def _labelled(
        frame: Frame,
        labels: np.ndarray,
        conf: np.ndarray,
        not_marker: np.ndarray,
        revisions: list[Revision],
    ) -> Frame:
        meta: dict = {}
        if revisions:
            meta["revisions"] = list(frame.meta.get("revisions", [])) + revisions
        out = {"labels": labels.astype(np.int16), "confidences": conf}
        if not_marker.any():  # else the flags stay the input's (nothing to add)
            flags = frame.flags.copy()
            flags[not_marker] |= np.uint16(Flag.NOT_A_MARKER)
            out["flags"] = flags
        for a in out.values():
            # fresh arrays nothing else holds: handed over read-only, so the frame takes them
            # as they are instead of copying them to freeze them
            a.flags.writeable = False
        return frame.evolve(**out, meta_update=meta)

    def prepare_calibration(self, calibration):
        """The segment statistics, reference geometry and rigid checks of `calibration`
        (made now, never fine-tuned: the network stays the one labelling), and the function
        that switches to them keeping every track's LSTM state, evidence and label."""
        from dataclasses import replace

        params = self.params.model_copy(update={"calibration_finetune_s": 0.0})
        fresh = LabelLstm(params, context=replace(self.context, calibration=calibration))
        # The subject's own lengths, but no spread narrower than the one labelling now: a few
        # seconds of one's own motion do not show how far a pair moves over a session (a
        # hip-to-knee SD of 1.2 mm learned in a glide dropped the knee once the leg kicked).
        fresh._sd = np.maximum(fresh._sd, self._sd)
        # A marker the learning did not see (mirrored from its partner, or placed from the
        # T-pose) keeps the statistics it is labelled with now: an assumed length is no better
        # than the defaults (a mirrored RHEAD 25 mm off its real place was never labelled again).
        assumed = [i for i, m in enumerate(calibration.subject.markers) if m.placed != "measured"]
        fresh._mean = np.array(fresh._mean, copy=True)
        for i in assumed:
            fresh._mean[i, :], fresh._mean[:, i] = self._mean[i, :], self._mean[:, i]
            fresh._sd[i, :], fresh._sd[:, i] = self._sd[i, :], self._sd[:, i]
        fresh._build_rigid_checks()
        names = (
            "_reference",
            "_mean",
            "_sd",
            "_table",
            "joint_groups",
            "_rigid_groups",
            "_fill_groups",
            "_pairs",
        )
        values = {n: getattr(fresh, n) for n in names}

        def apply() -> None:
            for n, v in values.items():
                setattr(self, n, v)

        return apply

    def _forget_all(self) -> None:
        """Drop every track's LSTM state, evidence and label (the stage stays loaded)."""
        assert self._ckpt is not None
        cfg = self._ckpt.cfg
        self._lstm = IncrementalLSTM(self._ckpt.net)
        self._evidence = Evidence(cfg.n_classes, self.params.decay)  # type: ignore[attr-defined]
        self._kin = KinematicsTracker()
        # per-track label and last frame seen, in rows handed out by track key
        self._slots = Slots()
        self._label = np.full(self._slots.capacity, -1, dtype=np.int64)
        self._last_seen = np.zeros(self._slots.capacity, dtype=np.int64)
        self._row_key = np.zeros(self._slots.capacity, dtype=np.int64)
        self._transform: np.ndarray | None = None

    def _forget(self) -> None:
        """Drop the state of tracks unseen for `forget_after_frames` (memory stays bounded)."""
        if self._count % 50:
            return
        horizon = self._count - self.params.forget_after_frames  # type: ignore[attr-defined]
        used = np.fromiter(self._slots.row.values(), dtype=np.int64, count=len(self._slots))
        stale = used[self._last_seen[used] < horizon]
        if not len(stale):
            return
        old = self._row_key[stale].tolist()
        self._lstm.forget(old)
        self._evidence.forget(old)
        self._kin.forget(old)
        self._slots.release(old)
