"""Subject variation: one synthetic body per `subject_seed`, drawn from people, not from one body.

A `Subject` changes the marker set's stature-scaled body in the ways real swimmers differ. The
ranges (each drawn independently per subject; normal draws are clipped at the stated bound):

- **Stature** 1100-2100 mm (`SubjectVariation.height_range_mm`): a 7-year-old child to a tall
  adult swimmer (CDC growth charts, 50th percentile at 7 years about 1220 mm; elite swimmers
  up to about 2000 mm). Drawn uniformly when a subject seed is given without a height.
- **Segment lengths** relative to stature, each segment independently: SD 5 %, clipped at
  +-12 %. de Leva (1996) and Winter (2009) give segment lengths as stature fractions with
  coefficients of variation of 4-6 % between adults (ANSUR II, Gordon et al. 2014, shows
  the same spread for arm and leg lengths); children's limbs are shorter relative to stature,
  which the clipped tail covers.
- **Left/right asymmetry** of every paired segment: SD 1.5 %, clipped at +-4 % (bilateral
  limb-length differences of healthy adults are 0.5-2 %, Knutson 2005).
- **Pelvis and shoulder widths** (bi-iliac and biacromial breadth over stature): SD 8 %,
  clipped at +-20 % (ANSUR II CVs of 5-7 %, wider across sexes and ages).
- **Girth** of every segment (how far a skin marker sits from the bone): SD 6 %, clipped at
  +-15 %, one factor per subject.
- **Marker placement** over the skin, per marker and subject: a tangential shift of SD 12 mm,
  clipped at 30 mm (landmark palpation repeatability of 10-25 mm between examiners, Della Croce
  et al. 1999; marker placement differences across labs up to about 30 mm, Gorton et al. 2009).
  Pelvis markers sit on bony landmarks that are palpated more repeatably (ASIS, PSIS, iliac
  crest: 5-15 mm between examiners, Della Croce 1999): SD 8 mm, clipped at 20 mm. A marker
  set may widen a marker's spread (`placement_sd_mm` in its YAML) where labs disagree on it,
  and give a marker a wand (`standoff_mm: [low, high]`: Plug-in Gait's thigh and tibia
  markers are often on 50-100 mm wands; Davis et al. 1991), and let a marker's height on its
  segment range over what labs do (`along_mm: [low, high]`, drawn uniformly per subject and
  side: the Plug-in Gait tibia marker is placed "over the lower third of the shank" by the
  Vicon Plug-in Gait reference guide, half way down by others, and left and right at
  different heights by labs whose auto-labelling needs the asymmetry; the ISB take in
  ../shared has its right tibia wand at 68 % of the shank, its left at 47 %).
- **Soft-tissue motion** that follows the joint angles: each marker moves by
  `amplitude * (R_joint - I) @ direction` in its segment's frame, amplitude up to 6 mm per
  radian of the segment's rotation against its parent (skin-marker artefacts of a few mm on the
  trunk and shank, larger on the thigh, Leardini et al. 2005; thigh markers get twice the
  amplitude).

`Subject.nominal(height)` is the marker set's own body scaled by stature (no variation): the
body every take used before subjects existed, kept for the fixed default and held-out sets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

MIN_HEIGHT_MM = 1100.0
MAX_HEIGHT_MM = 2100.0
PAIRED = ("upper_arm", "forearm", "hand", "thigh", "shank", "foot")
UNPAIRED = ("pelvis", "thorax", "head")


class SubjectVariation(BaseModel):
    """The ranges subjects are drawn from (fractions are relative SDs and clip bounds)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    height_range_mm: tuple[float, float] = (MIN_HEIGHT_MM, MAX_HEIGHT_MM)
    segment_sd: float = Field(0.05, ge=0)
    segment_max: float = Field(0.12, ge=0)
    asymmetry_sd: float = Field(0.015, ge=0)
    asymmetry_max: float = Field(0.04, ge=0)
    width_sd: float = Field(0.08, ge=0)
    width_max: float = Field(0.20, ge=0)
    girth_sd: float = Field(0.06, ge=0)
    girth_max: float = Field(0.15, ge=0)
    placement_sd_mm: float = Field(12.0, ge=0)
    placement_max_mm: float = Field(30.0, ge=0)
    bony_placement_sd_mm: float = Field(8.0, ge=0)  # markers on the pelvis segment
    bony_placement_max_mm: float = Field(20.0, ge=0)
    soft_tissue_max_mm: float = Field(6.0, ge=0)  # per radian of joint rotation
    thigh_soft_tissue_gain: float = Field(2.0, ge=0)


DEFAULT_VARIATION = SubjectVariation()


