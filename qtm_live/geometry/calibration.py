"""A calibration trial when the user has none: the synthetic swimmer's range of motion.

Adaptive tolerances need a trial's measured variation. Without a recorded calibration trial,
the synthetic swimmer (qtm_live.synth) performs every action of its repertoire for a moment
(a range-of-motion trial, as labs record before a session) at the subject's height, estimated
from the pelvis triangle's size; its clean labelled positions are the reference. Generated in
process from code, nothing is downloaded.
"""

from __future__ import annotations

from functools import lru_cache

from qtm_live.c3dio import Recording
from qtm_live.markerset import MarkerSet

SECONDS_PER_ACTION = 1.5
SEED = 424242  # fixed: every take of a given height gets the same trial


def synthetic_calibration(ms: MarkerSet, height_mm: float, rate: float = 100.0) -> Recording:
    """Clean labelled range-of-motion trial of the synthetic swimmer at `height_mm` (cached per
    height in 10 mm steps: the trial is deterministic, so a cached one equals a fresh one)."""
    rec = _cached(ms.model_dump_json(), round(float(height_mm), -1), float(rate))
    return Recording(labels=list(rec.labels), rate=rec.rate, positions=rec.positions.copy(),
                     residuals=rec.residuals.copy(), first_frame=rec.first_frame, source=rec.source)


@lru_cache(maxsize=8)
def _cached(ms_json: str, height_mm: float, rate: float) -> Recording:
    from qtm_live.synth import NoiseConfig, actions, generate_take

    ms = MarkerSet.model_validate_json(ms_json)

    acts = actions()  # every action, transitions included: they bend the trunk most
    height = float(min(2000.0, max(1500.0, height_mm)))
    take = generate_take(acts, [SECONDS_PER_ACTION] * len(acts), SEED, height_mm=height, rate=rate,
                         noise=NoiseConfig.off(), markerset=ms)
    return take.clean
