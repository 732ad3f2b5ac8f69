"""Named sets of synthetic takes: the default set, a held-out set, and random training specs.

`DEFAULT_SET` mirrors the ten underwater takes of thesis table 5-2 (one per action family,
5-15 s each, fixed seeds); `HELDOUT_SET` covers every family again with other seeds, chains and
heights, for the labeller's held-out test; `HELDOUT_SUBJECTS_SET` is the same by ten varied
bodies of 1.2-2.0 m; `TRAINING_SPECS(seed)` yields endless random takes (all actions, free
orientation, random varied subjects, noise rates varied per take) for training.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from qtm_live.markerset import MarkerSet
from qtm_live.synth.config import NoiseConfig
from qtm_live.synth.motions import ACTIONS
from qtm_live.synth.subject import MAX_HEIGHT_MM, MIN_HEIGHT_MM
from qtm_live.synth.take import SynthTake, generate_take


class TakeSpec(BaseModel):
    """Everything `generate_take` needs to rebuild one take exactly."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    actions: list[str]
    seconds: list[float]
    seed: int
    height_mm: float = Field(1750.0, ge=MIN_HEIGHT_MM, le=MAX_HEIGHT_MM)
    subject_seed: int | None = None  # a varied body (qtm_live.synth.subject); None: nominal
    rate: float = 100.0
    stroke_rate: float | None = None
    speed: float | None = None
    noise: NoiseConfig | None = None

    @property
    def duration(self) -> float:
        return float(sum(self.seconds))

    def generate(self, markerset: MarkerSet | None = None) -> SynthTake:
        take = generate_take(
            self.actions,
            self.seconds,
            self.seed,
            height_mm=self.height_mm,
            rate=self.rate,
            noise=self.noise,
            stroke_rate=self.stroke_rate,
            speed=self.speed,
            markerset=markerset,
            subject_seed=self.subject_seed,
        )
        take.info["name"] = self.name
        return take


def _noise(**parts) -> NoiseConfig:
    return NoiseConfig.model_validate(parts)


# Take 7 of the thesis: both hands dropped and a 4-marker L-frame; take 10: a 5-marker L-frame.
_T7 = _noise(
    dropped={"markers": ["LHAND", "RHAND"]}, extraneous={"probability": 1.0, "n_markers": 4}
)
_T10 = _noise(extraneous={"probability": 1.0, "n_markers": 5})
_NO_X = _noise(extraneous={"probability": 0.0})

DEFAULT_SET: list[TakeSpec] = [
    TakeSpec(
        name="d01_treading_clap",
        actions=["treading_clap", "to_horizontal", "float_supine"],
        seconds=[5, 2.5, 3.5],
        seed=101,
        height_mm=1720,
        noise=_NO_X,
    ),
    TakeSpec(
        name="d02_front_crawl",
        actions=["front_crawl", "turn", "front_crawl"],
        seconds=[4.5, 2.5, 5],
        seed=102,
        height_mm=1800,
        noise=_NO_X,
    ),
    TakeSpec(
        name="d03_descent_head_down",
        actions=["descent_head_down", "to_horizontal", "float_supine"],
        seconds=[3, 2, 2.5],
        seed=103,
        height_mm=1650,
        noise=_NO_X,
    ),
    TakeSpec(
        name="d04_butterfly_down",
        actions=["butterfly_down", "roll", "float_supine"],
        seconds=[3, 3, 2],
        seed=104,
        height_mm=1760,
        noise=_NO_X,
    ),
    TakeSpec(
        name="d05_turn_roll",
        actions=["front_crawl_down", "turn", "to_vertical", "ascent_head_up"],
        seconds=[2.5, 2.5, 1.5, 2],
        seed=115,
        height_mm=1700,
        noise=_NO_X,
    ),
    TakeSpec(
        name="d06_breaststroke",
        actions=["breaststroke", "breaststroke_down", "to_vertical"],
        seconds=[4, 3, 2],
        seed=106,
        height_mm=1580,
        noise=_NO_X,
    ),
    TakeSpec(
        name="d07_walk_floor",
        actions=["walk_floor", "knee_bend_jump"],
        seconds=[3, 2],
        seed=107,
        height_mm=1850,
        noise=_T7,
    ),
    TakeSpec(
        name="d08_knee_bend_jump",
        actions=["knee_bend_jump", "to_horizontal", "float_prone"],
        seconds=[4, 2, 2],
        seed=108,
        height_mm=1900,
        noise=_NO_X,
    ),
    TakeSpec(
        name="d09_backstroke",
        actions=["backstroke", "turn", "backstroke"],
        seconds=[3.5, 1.5, 3.5],
        seed=109,
        height_mm=1690,
        noise=_NO_X,
    ),
    TakeSpec(
        name="d10_float",
        actions=["treading_clap", "to_horizontal", "float_supine", "dolphin_kick"],
        seconds=[2, 2, 1.5, 1.5],
        seed=110,
        height_mm=1620,
        noise=_T10,
    ),
]

