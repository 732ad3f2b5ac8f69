"""The geometry labeller of thesis chapter 4 live, beside the LSTM labeller, after publishing.

It never changes `frame.labels` (the published ones: the fuse stage's, from the LSTM's and
this stage's votes of earlier frames). It writes its own labels to `meta["geometry_labels"]`
((n,) int16, -1 unlabelled) and the per-frame disagreement to `meta["disagreement"]` =
{"count", "fraction", "usable"}: usable points where its labels and the published ones differ
(one labels and the other does not, or they give different labels), and their share of the
usable points, so the runtime's stats can publish a disagreement rate.

Each frame runs the chain of section 4.3.3 on the frame's own distances (qtm_live.geometry.live)
from the pelvis the pelvis stage found (`meta["pelvis"].points`, and its carried
`positions` for pelvis markers hidden this frame); the answers are smoothed
by decaying votes per identity (stitched track id, else trajectory id), so one odd frame does
not flip a label. Identities unseen for `forget_s` are dropped (bounded memory). The reference is
the context's calibration trial, else the synthetic swimmer's range of motion (or the T-pose).

After each frame the votes of the frame's identities are published on `self.votes`, a
`qtm_live.fusion.votes.GeometryVotes` that `Pipeline.from_config` hands to the stage whose
config entry says `evidence_from: label_geometry` (the `fuse` stage, before publishing), with
the chain the stage labels with (`votes.chain`, for identities those votes do not cover yet).
"""

from __future__ import annotations

import logging
from typing import Literal

import numpy as np
from pydantic import Field

from qtm_live.frame import Frame
from qtm_live.fusion.votes import GeometryVotes, VoteSnapshot, identity_keys
from qtm_live.geometry.live import FrameChain, missing_roles, pelvis_inputs
from qtm_live.geometry.reference import Reference
from qtm_live.stages.base import Stage, StageParams, register_stage

log = logging.getLogger(__name__)


class GeometryLabelParams(StageParams):
    reference: Literal["synthetic", "tpose"] = "synthetic"  # when the context has no calibration
    vote_half_life_s: float = Field(1.0, gt=0)
    min_votes: float = Field(2.0, ge=0)  # below this an identity's label is this frame's answer
    forget_s: float = Field(5.0, gt=0)
    scale_frames: int = Field(50, ge=1)  # pelvis frames used to size the subject (no calibration)


