"""What every labeller said about every raw sample of a take.

One run of the live causal pipeline (as `qtm-live label` runs it: each frame's step, then
the after-publish geometry stage) gives, per raw sample (frame, point), the published (fused)
label, the LSTM's alone, the live geometry's alone and the stitched track id; the offline
geometry labeller (`clean`, whole take, self-calibrated) gives its own. Dense (frames,
points) arrays, -1 where a labeller gave none or the sample is absent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qtm_live.c3dio import Recording, recording_frames
from qtm_live.markerset import MarkerSet
from qtm_live.offline import labels_for_inputs, stage_labels_for_inputs
from qtm_live.pipeline import Pipeline
from qtm_live.recording.layout import recorded_timing

NONE = -1


@dataclass(frozen=True)
class Evidence:
    """Per raw sample (frames, points): each labeller's label (-1 none) and the track id."""

    fused: np.ndarray  # int16, the live published labels when replayed offline
    lstm: np.ndarray  # int16
    geometry: np.ndarray  # int16, the live geometry stage (that frame only)
    clean: np.ndarray  # int16, the offline geometry labeller (whole take); -1 if not run
    track: np.ndarray  # int64, the live stitcher's track id (-1 none)
    seconds: float = 0.0


def _input_track_ids(inp, out) -> np.ndarray:
    """Track ids of `inp`'s points, found among `out`'s measured points by source id (as
    qtm_live.offline.labels_for_inputs finds labels; -1 where not found)."""
    from qtm_live.frame import Status

    measured = (out.status == Status.MEASURED) & (out.ids >= 0)
    ids_out, tracks = out.ids[measured], out.track_ids[measured]
    result = np.full(inp.n, NONE, np.int64)
    if ids_out.size == 0:
        return result
    order = np.argsort(ids_out, kind="stable")
    pos = np.clip(np.searchsorted(ids_out[order], inp.ids), 0, ids_out.size - 1)
    hit = ids_out[order][pos] == inp.ids
    result[hit] = tracks[order][pos[hit]]
    return result


def recorded_ids(rec: Recording):
    """The recorder's timing of a session's raw.c3d (QTM frame numbers, timestamps, received
    frames, the QTM trajectory id in each point slot; docs/recording.md), None for another C3D."""
    return recorded_timing(rec)


def stream_frames(rec: Recording):
    """(row, columns, Frame) of each frame as the live pipeline received it: for a recorded
    session, only the frames received, with QTM's own trajectory ids and timestamps (a point
    slot of raw.c3d is reused by later trajectories); for any other C3D, every frame with the
    column as the trajectory id (qtm_live.c3dio.recording_frames)."""
    timing = recorded_ids(rec)
    if timing is None:
        for i, frame in enumerate(recording_frames(rec)):
            yield i, frame.ids.astype(np.int64), frame
        return
    from qtm_live.frame import Frame

    present = rec.present
    for i in np.flatnonzero(timing.received).tolist():
        cols = np.flatnonzero(present[i])
        ids = cols if timing.ids is None else timing.ids[i, cols]
        yield (
            i,
            cols,
            Frame(
                number=int(timing.frame_numbers[i]),
                timestamp_us=int(timing.timestamps_us[i]),
                positions=rec.positions[i, cols],
                ids=ids,
                residuals=rec.residuals[i, cols],
            ),
        )


def run_pipeline(rec: Recording, pipeline: Pipeline) -> dict[str, np.ndarray]:
    """The live pipeline over `rec` frame by frame: fused, lstm, geometry, track (frames, points)."""
    shape = (rec.n_frames, rec.n_points)
    got = {k: np.full(shape, NONE, np.int16) for k in ("fused", "lstm", "geometry")}
    track = np.full(shape, NONE, np.int64)
    pipeline.reset()
    for i, cols, frame in stream_frames(rec):
        out = pipeline.step(frame)
        watched = pipeline.observe(out)
        got["fused"][i, cols] = labels_for_inputs(frame, out)[0]
        got["lstm"][i, cols] = stage_labels_for_inputs(
            frame, out, out.meta.get("lstm_labels", out.labels)
        )
        geo = None if watched is None else watched.meta.get("geometry_labels")
        if geo is not None:
            got["geometry"][i, cols] = stage_labels_for_inputs(frame, watched, geo)
        track[i, cols] = _input_track_ids(frame, out)
    return {**got, "track": track}


def clean_labels(rec: Recording, ms: MarkerSet, calibration=None) -> np.ndarray:
    """The offline geometry labeller's label per raw sample (frames, points), -1 noise; all
    -1 when the marker set lacks the swimmer roles or no pelvis is found."""
    from qtm_live.geometry import pelvis_source
    from qtm_live.geometry.live import missing_roles
    from qtm_live.geometry.offline import label_take

    none = np.full((rec.n_frames, rec.n_points), NONE, np.int16)
    if missing_roles(ms):
        return none
    pelvis, src = pelvis_source.detect(rec, ms, calibration)
    if not (pelvis >= 0).any():
        return none
    result = label_take(
        rec,
        ms,
        calibration=calibration,
        pelvis_owner=pelvis,
        pelvis_source=src,
        self_calibrate=True,
    )
    out = result.sample_labels.astype(np.int16)
    out[~rec.present] = NONE
    return out


def collect(
    rec: Recording,
    pipeline: Pipeline,
    ms: MarkerSet,
    *,
    calibration=None,
    use_clean: bool = True,
) -> Evidence:
    """Every labeller's labels for `rec` (the pipeline's and, with `use_clean`, `clean`'s)."""
    import time

    t0 = time.perf_counter()
    live = run_pipeline(rec, pipeline)
    clean = (
        clean_labels(rec, ms, calibration)
        if use_clean
        else np.full((rec.n_frames, rec.n_points), NONE, np.int16)
    )
    return Evidence(clean=clean, seconds=time.perf_counter() - t0, **live)