HELDOUT_SET: list[TakeSpec] = [
    TakeSpec(
        name="h01_front_crawl",
        actions=["front_crawl", "roll", "front_crawl"],
        seconds=[4, 3, 4],
        seed=9001,
        height_mm=1540,
    ),
    TakeSpec(
        name="h02_backstroke",
        actions=["backstroke", "to_vertical", "treading_clap"],
        seconds=[5, 2, 3],
        seed=9002,
        height_mm=1960,
    ),
    TakeSpec(
        name="h03_breaststroke",
        actions=["breaststroke_down", "to_horizontal", "breaststroke"],
        seconds=[4, 2, 4],
        seed=9003,
        height_mm=1700,
    ),
    TakeSpec(
        name="h04_butterfly",
        actions=["butterfly", "turn", "dolphin_kick"],
        seconds=[4, 2, 4],
        seed=9004,
        height_mm=1820,
    ),
    TakeSpec(
        name="h05_treading",
        actions=["ascent_head_up", "treading_clap"],
        seconds=[3, 6],
        seed=9005,
        height_mm=1610,
    ),
    TakeSpec(
        name="h06_float",
        actions=["float_prone", "roll", "float_supine"],
        seconds=[3, 3, 3],
        seed=9006,
        height_mm=1750,
    ),
    TakeSpec(
        name="h07_vertical",
        actions=["to_head_down", "descent_head_down", "to_vertical", "ascent_head_up"],
        seconds=[2, 3, 2, 3],
        seed=9007,
        height_mm=1880,
    ),
    TakeSpec(
        name="h08_turn_roll",
        actions=["front_crawl", "turn", "roll", "backstroke"],
        seconds=[3, 2, 3, 3],
        seed=9008,
        height_mm=1660,
    ),
    TakeSpec(
        name="h09_walk",
        actions=["walk_floor", "turn", "walk_floor"],
        seconds=[4, 2, 4],
        seed=9009,
        height_mm=1790,
        noise=_noise(extraneous={"probability": 1.0}),
    ),
    TakeSpec(
        name="h10_jump",
        actions=["knee_bend_jump", "to_horizontal", "front_crawl"],
        seconds=[4, 2, 4],
        seed=9010,
        height_mm=1570,
    ),
]

# Actions that need the floor come first in a chain (after a swim the swimmer is mid-water).
_FLOOR = ("walk_floor", "knee_bend_jump")


def upper_noise() -> NoiseConfig:
    """Noise at the upper end of thesis table 5-3 (its worst take): about 5 tracklets for a
    marker, 30 noise points, a 5-marker L-frame and a dropped ankle in a 10 s take."""
    base = NoiseConfig()
    return _noise(
        occlusion={"events_per_marker_s": base.occlusion.events_per_marker_s * 3.0},
        ghosts={"per_10s": base.ghosts.per_10s * 4.0},
        duplicates={"per_10s": base.duplicates.per_10s * 3.0},
        outliers={"per_10s": base.outliers.per_10s * 4.0},
        extraneous={"probability": 1.0, "n_markers": 5},
        dropped={"markers": ["LANKLE"]},
        jitter={"sd_mm": 1.0},
    )


def training_spec(seed: int, index: int = 0) -> TakeSpec:
    """One random take: 1-4 actions of any family, a random subject (stature 1100-2100 mm and
    the body variation of qtm_live.synth.subject) and noise rates from none up to beyond the
    worst take of thesis table 5-3."""
    rng = np.random.default_rng([int(seed), int(index)])
    swim = [a for a in ACTIONS if a not in _FLOOR]
    n = int(rng.integers(1, 5))
    acts = [str(a) for a in rng.choice(swim, size=n)]
    if rng.random() < 0.2:
        acts.insert(0, str(rng.choice(_FLOOR)))
    secs = [float(round(rng.uniform(2.0, 6.0), 1)) for _ in acts]
    k = lambda lo=0.3, hi=3.0: float(rng.uniform(lo, hi))
    base = NoiseConfig()
    noise = _noise(
        occlusion={"events_per_marker_s": base.occlusion.events_per_marker_s * k()},
        ghosts={"per_10s": base.ghosts.per_10s * k(0, 4)},
        duplicates={"per_10s": base.duplicates.per_10s * k(0, 3)},
        outliers={"per_10s": base.outliers.per_10s * k(0, 4)},
        extraneous={"probability": 0.4},
        jitter={"sd_mm": float(rng.uniform(0.3, 1.0))},
    )
    return TakeSpec(
        name=f"train_{seed}_{index:05d}",
        actions=acts,
        seconds=secs,
        seed=int(rng.integers(2**31)),
        height_mm=float(round(rng.uniform(MIN_HEIGHT_MM, MAX_HEIGHT_MM))),
        subject_seed=int(rng.integers(2**31)),
        noise=noise,
    )


# Held-out subjects: the held-out chains again, each by a new varied body (subject seeds no
# training spec draws in practice), statures spread over 1.2-2.0 m, every other take with an
# L-frame of extraneous markers.
HELDOUT_SUBJECTS_SET: list[TakeSpec] = [
    spec.model_copy(
        update={
            "name": spec.name.replace("h", "s", 1),
            "subject_seed": 7001 + i,
            "height_mm": 1200.0 + 800.0 * i / (len(HELDOUT_SET) - 1),
            "noise": _noise(extraneous={"probability": 1.0 if i % 2 == 0 else 0.0}),
        }
    )
    for i, spec in enumerate(HELDOUT_SET)
]


def TRAINING_SPECS(seed: int, count: int | None = None) -> Iterator[TakeSpec]:
    """Random training specs from `seed` (endless unless `count` is given), reproducible."""
    i = 0
    while count is None or i < count:
        yield training_spec(seed, i)
        i += 1


def generate_set(
    specs: Iterable[TakeSpec], markerset: MarkerSet | None = None
) -> Iterator[tuple[str, SynthTake]]:
    """(name, take) for every spec, generated lazily."""
    for spec in specs:
        yield spec.name, spec.generate(markerset)


NAMED_SETS = {"default": DEFAULT_SET, "heldout": HELDOUT_SET, "subjects": HELDOUT_SUBJECTS_SET}
