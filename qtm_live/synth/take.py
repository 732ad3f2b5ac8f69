"""`generate_take`: a synthetic raw take with its clean positions and ground truth.

Motion (chain.generate_motion) and noise (noise.apply_noise) draw from separate random streams
spawned from the seed, so switching a noise part on or off leaves the motion unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from qtm_live.c3dio import Recording, write_c3d
from qtm_live.markerset import MarkerSet, load_markerset
from qtm_live.synth.chain import Motion, generate_motion
from qtm_live.synth.config import NoiseConfig
from qtm_live.synth.export import clean_recording, raw_recording
from qtm_live.synth.noise import NoiseResult, Track, apply_noise
from qtm_live.truth import Truth, truth_path


@dataclass
class SynthTake:
    """A raw QTM-style export, the clean labelled positions and the truth that links them."""

    raw: Recording
    clean: Recording
    truth: Truth
    tracks: list[Track] = field(default_factory=list, repr=False)  # in raw file order
    dropped: list[str] = field(default_factory=list)
    motion: Motion | None = field(default=None, repr=False)
    info: dict = field(default_factory=dict)

    def frames(self):
        """The raw take as pipeline `Frame`s (ids = raw point index), without writing a file."""
        from qtm_live.c3dio import recording_frames

        return recording_frames(self.raw)

    def write(self, path: str | Path) -> tuple[Path, Path, Path]:
        """Write `X.c3d` (raw), `X.truth.csv` and `X.clean.c3d` beside it; returns the paths."""
        path = Path(path)
        if path.suffix.lower() != ".c3d":
            path = path.with_name(path.name + ".c3d")
        stem = path.name[: -len(path.suffix)]
        clean_path = path.with_name(stem + ".clean.c3d")
        tpath = truth_path(path)
        write_c3d(path, self.raw)
        self.truth.write(tpath)
        write_c3d(clean_path, self.clean)
        return path, tpath, clean_path


def _streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    motion_ss, noise_ss = np.random.SeedSequence(int(seed)).spawn(2)
    return np.random.default_rng(motion_ss), np.random.default_rng(noise_ss)


def take_from_markers(
    markers: np.ndarray,
    rate: float,
    labels: list[str],
    rng: np.random.Generator,
    noise: NoiseConfig | None,
    normals: np.ndarray | None = None,
    source: str = "synth",
) -> tuple[SynthTake, NoiseResult]:
    """Noise + export for clean labelled positions (shared by synthesis and corruption)."""
    noise = noise or NoiseConfig()
    result = apply_noise(markers, rate, labels, rng, noise, normals)
    raw, truth = raw_recording(
        result.tracks, markers.shape[0], rate, labels, rng, noise.shuffle, source
    )
    clean = clean_recording(markers, rate, labels, result.dropped, source)
    ordered = _tracks_in_file_order(result.tracks, truth, raw)
    take = SynthTake(raw, clean, truth, ordered, [labels[j] for j in result.dropped])
    return take, result


def _tracks_in_file_order(tracks: list[Track], truth: Truth, raw: Recording) -> list[Track]:
    # raw_recording records which track went to which column in raw.extra["order"].
    perm = raw.extra.get("order")
    return [tracks[k] for k in perm] if perm is not None else list(tracks)


def generate_take(
    actions: list[str] | str,
    seconds: float | list[float],
    seed: int,
    *,
    height_mm: float = 1750,
    rate: float = 100.0,
    noise: NoiseConfig | None = None,
    stroke_rate=None,
    speed=None,
    markerset: MarkerSet | None = None,
    subject_seed: int | None = None,
) -> SynthTake:
    """A synthetic raw take of a chain of actions (names from `actions()`), reproducible from
    `seed`. stroke_rate in cycles/min and speed in m/s (one value, one per action, or None).
    `subject_seed` picks a varied body (qtm_live.synth.subject) of stature `height_mm`;
    without it the marker set's own body scaled to `height_mm`."""
    ms = markerset if markerset is not None else load_markerset()
    motion_rng, noise_rng = _streams(seed)
    subject = None if subject_seed is None else subject_for(ms, subject_seed, height_mm)
    motion = generate_motion(
        actions,
        seconds,
        seed,
        height_mm=height_mm,
        rate=rate,
        stroke_rate=stroke_rate,
        speed=speed,
        markerset=ms,
        rng=motion_rng,
        subject=subject,
    )
    take, _ = take_from_markers(
        motion.markers, rate, motion.labels, noise_rng, noise, motion.normals
    )
    take.motion = motion
    take.info = {
        "actions": [s[0] for s in motion.segments],
        "segments": motion.segments,
        "seed": int(seed),
        "height_mm": float(height_mm),
        "subject_seed": subject_seed,
        "subject": motion.body.subject.describe() if motion.body.subject else None,
    }
    return take


def subject_for(ms: MarkerSet, subject_seed: int, height_mm: float | None = None):
    """The varied subject of `subject_seed` for marker set `ms` (thigh markers: more skin motion)."""
    from qtm_live.synth.subject import DEFAULT_VARIATION, draw_subject

    thigh = np.array(["thigh" in m.segment for m in ms.markers])
    default = DEFAULT_VARIATION.placement_sd_mm
    sd = np.array([default if m.placement_sd_mm is None else m.placement_sd_mm for m in ms.markers])
    pelvis = np.array([m.segment == "pelvis" for m in ms.markers])
    return draw_subject(
        subject_seed,
        ms.n_markers,
        height_mm,
        thigh_markers=thigh,
        placement_sd_mm=sd,
        pelvis_markers=pelvis,
        standoff_mm=[m.standoff_mm for m in ms.markers],
        along_mm=[m.along_mm for m in ms.markers],
    )
