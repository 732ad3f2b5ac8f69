"""The marker set: labels in order, body segments, T-pose positions, bones, reference geometry.

Loaded from YAML (configs/markersets/) into strict pydantic models: unknown keys, duplicate
names, bones or triangles naming missing markers and segments without markers are rejected
with a message naming the field.
"""

from __future__ import annotations

from functools import cached_property
from itertools import combinations
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from qtm_live.config_io import load_yaml_model

DEFAULT_MARKERSET = (
    Path(__file__).resolve().parent.parent / "configs" / "markersets" / "swimmer21.yaml"
)

SWIMMER21_LABELS = [
    "LHEAD",
    "RHEAD",
    "LSHO",
    "RSHO",
    "CHST",
    "STOM",
    "SPINE",
    "LWAIST",
    "RWAIST",
    "LHIP",
    "RHIP",
    "LKNEE",
    "RKNEE",
    "LCALF",
    "RCALF",
    "LANKLE",
    "RANKLE",
    "LELBOW",
    "RELBOW",
    "LHAND",
    "RHAND",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Segment(_Strict):
    name: str
    rigid: bool = True


class Marker(_Strict):
    name: str = Field(min_length=1)
    segment: str
    side: Literal["left", "right", "centre"]
    color: str = Field(pattern=r"^#[0-9a-fA-F]{6}$")
    tpose: tuple[float, float, float]
    # How far labs place this marker from the T-pose position over the skin (SD, mm); None:
    # the subject variation's default (qtm_live.synth.subject).
    placement_sd_mm: float | None = Field(None, ge=0, le=100)
    # A marker some labs mount on a wand or a raised base: how far off the skin it may stand
    # (mm, low-high, drawn per subject along the skin's outward normal). None: on the skin.
    standoff_mm: tuple[float, float] | None = None
    # A marker whose height on its segment differs by lab (Plug-in Gait's tibia marker: mid
    # shank or its lower third, left and right often at different heights): how far along the
    # segment's long axis it may sit from the T-pose position (mm at the marker set's stature,
    # low-high, drawn per subject and side; positive: farther from the segment's joint).
    along_mm: tuple[float, float] | None = None

    @field_validator("along_mm")
    @classmethod
    def _along_range(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not -200 <= v[0] <= v[1] <= 200:
            raise ValueError(f"along_mm: need -200 <= low <= high <= 200, got {v}")
        return v

    @field_validator("standoff_mm")
    @classmethod
    def _standoff_range(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not 0 <= v[0] <= v[1] <= 150:
            raise ValueError(f"standoff_mm: need 0 <= low <= high <= 150, got {v}")
        return v


class MarkerSet(_Strict):
    name: str
    reference_height_mm: float = Field(gt=0)
    anthropometry: str = ""
    segments: list[Segment]
    markers: list[Marker] = Field(min_length=1)
    bones: list[tuple[str, str]] = []
    triangles: list[tuple[str, str, str]] = []
    # The labeller checkpoint trained for this set: a path relative to the YAML file, else the
    # name of one shipped in qtm_live/models/. None: the shipped default (swimmer21).
    checkpoint: str | None = None
    source_path: str | None = Field(None, exclude=True)  # set by load_markerset

    @field_validator("markers")
    @classmethod
    def _unique_markers(cls, markers: list[Marker]) -> list[Marker]:
        seen: dict[str, int] = {}
        for i, m in enumerate(markers):
            if m.name in seen:
                first = seen[m.name]
                raise ValueError(
                    f"duplicate marker name {m.name!r} (markers.{first} and markers.{i})"
                )
            seen[m.name] = i
        return markers

    @field_validator("segments")
    @classmethod
    def _unique_segments(cls, segments: list[Segment]) -> list[Segment]:
        names = [s.name for s in segments]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"duplicate segment name {min(dup)!r}")
        return segments

    @model_validator(mode="after")
    def _consistent(self) -> MarkerSet:
        names = {m.name for m in self.markers}
        seg_names = {s.name for s in self.segments}
        for i, m in enumerate(self.markers):
            if m.segment not in seg_names:
                raise ValueError(
                    f"markers.{i}.segment: {m.name} names unknown segment {m.segment!r}"
                )
        used = {m.segment for m in self.markers}
        for i, s in enumerate(self.segments):
            if s.name not in used:
                raise ValueError(f"segments.{i}: segment {s.name!r} has no markers")
        for i, bone in enumerate(self.bones):
            for end in bone:
                if end not in names:
                    raise ValueError(f"bones.{i}: names missing marker {end!r}")
            if bone[0] == bone[1]:
                raise ValueError(f"bones.{i}: joins {bone[0]!r} to itself")
        for i, tri in enumerate(self.triangles):
            for end in tri:
                if end not in names:
                    raise ValueError(f"triangles.{i}: names missing marker {end!r}")
            if len(set(tri)) != 3:
                raise ValueError(f"triangles.{i}: needs three different markers")
        return self

    # -- derived views -------------------------------------------------------------------
    @cached_property
    def labels(self) -> list[str]:
        return [m.name for m in self.markers]

    @cached_property
    def index(self) -> dict[str, int]:
        return {m.name: i for i, m in enumerate(self.markers)}

    @property
    def n_markers(self) -> int:
        return len(self.markers)

    @cached_property
    def tpose_array(self) -> np.ndarray:
        """(n_markers, 3) float64 T-pose positions in mm."""
        return np.array([m.tpose for m in self.markers], dtype=np.float64)

    @cached_property
    def segment_members(self) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {s.name: [] for s in self.segments}
        for i, m in enumerate(self.markers):
            out[m.segment].append(i)
        return out

    @cached_property
    def bone_indices(self) -> list[tuple[int, int]]:
        return [(self.index[a], self.index[b]) for a, b in self.bones]

    def colors_rgb(self) -> list[tuple[int, int, int]]:
        return [tuple(int(m.color[k : k + 2], 16) for k in (1, 3, 5)) for m in self.markers]  # type: ignore[misc]

    def scaled(self, height_mm: float) -> MarkerSet:
        """The same set for a subject of `height_mm`: every coordinate scales with stature,
        since the anthropometric tables give all segment dimensions as stature fractions."""
        if height_mm <= 0:
            raise ValueError("height_mm must be positive")
        k = height_mm / self.reference_height_mm
        markers = [
            m.model_copy(update={"tpose": tuple(float(v) * k for v in m.tpose)})
            for m in self.markers
        ]
        return self._rebuilt(markers=markers, reference_height_mm=height_mm)

    def with_positions(self, positions: np.ndarray) -> MarkerSet:
        """A copy whose T-pose positions are replaced (for example by a calibration trial)."""
        pos = np.asarray(positions, dtype=np.float64)
        if pos.shape != (self.n_markers, 3):
            raise ValueError(f"positions must have shape ({self.n_markers}, 3), got {pos.shape}")
        markers = [
            m.model_copy(update={"tpose": tuple(map(float, p))}) for m, p in zip(self.markers, pos)
        ]
        return self._rebuilt(markers=markers)

    def _rebuilt(self, **update) -> MarkerSet:
        # Not model_copy: it copies __dict__, cached views (tpose_array, ...) included, so the
        # copy would keep the old positions. Validating afresh also re-checks consistency.
        data = {name: getattr(self, name) for name in type(self).model_fields}
        data.update(update)
        return type(self).model_validate(data)


MODELS_DIR = Path(__file__).resolve().parent / "models"


def load_markerset(path: str | Path | None = None) -> MarkerSet:
    """Load a marker set YAML (the bundled swimmer21 set by default)."""
    path = Path(path or DEFAULT_MARKERSET)
    ms = load_yaml_model(path, MarkerSet)
    return ms._rebuilt(source_path=str(path))


def markerset_checkpoint(ms: MarkerSet) -> Path | None:
    """The checkpoint a marker set names (None when it names none); a named file that exists
    neither beside the YAML nor in qtm_live/models is a ConfigError naming both places."""
    if not ms.checkpoint:
        return None
    from qtm_live.errors import ConfigError

    here = Path(ms.source_path).parent if ms.source_path else Path.cwd()
    for candidate in (here / ms.checkpoint, MODELS_DIR / ms.checkpoint):
        if candidate.exists():
            return candidate
    raise ConfigError(
        f"marker set {ms.name}: checkpoint {ms.checkpoint!r} found neither in {here} nor in {MODELS_DIR}"
    )


def triangle_angles_deg(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Interior angles (degrees) at a, b, c of triangle(s); works on (..., 3) arrays."""

    def angle(p, q, r):
        u, v = q - p, r - p
        cos = np.sum(u * v, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    return np.stack([angle(a, b, c), angle(b, c, a), angle(c, a, b)], axis=-1)


class ReferenceGeometry(BaseModel):
    """Distances between every pair of markers and the angles of the configured triangles,
    as the thesis's geometric checks compare them (tables 4-2 to 4-11)."""

    model_config = ConfigDict(frozen=True)
    distances_mm: dict[tuple[str, str], float]
    triangle_angles_deg: dict[tuple[str, str, str], tuple[float, float, float]]

    def distance(self, a: str, b: str) -> float:
        return (
            self.distances_mm[(a, b)] if (a, b) in self.distances_mm else self.distances_mm[(b, a)]
        )


def reference_geometry(ms: MarkerSet, positions: np.ndarray | None = None) -> ReferenceGeometry:
    """Pairwise distances and triangle angles from the T-pose (or from given positions,
    e.g. a calibration trial's mean body-frame positions)."""
    pos = ms.tpose_array if positions is None else np.asarray(positions, dtype=np.float64)
    labels = ms.labels
    dists = {
        (labels[i], labels[j]): float(np.linalg.norm(pos[i] - pos[j]))
        for i, j in combinations(range(len(labels)), 2)
    }
    angles = {}
    for tri in ms.triangles:
        a, b, c = (pos[ms.index[n]] for n in tri)
        angles[tuple(tri)] = tuple(float(x) for x in triangle_angles_deg(a, b, c))
    return ReferenceGeometry(distances_mm=dists, triangle_angles_deg=angles)
