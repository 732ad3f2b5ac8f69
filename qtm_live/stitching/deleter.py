"""When a lost track is given up: after `max_gap_frames` unseen, or at once when it was too
short to be joined ever. Bounds the stitcher's memory by the recent past."""

from __future__ import annotations

from qtm_live.stitching.types import Track


class Deleter:
    def __init__(self, max_gap_frames: int, min_track_frames: int = 3):
        self.max_gap_frames = max_gap_frames
        self.min_track_frames = min_track_frames

    def expired(self, track: Track, frame: int) -> bool:
        loss = track.loss
        if loss is None:
            return False
        if track.n_frames < self.min_track_frames:
            return True
        return frame - loss.frame > self.max_gap_frames
