"""Stage `fuse`: the published labels from the LSTM's and the geometry labeller's evidence.

Runs right after `label_lstm`, before publishing. The geometry labeller (`label_geometry`)
runs after publishing, off the latency path, and leaves its per-track votes in a
`qtm_live.fusion.votes.GeometryVotes`, which `Pipeline.from_config` hands to this stage
(`evidence_from: label_geometry` in configs/pipeline.yaml). At frame t the stage reads the
votes of frame t - `lag_frames` (1 by default: the frame published just before) and applies
the rule of `qtm_live.fusion.rule` per track, with hysteresis on the label each track was
published with. Live, if the geometry has fallen further behind, it takes the newest votes
there are (never newer than t - lag_frames), up to `max_lag_frames` old; older than that, or
a marker set the geometry cannot label, the LSTM's labels are published as they are.

The votes of t - 1 do not cover an identity the geometry first labels at t: a tracklet born at
t (the stitcher joined it to no track), or every identity in the geometry's first frames
(no votes of this stream yet, or none that count). The geometry alone labels those from frame t
on; so that the published labels are not a frame behind it there, the stage asks the
geometry's own chain (`votes.chain`, qtm_live.geometry.live.FrameChain, ~0.1-0.2 ms) for frame
t's answer about them and counts it as the one vote label_geometry itself will add at t, then
applies the same rule. It runs only in such frames (a few per cent of a take's), not when the
geometry has fallen behind (its votes too old: the LSTM's labels stand, no extra work).

Offline (`qtm-live label`, qtm_live.offline) every frame's geometry step runs before the next
frame, so the lag there is exactly `lag_frames`: the same labels as live whenever the
geometry keeps up.

Built alone (nothing wired) it passes frames through. The LSTM's own labels stay on the frame
in `meta["lstm_labels"]` ((n,) int16, for the points as label_lstm left them) and
`meta["fusion"]` says how many labels the geometry changed, the lag used and how many
identities took the chain's vote of this frame (`first_votes`). Revisions of the
published labels replace the LSTM's.
"""

from __future__ import annotations

import bisect

import numpy as np

from qtm_live.corrections import OperatorPins, track_keys
from qtm_live.errors import ConfigError
from qtm_live.frame import Frame
from qtm_live.fusion.rule import FuseParams, assign_fused, counted_best, lstm_stands
from qtm_live.fusion.votes import GeometryVotes, identity_keys
from qtm_live.pelvis.estimate import pelvis_of
from qtm_live.session import Revision
from qtm_live.stages.base import Stage, register_stage

_LSTM_REASON = "label_lstm:"


