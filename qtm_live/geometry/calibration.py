"""A calibration trial when the user has none: the synthetic swimmer's range of motion.

Adaptive tolerances need a trial's measured variation. Without a recorded calibration trial,
the synthetic swimmer (qtm_live.synth) performs every action of its repertoire for a moment
(a range-of-motion trial, as labs record before a session) at the subject's height, estimated
from the pelvis triangle's size; its clean labelled positions are the reference. Generated in
process from code, nothing is downloaded.

The trial is performed by the marker set's own body and several varied subjects of that
stature (qtm_live.synth.subject: segment lengths, widths, marker placement, soft tissue), one
after another, so the measured spread of every distance and angle, which the adaptive
tolerances are built from, covers how an unknown subject's body may differ from the marker
set's, while the means stay centred on the marker set's body.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from qtm_live.c3dio import Recording
from qtm_live.markerset import MarkerSet
from qtm_live.synth.subject import MAX_HEIGHT_MM, MIN_HEIGHT_MM

SECONDS_PER_ACTION = 1.5
SEED = 424242  # fixed: every take of a given height gets the same trial
N_SUBJECTS = 4  # varied bodies performing the trial in turn (each for 1 / N_SUBJECTS of it)


def synthetic_calibration(ms: MarkerSet, height_mm: float, rate: float = 100.0) -> Recording:
    """Clean labelled range-of-motion trial of the synthetic swimmer at `height_mm` (cached per
    height in 10 mm steps: the trial is deterministic, so a cached one equals a fresh one)."""
    rec = _cached(ms.model_dump_json(), round(float(height_mm), -1), float(rate))
    return Recording(
        labels=list(rec.labels),
        rate=rec.rate,
        positions=rec.positions.copy(),
        residuals=rec.residuals.copy(),
        first_frame=rec.first_frame,
        source=rec.source,
    )


@lru_cache(maxsize=8)
def _cached(ms_json: str, height_mm: float, rate: float) -> Recording:
    from qtm_live.synth import NoiseConfig, actions, generate_take

    ms = MarkerSet.model_validate_json(ms_json)

    acts = actions()  # every action, transitions included: they bend the trunk most
    height = float(min(MAX_HEIGHT_MM, max(MIN_HEIGHT_MM, height_mm)))
    parts = []
    for k in range(N_SUBJECTS):
        take = generate_take(
            acts,
            [SECONDS_PER_ACTION / N_SUBJECTS] * len(acts),
            SEED + k,
            height_mm=height,
            rate=rate,
            noise=NoiseConfig.off(),
            markerset=ms,
            subject_seed=SEED + k,
        )
        parts.append(take.clean)
    first = parts[0]
    positions = np.concatenate([p.positions for p in parts])
    residuals = np.concatenate([p.residuals for p in parts])
    return Recording(
        labels=list(first.labels),
        rate=first.rate,
        positions=positions,
        residuals=residuals,
        first_frame=first.first_frame,
        source=f"synthetic range of motion, {N_SUBJECTS} subjects",
    )
