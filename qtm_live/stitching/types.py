"""The data the stitcher keeps: tracks (one per physical marker), losses and joins.

Algorithms live in the sibling modules; these are plain records so each part can be tested
with tiny hand-made values.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qtm_live.session import Revision


@dataclass(slots=True)
class Loss:
    """What was known about a track when its tracklet ended: enough to predict it later."""

    frame: int  # last frame the track was seen
    position: np.ndarray  # (3,) last position, mm
    velocity: np.ndarray  # (3,) mm per frame, from its last consecutive samples
    label: int = -1  # the labeller's label for the track, -1 unknown
    neighbour_labels: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    neighbour_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rigid: bool = True  # the segment is rigid (tighter gate)
    # Tracks that moved rigidly with it (no labels needed), their positions at the loss, and
    # how well they predicted it inside the recent window (mm).
    nb_tracks: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    nb_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    val_error: float = float("inf")
    residual: float = -1.0  # mean residual of its last tracklet (mm), -1 unknown
    crowded: bool = False  # another point was within the minimum marker spacing: a ghost's world


@dataclass(slots=True)
class Join:
    """A new tracklet attached to an existing track."""

    frame: int
    tracklet: int  # the new trajectory id
    track_id: int
    prev_tracklet: int  # the trajectory id the track had before
    confidence: float
    loss: Loss  # kept to restore the track if the join is revised
    bad_frames: int = 0  # consecutive frames of contradicting evidence


@dataclass(slots=True)
class Track:
    """One physical marker: a chain of tracklets under one stable id."""

    track_id: int
    tracklet: int  # current (or last) trajectory id
    first_frame: int
    n_frames: int = 0  # frames seen in earlier tracklets (the current one is counted at its loss)
    slot: int = -1  # its column in the recent-positions ring
    loss: Loss | None = None  # set while lost
    join: Join | None = None  # the last join, while it can still be revised

    @property
    def lost(self) -> bool:
        return self.loss is not None


@dataclass(frozen=True)
class TrackRevision(Revision):
    """A join undone: from `from_frame` on, `tracklet_id` belongs to `new_track_id`, not to
    `old_track_id` (= `track_id`). Publishers that only know Revision still get the label
    change and a reason naming the ids."""

    tracklet_id: int = -1
    old_track_id: int = -1
    new_track_id: int = -1
