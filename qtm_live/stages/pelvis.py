"""Pelvis stage: find SPINE / LWAIST / RWAIST live, keep them, and tell left from right.

Reads the usable points (flags == 0) and their identities (stitched track ids, else trajectory
ids), runs `qtm_live.pelvis.PelvisTracker`, labels the pelvis points it measured (pinned for the
labellers downstream) and publishes `meta["pelvis"]`, a `qtm_live.pelvis.estimate.PelvisEstimate`
(state, this frame's point of each marker, the identities followed, side confidence and
evidence, positions, measured, age_frames, challenges).

`positions` is what the align stage turns into a transform; while no pelvis marker is measured
they are carried by the motion of the points around the pelvis, for `coast_s` (state found),
then held (state lost). All tolerances are thesis values (mm, degrees) scaled to the subject
when the context has a calibration trial.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from qtm_live.calibration import Calibration
from qtm_live.frame import Frame
from qtm_live.markerset import MarkerSet
from qtm_live.pelvis.estimate import META_KEY, IdKind, PelvisEstimate
from qtm_live.pelvis.reference import (
    PelvisReference,
    reference_from_calibration,
    reference_from_markerset,
)
from qtm_live.pelvis.tolerances import Tolerances
from qtm_live.pelvis.tracker import PelvisTracker, TrackerConfig
from qtm_live.pelvis.variation import PelvisSpread, spread_for
from qtm_live.pelvis.window import point_keys
from qtm_live.stages.base import Stage, StageContext, StageParams, register_stage


class PelvisParams(StageParams):
    # Sliding window (seconds): rigidity is judged over it; a triangle needs min_common_s together
    # (at least 3 frames). With nothing tracked a pelvis is reported after start_common_s (at
    # least 3 frames) and verified once it has min_common_s: waiting the whole 0.1 s lost the
    # first 10-20 frames of every take, while a triangle only looking rigid over a few frames
    # (a ghost, a wrong marker set's triangle) fails the full test and is dropped.
    window_s: float = Field(0.2, gt=0)
    min_common_s: float = Field(0.1, gt=0)
    start_common_s: float = Field(0.02, gt=0)
    # Thesis tolerances (table 4-1 / 4-2 / 4-12), mm and degrees, for the marker-set-sized subject.
    sd_distance_mm: float = Field(5.0, gt=0)
    side_mm: float = Field(24.0, gt=0)
    sd_angle_deg: float = Field(3.5, gt=0)
    waist_angle_deg: float = Field(5.0, gt=0)
    spine_angle_deg: float = Field(6.0, gt=0)
    maj_spine_mm: float = Field(145.0, gt=0)
    maj_symmetry_mm: float = Field(89.0, gt=0)
    maj_sww_deg: float = Field(35.4, gt=0)
    maj_ww_deg: float = Field(15.2, gt=0)
    use_majority_axis: bool = True
    # The axis is computed on the emptiest frame of the window; with more points than the marker
    # set plus this many near the candidate, noise was not cleaned and the checks are skipped.
    majority_axis_extra_points: int = Field(4, ge=0)
    pca_radius_mm: float = Field(1100.0, gt=0)
    # Without a calibration the subject is unknown: with `from_variation` the size range and
    # the shape tolerances widen to cover the subjects of the variation model
    # (qtm_live.pelvis.variation); `subject_size_range` overrides the size range it gives.
    from_variation: bool = True
    subject_size_range: tuple[float, float] | None = None
    # Share of the variation model's body-template spread added to the template gate of a new
    # identity after searching `patience_s` in vain (added at once, all of it let the chest
    # triangle of an ASIS subject and the spine-hips triangle of a narrow one pass as pelvis).
    template_spread_share: float = Field(0.25, ge=0, le=1)
    patience_s: float = Field(0.5, ge=0)
    # ... or at once, when its template fits this much better than any other triangle's.
    clear_winner_mm: float = Field(20.0, ge=0)
    # Uncalibrated: how often a tracked pelvis that fits the body poorly is challenged by the
    # other candidates (qtm_live.pelvis.tracker, `challenge_every`); 0 switches it off.
    challenge_s: float = Field(0.1, ge=0)
    # Triangles a search tries against the body, best-shaped first (uncalibrated / calibrated).
    start_candidates_uncalibrated: int = Field(32, ge=1)
    start_candidates: int = Field(8, ge=1)
    challenge_above_mm: float = Field(40.0, ge=0)
    decoy_margin_mm: float = Field(5.0, ge=0)
    # Tracking.
    coast_s: float = Field(0.5, ge=0)
    forget_s: float = Field(5.0, ge=0)
    max_speed_mm_s: float = Field(4000.0, gt=0)
    reacquire_mm: float = Field(40.0, gt=0)
    # Side evidence and the body-template gate (mm, for the marker-set-sized subject).
    template_cap_mm: float = Field(120.0, gt=0)
    template_gate_mm: float = Field(80.0, gt=0)
    # A candidate failing the majority-axis checks is still taken when the body template fits
    # this closely (mean distance, mm): the axis rules assume the thesis's actions.
    template_strong_mm: float = Field(40.0, ge=0)
    template_scale_mm: float = Field(20.0, gt=0)
    translation_scale_mm: float = Field(30.0, gt=0)
    translation_max_gap_s: float = Field(1.0, ge=0)
    travel_min_speed_mm_s: float = Field(400.0, ge=0)
    travel_weight: float = Field(0.3, ge=0)
    # Fast first detection with a calibration trial: a triangle matching the subject's own
    # pelvis within fast_side_mm (or 2.5 measured SDs) and fast_angle_deg (or 2.5 SDs) on
    # fast_common_s together (at least 2 frames), passing the majority-axis checks, whose body
    # template fits within fast_template_mm (the gate is template_gate_mm; a real subject's
    # gait scores 50-65 mm against its own calibration), is reported without waiting for
    # min_common_s. 0 switches it off.
    fast_common_s: float = Field(0.02, ge=0)
    fast_side_mm: float = Field(6.0, gt=0)
    fast_angle_deg: float = Field(3.0, gt=0)
    fast_template_mm: float = Field(70.0, gt=0)
    # Without a calibration (subject size unknown) the short cut is weaker: fast_uncal_common_s
    # together, the marker set's angles within fast_angle_deg and its size-scaled lengths within
    # fast_uncal_side_mm, the majority axis, and the template within template_strong_mm.
    fast_uncal_common_s: float = Field(0.05, ge=0)
    fast_uncal_side_mm: float = Field(12.0, gt=0)
    # Tracking details (qtm_live.pelvis.tracker, motion). A re-acquired point farther than
    # reacquire_tight_mm from its prediction (a ghost beside a hidden marker) is on probation
    # for probation_frames before it is reported.
    reacquire_tight_mm: float = Field(8.0, gt=0)
    probation_frames: int = Field(3, ge=0)
    # Weigh the sides (template, labels, travel) every this many frames of a found pelvis.
    # Every 4th gave the same bench_pelvis figures but twice the wrong labels after a replay
    # loops.
    side_every_frames: int = Field(2, ge=1)
    # Carrying hidden markers: the points that moved rigidly with the pelvis (distance SD
    # below anchor_rigid_sd_mm) and fit it within anchor_fit_mm.
    anchor_fit_mm: float = Field(15.0, gt=0)
    anchor_rigid_sd_mm: float = Field(15.0, gt=0)
    # Point identities the sliding window holds at once.
    max_slots: int = Field(256, ge=1)
    # A challenger takes over when its template fits within challenge_ratio of the tracked
    # pelvis's score, and challenge_gain_mm better.
    challenge_ratio: float = Field(0.8, gt=0, le=1)
    challenge_gain_mm: float = Field(20.0, ge=0)
    set_labels: bool = True


# Size range of an unknown subject without the variation model: a 1.5 m to a 2.0 m swimmer,
# the thesis's subjects.
THESIS_SIZE_RANGE = (0.85, 1.15)


def pelvis_reference(context: StageContext) -> PelvisReference:
    """The subject's pelvis: from the calibration trial when given, else the marker set."""
    if context.calibration is not None:
        return reference_from_calibration(context.calibration, context.markerset)
    return reference_from_markerset(context.markerset)