@dataclass(frozen=True)
class Subject:
    """One subject: stature and the factors that make its body differ from the nominal one."""

    height_mm: float
    seed: int | None = None
    segment_scale: dict[str, float] = field(default_factory=dict)  # body segment -> length factor
    pelvis_width: float = 1.0
    shoulder_width: float = 1.0
    girth: float = 1.0
    placement_mm: np.ndarray | None = None  # (markers, 2) tangential shift, two skin axes
    soft_tissue_mm: np.ndarray | None = None  # (markers,) amplitude per radian
    soft_direction: np.ndarray | None = None  # (markers, 3) unit directions in the segment
    standoff_mm: np.ndarray | None = None  # (markers,) off the skin along its normal (wands)
    along_mm: np.ndarray | None = None  # (markers,) along the segment, away from its joint

    @classmethod
    def nominal(cls, height_mm: float) -> Subject:
        return cls(height_mm=float(height_mm))

    @property
    def varied(self) -> bool:
        return self.seed is not None

    def length(self, segment: str) -> float:
        return float(self.segment_scale.get(segment, 1.0))

    def describe(self) -> str:
        """One line for logs and `synth` output."""
        if not self.varied:
            return f"nominal body, {self.height_mm:.0f} mm"
        lengths = ", ".join(f"{k} {100 * (v - 1):+.0f}%" for k, v in self.segment_scale.items())
        return (
            f"subject {self.seed}: {self.height_mm:.0f} mm, pelvis width {100 * (self.pelvis_width - 1):+.0f}%, "
            f"shoulders {100 * (self.shoulder_width - 1):+.0f}%, girth {100 * (self.girth - 1):+.0f}%; {lengths}"
        )


def _clipped(rng: np.random.Generator, sd: float, bound: float, size=None):
    return np.clip(rng.normal(0.0, sd, size), -bound, bound)


def draw_subject(
    seed: int,
    n_markers: int,
    height_mm: float | None = None,
    variation: SubjectVariation = DEFAULT_VARIATION,
    thigh_markers: np.ndarray | None = None,
    placement_sd_mm: np.ndarray | None = None,
    pelvis_markers: np.ndarray | None = None,
    standoff_mm: list[tuple[float, float] | None] | None = None,
    along_mm: list[tuple[float, float] | None] | None = None,
) -> Subject:
    """The subject of `seed` (stature drawn from the range unless `height_mm` is given).

    `thigh_markers` (bool, per marker) gets the larger soft-tissue amplitude;
    `placement_sd_mm` (per marker) replaces the variation's placement SD where a marker set
    says its labs place a marker less consistently (the clip stays at 2.5 SDs); `standoff_mm`
    (per marker, a low-high range or None) lifts a wand-mounted marker off the skin; `along_mm`
    (the same) moves a marker along its segment (mm at the marker set's stature)."""
    rng = np.random.default_rng([int(seed), 0x5B1EC7])
    lo, hi = variation.height_range_mm
    height = float(rng.uniform(lo, hi))  # drawn always, so the other draws do not depend on it
    if height_mm is not None:
        height = float(height_mm)
    check_height(height)
    v = variation
    scale: dict[str, float] = {}
    for seg in UNPAIRED:
        scale[seg] = 1.0 + float(_clipped(rng, v.segment_sd, v.segment_max))
    for seg in PAIRED:
        base = float(_clipped(rng, v.segment_sd, v.segment_max))
        asym = float(_clipped(rng, v.asymmetry_sd, v.asymmetry_max))
        scale[f"left_{seg}"] = 1.0 + base + asym / 2
        scale[f"right_{seg}"] = 1.0 + base - asym / 2
    pelvis_w = 1.0 + float(_clipped(rng, v.width_sd, v.width_max))
    shoulder_w = 1.0 + float(_clipped(rng, v.width_sd, v.width_max))
    girth = 1.0 + float(_clipped(rng, v.girth_sd, v.girth_max))
    sd = (
        np.full(n_markers, v.placement_sd_mm)
        if placement_sd_mm is None
        else np.asarray(placement_sd_mm, float)
    )
    bound = np.where(sd > v.placement_sd_mm, 2.5 * sd, v.placement_max_mm)
    if pelvis_markers is not None:
        bony = np.asarray(pelvis_markers, bool) & (sd <= v.placement_sd_mm)
        sd = np.where(bony, v.bony_placement_sd_mm, sd)
        bound = np.where(bony, v.bony_placement_max_mm, bound)
    bound = bound[:, None]
    shift = rng.normal(0.0, 1.0, (n_markers, 2)) * sd[:, None]
    norm = np.linalg.norm(shift, axis=1, keepdims=True)
    shift *= np.minimum(1.0, bound / np.maximum(norm, 1e-9))
    amp = rng.uniform(0.0, v.soft_tissue_max_mm, n_markers)
    if thigh_markers is not None:
        amp = np.where(thigh_markers, amp * v.thigh_soft_tissue_gain, amp)
    direction = rng.normal(size=(n_markers, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    # Drawn last, and only for markers that have a range: other draws stay as they were.
    stand = np.zeros(n_markers)
    for i, rng_mm in enumerate(standoff_mm or []):
        if rng_mm is not None:
            stand[i] = rng.uniform(*rng_mm)
    along = np.zeros(n_markers)
    for i, rng_mm in enumerate(along_mm or []):
        if rng_mm is not None:
            along[i] = rng.uniform(*rng_mm)
    return Subject(
        height, int(seed), scale, pelvis_w, shoulder_w, girth, shift, amp, direction, stand, along
    )


def check_height(height_mm: float) -> None:
    if not MIN_HEIGHT_MM <= height_mm <= MAX_HEIGHT_MM:
        raise ValueError(
            f"height_mm {height_mm:g} outside the supported {MIN_HEIGHT_MM:.0f}-{MAX_HEIGHT_MM:.0f} mm"
        )