@register_stage
class GeometryLabelStage(Stage):
    name = "label_geometry"
    Params = GeometryLabelParams
    delay_frames = 0

    def __init__(self, params=None, *, context=None):
        # the channel outlives reset() (its reader holds it), reset only empties it
        self.votes = GeometryVotes()
        super().__init__(params, context=context)

    def reset(self) -> None:
        self.votes.clear()
        p: GeometryLabelParams = self.params  # type: ignore[assignment]
        ms = self.context.markerset
        self.n_markers = ms.n_markers
        rate = float(self.context.rate)
        self.missing = missing_roles(ms)
        if self.missing:
            # A marker set without the swimmer roles the chain reasons about: no cross-check.
            if not getattr(self, "_told", False):
                log.warning(
                    "label_geometry: marker set %s lacks %s: the geometry cross-check is off",
                    ms.name,
                    ", ".join(self.missing),
                )
                self._told = True
            self.votes.set_chain(None)
            return
        if self.context.calibration is not None:
            self.ref = Reference.from_calibration(ms, self.context.calibration)
            self._sized = True
        elif p.reference == "synthetic":
            from qtm_live.geometry.calibration import synthetic_calibration

            self.ref = Reference.from_calibration(
                ms, synthetic_calibration(ms, ms.reference_height_mm, rate), "synthetic swimmer"
            )
            self._sized = False
        else:
            self.ref = Reference.from_markerset(ms)
            self._sized = False
        self._use(FrameChain(self.ref))
        self._decay = 0.5 ** (1.0 / (p.vote_half_life_s * rate))
        self._forget = max(1, round(p.forget_s * rate))
        self._votes: dict[int, np.ndarray] = {}
        self._seen: dict[int, int] = {}
        self._perimeters: list[float] = []
        self._t = 0

    def prepare_calibration(self, calibration):
        """The reference of `calibration` (made now), and the function that switches to it
        keeping every identity's votes (no label flip at a self-calibration switch)."""
        if self.missing:
            return lambda: None
        ref = Reference.from_calibration(self.context.markerset, calibration)
        chain = FrameChain(ref)

        def apply() -> None:
            self.ref = ref
            self._use(chain)
            self._sized, self._perimeters = True, []

        return apply

    def _use(self, chain: FrameChain) -> None:
        """Label with `chain` from now on; the fuse stage asks the same chain (votes.chain)."""
        self.chain = chain
        self.votes.set_chain(chain)

    def _size_subject(self, pos: np.ndarray, pts: list[int]) -> None:
        """Scale the reference once, from the first pelvis frames (the trial is one stature)."""
        a, b, c = (pos[i] for i in pts)
        self._perimeters.append(
            float(np.linalg.norm(a - b) + np.linalg.norm(a - c) + np.linalg.norm(b - c))
        )
        if len(self._perimeters) >= self.params.scale_frames:  # type: ignore[attr-defined]
            k = float(np.clip(np.median(self._perimeters) / self.ref.pelvis_size(), 0.6, 1.4))
            self.ref.scale = k
            self._use(FrameChain(self.ref))
            self._sized = True
            self._perimeters = []

    def step(self, frame: Frame) -> Frame:
        p: GeometryLabelParams = self.params  # type: ignore[assignment]
        if self.missing:
            return frame
        self._t += 1
        usable = frame.flags == 0
        pts, _ = pelvis_inputs(frame)
        if not self._sized and all(i >= 0 for i in pts):
            self._size_subject(frame.positions.astype(np.float64), pts)
        now = self.chain.label_frame(frame)
        keys = identity_keys(frame.track_ids, frame.ids)
        out = np.full(frame.n, -1, dtype=np.int16)
        strength = np.zeros(frame.n)
        seen = np.flatnonzero(usable)
        for i in seen:
            k = int(keys[i])
            v = self._votes.get(k)
            if v is None:
                v = np.zeros(self.n_markers)
            else:
                v = v * self._decay ** (self._t - self._seen[k])
            if now[i] >= 0:
                v[now[i]] += 1.0
            self._votes[k] = v
            self._seen[k] = self._t
            best = int(np.argmax(v))
            if v[best] >= p.min_votes:
                out[i], strength[i] = best, v[best]
            elif now[i] >= 0:
                out[i], strength[i] = now[i], 1.0
        # One point per marker per frame: the identity with the stronger record keeps it.
        for m in np.unique(out[out >= 0]):
            idx = np.flatnonzero(out == m)
            if idx.size > 1:
                keep = idx[int(np.argmax(strength[idx]))]
                out[idx[idx != keep]] = -1
        self.votes.publish(
            VoteSnapshot.build(
                frame.number,
                keys[seen],
                [self._votes[int(k)] for k in keys[seen]]
                if len(seen)
                else np.zeros((0, self.n_markers)),
            )
        )
        if self._t % 64 == 0:
            stale = [k for k, t in self._seen.items() if self._t - t > self._forget]
            for k in stale:
                del self._votes[k], self._seen[k]
        lstm = frame.labels
        differ = usable & (lstm != out) & ((lstm >= 0) | (out >= 0))
        n_usable = int(np.count_nonzero(usable))
        count = int(np.count_nonzero(differ))
        out.flags.writeable = False
        return frame.evolve(
            meta_update={
                "geometry_labels": out,
                "disagreement": {
                    "count": count,
                    "fraction": (count / n_usable) if n_usable else 0.0,
                    "usable": n_usable,
                },
            }
        )