def thesis_tolerances(p: PelvisParams) -> Tolerances:
    """The tolerances of `p` for the marker-set-sized subject (thesis values by default)."""
    return Tolerances(
        sd_distance_mm=p.sd_distance_mm,
        side_mm=p.side_mm,
        sd_angle_deg=p.sd_angle_deg,
        waist_angle_deg=p.waist_angle_deg,
        spine_angle_deg=p.spine_angle_deg,
        maj_spine_mm=p.maj_spine_mm,
        maj_symmetry_mm=p.maj_symmetry_mm,
        maj_sww_deg=p.maj_sww_deg,
        maj_ww_deg=p.maj_ww_deg,
        pca_radius_mm=p.pca_radius_mm,
    )


def subject_tolerances(
    p: PelvisParams, ref: PelvisReference, spread: PelvisSpread | None
) -> Tolerances:
    """The tolerances of `p` scaled to the subject, widened by the variation model's `spread`
    when the subject is unknown."""
    tol = thesis_tolerances(p).scaled(ref)
    return tol if spread is None else spread.widen(tol)


def tracker_config(
    p: PelvisParams,
    rate: float,
    ref: PelvisReference,
    calibration: Calibration | None,
    markerset: MarkerSet,
    spread: PelvisSpread | None,
) -> TrackerConfig:
    """The tracker's settings from `p`: every duration in seconds becomes frames at `rate`
    here, and the lengths the short cut allows come from the subject's own pelvis when
    calibrated (else from the marker set's, scaled to the unknown subject)."""

    def frames(seconds: float) -> int:
        return round(seconds * rate)

    calibrated = calibration is not None
    size_range = THESIS_SIZE_RANGE if spread is None else spread.size_range
    if p.subject_size_range is not None:
        size_range = (p.subject_size_range[0], p.subject_size_range[1])
    # The cap weighs template against triangle: kept, so the body decides.
    patient_extra = 0.0 if spread is None else p.template_spread_share * spread.template_mm
    window = max(3, frames(p.window_s))
    fast_s = p.fast_common_s if calibrated else p.fast_uncal_common_s
    if calibration is not None:
        sd_d, sd_a = ref.distance_sd, ref.angle_sd
        if calibration.static:
            # A static trial's SDs are noise, not the subject's soft tissue: the short cut
            # allows the largest SDs of a rigid triangle (thesis table 4-1) instead.
            sd_d = max(sd_d, p.sd_distance_mm * ref.scale)
            sd_a = max(sd_a, p.sd_angle_deg)
        fast_side = max(p.fast_side_mm * ref.scale, 2.5 * sd_d)
        fast_angle = max(p.fast_angle_deg, 2.5 * sd_a)
        fast_template = p.fast_template_mm
    else:
        fast_side, fast_angle = p.fast_uncal_side_mm, p.fast_angle_deg
        fast_template = p.template_strong_mm
    return TrackerConfig(
        window_frames=window,
        min_common_frames=min(window, max(3, frames(p.min_common_s))),
        start_min_common_frames=min(window, max(3, frames(min(p.start_common_s, p.min_common_s)))),
        coast_frames=frames(p.coast_s),
        forget_frames=frames(p.forget_s),
        max_speed_mm_s=p.max_speed_mm_s,
        rate=rate,
        reacquire_mm=p.reacquire_mm,
        reacquire_tight_mm=p.reacquire_tight_mm,
        probation_frames=p.probation_frames,
        template_cap_mm=p.template_cap_mm,
        template_gate_mm=p.template_gate_mm,
        completion_gate_mm=p.template_gate_mm,
        patience_frames=frames(p.patience_s) if patient_extra else 0,
        patient_gate_extra_mm=patient_extra,
        clear_winner_mm=p.clear_winner_mm,
        template_strong_mm=p.template_strong_mm,
        template_scale_mm=p.template_scale_mm,
        translation_scale_mm=p.translation_scale_mm,
        translation_max_gap_frames=frames(p.translation_max_gap_s),
        travel_min_speed_mm_s=p.travel_min_speed_mm_s,
        travel_weight=p.travel_weight,
        side_every=p.side_every_frames,
        use_majority_axis=p.use_majority_axis,
        majority_axis_max_points=markerset.n_markers + p.majority_axis_extra_points,
        size_range=(1.0, 1.0) if calibrated else size_range,
        decoy_margin_mm=p.decoy_margin_mm,
        anchor_fit_mm=p.anchor_fit_mm,
        anchor_rigid_sd_mm=p.anchor_rigid_sd_mm,
        max_slots=p.max_slots,
        # The short cut (0 frames: off): at least 2 frames together.
        fast_min_common=max(2, frames(fast_s)) if fast_s > 0 else 0,
        fast_side_mm=fast_side,
        fast_angle_deg=fast_angle,
        fast_template_mm=fast_template,
        challenge_every=0 if calibrated else frames(p.challenge_s),
        start_candidates=p.start_candidates if calibrated else p.start_candidates_uncalibrated,
        challenge_above_mm=p.challenge_above_mm,
        challenge_ratio=p.challenge_ratio,
        challenge_gain_mm=p.challenge_gain_mm,
        template_size_ratios=(1.0,) if spread is None else spread.template_size_ratios(),
    )


