"""The three labellers of one run side by side: the published (fused) labels, the LSTM's alone
(`meta["lstm_labels"]`, left by the fuse stage) and the geometry's alone
(`meta["geometry_labels"]` of the after-publish stage), per input point of every frame.

The loop is `qtm_live.offline.label_recording`'s (step, then the after-publish stages on the
published frame, frame by frame), so the fused labels are those `qtm-live label` writes; one
run gives all three, as the LSTM and the geometry stages do not read the published labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.c3dio import Recording, recording_frames
from qtm_live.offline import labels_for_inputs, stage_labels_for_inputs
from qtm_live.pipeline import Pipeline


@dataclass(frozen=True)
class ThreeWay:
    """One row per input point per frame (as in offline.Assignments): frame index, point,
    and the label (-1 none) each labeller gave it."""

    frame: np.ndarray
    point: np.ndarray
    fused: np.ndarray
    lstm: np.ndarray
    geometry: np.ndarray
    n_frames: int
    seconds: float = 0.0


def label_three_ways(rec: Recording, pipeline: Pipeline) -> ThreeWay:
    """Run `rec` through `pipeline` (fuse stage and after-publish geometry stage included)."""
    import time

    pipeline.reset()
    cols: dict[str, list[np.ndarray]] = {
        k: [] for k in ("frame", "point", "fused", "lstm", "geometry")
    }
    t0 = time.perf_counter()
    for i, frame in enumerate(recording_frames(rec)):
        out = pipeline.step(frame)
        watched = pipeline.observe(out)
        cols["frame"].append(np.full(frame.n, i, np.int32))
        cols["point"].append(frame.ids.astype(np.int32))
        cols["fused"].append(labels_for_inputs(frame, out)[0])
        cols["lstm"].append(
            stage_labels_for_inputs(frame, out, out.meta.get("lstm_labels", out.labels))
        )
        geo = None if watched is None else watched.meta.get("geometry_labels")
        cols["geometry"].append(
            stage_labels_for_inputs(frame, watched, geo)
            if geo is not None
            else np.full(frame.n, -1, np.int16)
        )
    seconds = time.perf_counter() - t0
    cat = {k: np.concatenate(v) if v else np.zeros(0, np.int32) for k, v in cols.items()}
    return ThreeWay(n_frames=rec.n_frames, seconds=seconds, **cat)
