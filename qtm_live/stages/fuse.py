"""Stage `fuse`: the published labels from the LSTM's and the geometry labeller's evidence.

Runs right after `label_lstm`, before publishing. The geometry labeller (`label_geometry`)
runs after publishing, off the latency path, and leaves its per-track votes in a
`qtm_live.fusion.votes.GeometryVotes`, which `Pipeline.from_config` hands to this stage
(`evidence_from: label_geometry` in configs/pipeline.yaml). At frame t the stage reads the
votes of frame t - `lag_frames` (1 by default: the frame published just before; live, older
ones if the geometry has fallen further behind, never newer) and applies the rule of
`qtm_live.fusion.rule` per track, with hysteresis on the label each track was published with.
Offline (`qtm-live label`, qtm_live.offline) every frame's geometry step runs before the next
frame, so the lag there is exactly `lag_frames`, the same as live when the geometry keeps up.

With no votes wired (the stage built alone) it passes frames through; with a channel that
has no snapshot of this stream old enough yet (the first frame of a take, a marker set the
geometry cannot label) the LSTM's labels are published as they are. The LSTM's own labels stay on the frame in
`meta["lstm_labels"]` ((n,) int16) and `meta["fusion"]` says how many labels the geometry
changed and the lag used. Label revisions of the published labels replace the LSTM's.
"""

from __future__ import annotations

import numpy as np

from qtm_live.errors import ConfigError
from qtm_live.frame import Frame
from qtm_live.fusion.rule import FuseParams, fuse_labels
from qtm_live.fusion.votes import GeometryVotes, identity_keys
from qtm_live.session import Revision
from qtm_live.stages.base import Stage, register_stage

_LSTM_REASON = "label_lstm:"


@register_stage
class FuseStage(Stage):
    name = "fuse"
    Params = FuseParams

    def __init__(self, params=None, *, context=None):
        self.votes: GeometryVotes | None = None
        super().__init__(params, context=context)

    def connect(self, source: Stage) -> None:
        """Take the geometry votes of `source` (wired by Pipeline.from_config)."""
        votes = getattr(source, "votes", None)
        if not isinstance(votes, GeometryVotes):
            raise ConfigError(f"fuse: stage {source.name!r} publishes no geometry votes")
        self.votes = votes

    def reset(self) -> None:
        ms = self.context.markerset
        self._pins = [ms.index.get(n, -1) for n in ("SPINE", "LWAIST", "RWAIST")]
        self._published: dict[int, int] = {}  # identity -> label published last time seen
        self._seen: dict[int, int] = {}
        self._t = 0
        # The first frame number of this stream: votes of older frames are another stream's
        # (live, the worker may still publish a few of those after the pipeline reset).
        self._start: int | None = None

    def _pinned(self, frame: Frame) -> np.ndarray:
        pinned = np.full(frame.n, -1, np.int64)
        pel = frame.meta.get("pelvis")
        pts = [int(i) for i in (pel.get("points") or [])] if hasattr(pel, "get") else []
        if len(pts) == 3:
            for i, m in zip(pts, self._pins):
                if 0 <= i < frame.n and m >= 0:
                    pinned[i] = m
        return pinned

    def step(self, frame: Frame) -> Frame:
        if self.votes is None:
            return frame
        p: FuseParams = self.params  # type: ignore[assignment]
        self._t += 1
        n_mk = self.context.markerset.n_markers
        keys = identity_keys(frame.track_ids, frame.ids)
        usable = np.flatnonzero(frame.flags == 0)
        lstm = frame.labels.astype(np.int64)
        labels, conf = lstm.copy(), frame.confidences.copy()
        if self._start is None:
            self._start = frame.number
        snap = self.votes.at(frame.number, p.lag_frames)
        if snap is not None and snap.frame < self._start:
            snap = None
        changed = 0
        if snap is not None and len(usable):
            uk = keys[usable]
            current = np.fromiter(
                (self._published.get(k, -1) for k in uk.tolist()), np.int64, len(uk)
            )
            lab_u, conf_u = fuse_labels(
                lstm[usable],
                frame.confidences[usable],
                snap.lookup(uk, n_mk),
                current,
                self._pinned(frame)[usable],
                p,
            )
            labels[usable], conf[usable] = lab_u, conf_u
            changed = int(np.count_nonzero(lab_u != lstm[usable]))
        revisions = self._remember(frame, keys, usable, labels)
        meta: dict = {
            "lstm_labels": frame.labels,
            "fusion": {
                "changed": changed,
                "lag_frames": None if snap is None else frame.number - snap.frame,
            },
        }
        old = [
            r
            for r in frame.meta.get("revisions", ())
            if not str(getattr(r, "reason", "")).startswith(_LSTM_REASON)
        ]
        if revisions or len(old) != len(frame.meta.get("revisions", ())):
            meta["revisions"] = old + revisions
        out = labels.astype(np.int16)
        out.flags.writeable = False
        conf.flags.writeable = False
        return frame.evolve(labels=out, confidences=conf, meta_update=meta)

    def _remember(
        self, frame: Frame, keys: np.ndarray, usable: np.ndarray, labels: np.ndarray
    ) -> list[Revision]:
        """Record each usable track's published label; revisions where one changes."""
        names = self.context.markerset.labels
        revisions = []
        lstm = frame.labels
        for i in usable.tolist():
            k, new = int(keys[i]), int(labels[i])
            old = self._published.get(k, -1)
            if old >= 0 and new != old:
                tid = int(frame.track_ids[i])
                reason = (
                    "fuse: label dropped"
                    if new < 0
                    else ("fuse: LSTM" if new == lstm[i] else "fuse: geometry")
                )
                revisions.append(
                    Revision(
                        track_id=tid if tid >= 0 else -(int(frame.ids[i]) + 2),
                        from_frame=frame.number,
                        old_label=names[old],
                        new_label=names[new] if new >= 0 else None,
                        reason=reason,
                    )
                )
            self._published[k] = new
            self._seen[k] = self._t
        if self._t % 50 == 0:
            horizon = self._t - self.params.forget_after_frames  # type: ignore[attr-defined]
            for k in [k for k, t in self._seen.items() if t < horizon]:
                del self._seen[k], self._published[k]
        return revisions