@register_stage
class PelvisStage(Stage):
    name = "pelvis"
    Params = PelvisParams
    params: PelvisParams
    delay_frames = 0

    def reset(self) -> None:
        p = self.params
        ctx = self.context
        self.ref = pelvis_reference(ctx)
        # Without a calibration the subject is unknown: the variation model's spread widens
        # the tolerances and gives the size range (`from_variation`).
        spread = spread_for(ctx.markerset) if ctx.calibration is None and p.from_variation else None
        self.tol = subject_tolerances(p, self.ref, spread)
        cfg = tracker_config(p, float(ctx.rate), self.ref, ctx.calibration, ctx.markerset, spread)
        self.tracker = PelvisTracker(self.ref, self.tol, cfg)
        ms = self.context.markerset
        self.label_ids = np.array([ms.index[n] for n in ("SPINE", "LWAIST", "RWAIST")], np.int16)

    def prepare_calibration(self, calibration):
        """The reference, tolerances and tracker settings of `calibration` (made now, on the
        caller's thread), and the function that switches to them keeping what is tracked
        (identities, sides, window): a self-calibration switch without a label flip."""
        from dataclasses import replace

        fresh = PelvisStage(self.params, context=replace(self.context, calibration=calibration))

        def apply() -> None:
            self.ref, self.tol = fresh.ref, fresh.tol
            self.tracker.retune(fresh.tracker.ref, fresh.tracker.tol, fresh.tracker.cfg)

        return apply

    def step(self, frame: Frame) -> Frame:
        # Excluded by cleaning, or not a position at all (a source may pass NaN for a gap).
        fin = np.isfinite(frame.positions)
        usable = np.flatnonzero((frame.flags == 0) & fin[:, 0] & fin[:, 1] & fin[:, 2])
        labels_in = frame.labels[usable]
        have_labels = np.count_nonzero(labels_in >= 0) > 0
        res = self.tracker.step(
            point_keys(frame, usable),
            frame.positions[usable],
            labels_in if have_labels else None,
            self.context.markerset.index if have_labels else None,
        )
        at = usable.tolist()
        s_, l_, r_ = (at[i] if i >= 0 else -1 for i in res.points)
        # Keys back to the ids they came from: even keys are track ids, odd trajectory ids.
        ids = [(-1 if k < 0 else (k // 2 if k % 2 == 0 else (k - 1) // 2)) for k in res.keys]
        kinds: list[IdKind] = [
            "none" if k < 0 else ("track" if k % 2 == 0 else "trajectory") for k in res.keys
        ]
        positions = res.positions  # the tracker's own copy, made for this frame
        if positions is not None:
            positions.flags.writeable = False
        estimate = PelvisEstimate(
            state=res.state,
            points=(s_, l_, r_),
            track_ids=(ids[0], ids[1], ids[2]),
            id_kinds=(kinds[0], kinds[1], kinds[2]),
            side_confidence=float(res.side_confidence),
            side_evidence=res.side_evidence,
            positions=positions,
            measured=int(res.measured),
            age_frames=int(res.age_frames),
            challenges=int(res.challenges),
        )
        points = estimate.points
        changes: dict = {"meta_update": {META_KEY: estimate}}
        if self.params.set_labels and any(p >= 0 for p in points):
            labels = frame.labels.copy()
            conf = frame.confidences.copy()
            for role, p in enumerate(points):
                if p < 0:
                    continue
                labels[p] = self.label_ids[role]
                conf[p] = 0.99 if role == 0 else max(0.5, res.side_confidence) * 0.99
            # Read-only: the frame takes them as they are instead of copying them again.
            labels.flags.writeable = False
            conf.flags.writeable = False
            changes["labels"] = labels
            changes["confidences"] = conf
        return frame.evolve(**changes)