@register_stage
class FuseStage(Stage):
    name = "fuse"
    Params = FuseParams

    def __init__(self, params=None, *, context=None):
        self.votes: GeometryVotes | None = None
        self._operator = OperatorPins()  # the operator's corrections: the pipeline's
        super().__init__(params, context=context)

    def connect(self, source: Stage) -> None:
        """Take the geometry votes of `source` (wired by Pipeline.from_config)."""
        votes = getattr(source, "votes", None)
        if not isinstance(votes, GeometryVotes):
            raise ConfigError(f"fuse: stage {source.name!r} publishes no geometry votes")
        self.votes = votes

    def use_operator_pins(self, pins: OperatorPins) -> None:
        """Impose the operator's corrections in `pins` (wired by the Pipeline)."""
        self._operator = pins

    def reset(self) -> None:
        ms = self.context.markerset
        self._pins = [ms.index.get(n, -1) for n in ("SPINE", "LWAIST", "RWAIST")]
        self._published: dict[int, int] = {}  # identity -> label published last time seen
        self._seen: dict[int, int] = {}
        self._t = 0
        # The first frame number of this stream: votes of older frames are another stream's
        # (live, the worker may still publish a few of those after the pipeline reset).
        self._start: int | None = None
        self._operator.clear()  # track keys of the last stream mean nothing in the next

    def _pinned(self, frame: Frame, usable: np.ndarray, whole: bool) -> list[int]:
        """The pelvis stage's pinned labels of the usable points (-1 elsewhere)."""
        pinned = [-1] * len(usable)
        pel = pelvis_of(frame)
        if pel is not None:
            pts = pel.points
            order = None if whole else usable.tolist()
            for i, m in zip(pts, self._pins):
                i = int(i)
                if order is not None:  # the point's place among the usable ones, if usable
                    j = bisect.bisect_left(order, i)
                    i = j if j < len(order) and order[j] == i else -1
                if 0 <= i < len(pinned) and m >= 0:
                    pinned[i] = m
        return pinned

    def step(self, frame: Frame) -> Frame:
        if self.votes is None:
            return frame
        p: FuseParams = self.params  # type: ignore[assignment]
        self._t += 1
        if self._start is None:
            self._start = frame.number
        snap = self.votes.at(frame.number, p.lag_frames)
        stale = False
        if snap is not None and snap.frame < self._start:
            snap = None  # another stream's votes
        elif snap is not None and frame.number - snap.frame > max(p.max_lag_frames, p.lag_frames):
            snap, stale = None, True  # too old to steer this frame: the geometry is behind
        # every point usable (the common frame): no gathers into the usable subset
        whole = not frame.flags.any()
        usable = np.arange(frame.n) if whole else (frame.flags == 0).nonzero()[0]
        if whole:
            keys, lstm_u = identity_keys(frame.track_ids, frame.ids), frame.labels
        else:
            keys = identity_keys(frame.track_ids[usable], frame.ids[usable])
            lstm_u = frame.labels[usable]
        key_list, lstm_list = keys.tolist(), lstm_u.tolist()
        published = self._published
        current = [published.get(k, -1) for k in key_list]
        new, conf_u = lstm_list, None
        ops, op_keys = self._operator, None
        if ops:  # the operator's pins, by label_lstm's track keys
            op_keys = track_keys(frame.track_ids[usable], frame.ids[usable])
        first = {} if stale or not key_list else self._first_votes(frame, usable, snap, key_list)
        if (snap is not None or first) and key_list:
            pinned = self._pinned(frame, usable, whole)
            if op_keys is not None:
                pinned = ops.merge(op_keys, np.array(pinned, np.int64)).tolist()
            n_mk = self.context.markerset.n_markers
            votes = None
            if first:  # the geometry's vote of this frame added to its snapshot's
                votes = (
                    snap.lookup(key_list, n_mk)
                    if snap is not None
                    else np.zeros((len(key_list), n_mk), np.float32)
                )
                for j, m in first.items():
                    votes[j, m] += 1.0
                geometry_best = counted_best(votes, p)
            else:
                get, mv, none = snap.best.get, max(p.min_votes, 1e-12), (-1, 0.0)
                geometry_best = [b[0] if (b := get(k, none))[1] >= mv else -1 for k in key_list]
            if not lstm_stands(geometry_best, lstm_list, current, pinned):
                lab_u, conf_u = assign_fused(
                    lstm_u.astype(np.int64),
                    frame.confidences[usable],
                    snap.lookup(key_list, n_mk) if votes is None else votes,
                    np.array(current, np.int64),
                    np.array(pinned, np.int64),
                    p,
                )
                if op_keys is not None:  # the geometry knows nothing of the operator
                    lab_u, conf_u = ops.enforce(op_keys, lab_u, conf_u)
                new = lab_u.tolist()
        revisions = self._revisions(frame, usable, current, new, lstm_list)
        published.update(zip(key_list, new))
        self._seen.update(dict.fromkeys(key_list, self._t))
        self._forget()
        changed = 0 if new is lstm_list else sum(a != b for a, b in zip(new, lstm_list))
        meta: dict = {
            "lstm_labels": frame.labels,
            "fusion": {
                "changed": changed,
                "lag_frames": None if snap is None else frame.number - snap.frame,
                "first_votes": len(first),
            },
        }
        before = frame.meta.get("revisions", ())
        kept = [r for r in before if not str(getattr(r, "reason", "")).startswith(_LSTM_REASON)]
        if revisions or len(kept) != len(before):
            meta["revisions"] = kept + revisions
        if conf_u is None:  # the LSTM's labels stand: nothing to copy
            return frame.evolve(meta_update=meta)
        labels = frame.labels.copy()
        conf = frame.confidences.copy()
        labels[usable] = new
        conf[usable] = conf_u
        labels.flags.writeable = False
        conf.flags.writeable = False
        return frame.evolve(labels=labels, confidences=conf, meta_update=meta)

    def _first_votes(self, frame: Frame, usable, snap, key_list: list) -> dict[int, int]:
        """The geometry's label of this frame (point's place among the usable ones -> label)
        for the identities its votes do not cover yet: every one until it has labelled any
        point of this stream, then those its snapshot does not hold (born since). The one
        vote label_geometry itself adds at this frame, from the same chain (votes.chain), run
        here only in such frames (a tracklet's birth, the first frames of a take)."""
        chain = self.votes.chain if self.votes is not None else None
        if chain is None:
            return {}
        p: FuseParams = self.params  # type: ignore[assignment]
        if snap is None or snap.strongest < max(p.min_votes, 1e-12):
            fresh: list[int] | range = range(len(key_list))
        else:
            rows = snap.rows
            fresh = [j for j, k in enumerate(key_list) if k not in rows]
            if not fresh:
                return {}
        now = chain.label_frame(frame)
        now_u = (now if len(usable) == frame.n else now[usable]).tolist()
        return {j: m for j in fresh if (m := now_u[j]) >= 0}

    def _revisions(self, frame: Frame, usable, current: list, new: list, lstm) -> list[Revision]:
        """A revision for each track whose published label changes from one label."""
        out: list[Revision] = []
        if current == new:
            return out
        names = self.context.markerset.labels
        for j, (old, nl) in enumerate(zip(current, new)):
            if old < 0 or nl == old:
                continue
            i = int(usable[j])
            tid = int(frame.track_ids[i])
            key = tid if tid >= 0 else -(int(frame.ids[i]) + 2)
            if self._operator and self._operator.explains(key, old, nl):
                continue  # the operator's correction, already published as such
            if nl < 0:
                reason = "fuse: label dropped"
            else:
                reason = "fuse: LSTM" if nl == lstm[j] else "fuse: geometry"
            out.append(
                Revision(
                    track_id=key,
                    from_frame=frame.number,
                    old_label=names[old],
                    new_label=names[nl] if nl >= 0 else None,
                    reason=reason,
                )
            )
        return out

    def _forget(self) -> None:
        """Drop tracks unseen for `forget_after_frames` (memory stays bounded)."""
        if self._t % 50:
            return
        horizon = self._t - self.params.forget_after_frames  # type: ignore[attr-defined]
        for k in [k for k, t in self._seen.items() if t < horizon]:
            del self._seen[k], self._published[k]
