"""Run a recording through the same causal pipeline as the live loop, as fast as it goes.

Used by `qtm-live label` (relabelling archives, scoring labellers against truth) and by the
benchmarks. Frames are fed one by one exactly as the live runtime feeds them, every stage in
order on this thread, none skipped. The after-publish stages (the geometry cross-check) run
when asked (`monitors=True`), and always when a published stage takes their evidence
(`Pipeline.monitors_feed_labels`: the geometry's votes feed the `fuse` stage one frame later):
right after each frame's `step`, in order, never on the live runtime's worker thread and never
dropped, so the fuse stage reads exactly the votes of frame t - lag_frames at frame t.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from qtm_live.c3dio import Recording, recording_frames, write_c3d
from qtm_live.errors import InputFileError
from qtm_live.frame import Frame, Status
from qtm_live.markerset import MarkerSet
from qtm_live.pipeline import Pipeline
from qtm_live.session import SessionEvent


@dataclass
class Assignments:
    """One row per input point per frame: frame index, point index, label (-1), confidence."""

    frame: np.ndarray
    point: np.ndarray
    label: np.ndarray
    confidence: np.ndarray
    seconds: float = 0.0
    n_frames: int = 0
    labelled_positions: np.ndarray | None = None  # (frames, markers, 3), NaN where unseen
    labelled_status: np.ndarray | None = None  # (frames, markers) Status
    extra: dict = field(default_factory=dict)
    # The session events the stages reported (e.g. the coach stage's passes), in order,
    # with those still pending at the end of the take (Pipeline.end_take).
    events: list[SessionEvent] = field(default_factory=list)

    @property
    def fps(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else float("inf")


def label_recording(
    rec: Recording,
    pipeline: Pipeline,
    markerset: MarkerSet,
    *,
    keep_positions: bool = True,
    monitors: bool = False,
) -> Assignments:
    """Feed every frame of `rec` through `pipeline`; collect a row for every input point.
    With `monitors` (or when they feed the published labels), the after-publish stages run on
    each output too and `extra` gets their mean disagreement rate (`disagreement_rate`, None
    when they report none)."""
    monitors = monitors or pipeline.monitors_feed_labels
    pipeline.reset()
    rows_f, rows_p, rows_l, rows_c = [], [], [], []
    n_m = markerset.n_markers
    lab_pos = np.full((rec.n_frames, n_m, 3), np.nan, np.float32) if keep_positions else None
    lab_status = np.zeros((rec.n_frames, n_m), np.uint8) if keep_positions else None
    disagreements: list[float] = []
    t0 = time.perf_counter()
    events: list[SessionEvent] = []
    for i, frame in enumerate(recording_frames(rec)):
        out = pipeline.step(frame)
        events.extend(out.meta.get("events", ()))
        if monitors:
            watched = pipeline.observe(out)
            dis = None if watched is None else watched.meta.get("disagreement")
            if isinstance(dis, dict) and "fraction" in dis:
                disagreements.append(float(dis["fraction"]))
        rows_f.append(np.full(len(frame), i, np.int32))
        rows_p.append(frame.ids.astype(np.int32))
        lab, conf = labels_for_inputs(frame, out)
        rows_l.append(lab)
        rows_c.append(conf)
        if keep_positions:
            sel = out.labels >= 0
            lab_pos[i, out.labels[sel]] = out.positions[sel]
            lab_status[i, out.labels[sel]] = out.status[sel]
    events.extend(pipeline.end_take())
    seconds = time.perf_counter() - t0
    cat = lambda parts, dt: np.concatenate(parts).astype(dt) if parts else np.zeros(0, dt)
    return Assignments(
        frame=cat(rows_f, np.int32),
        point=cat(rows_p, np.int32),
        label=cat(rows_l, np.int16),
        confidence=cat(rows_c, np.float32),
        seconds=seconds,
        n_frames=rec.n_frames,
        labelled_positions=lab_pos,
        labelled_status=lab_status,
        extra={"disagreement_rate": _mean(disagreements)} if monitors else {},
        events=events,
    )


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def labels_for_inputs(inp: Frame, out: Frame) -> tuple[np.ndarray, np.ndarray]:
    """Labels (and confidences) of the input points, found in the output by source id
    (stages may reorder points or append predicted/reconstructed ones, which carry no input
    id); -1 (and 0) where not found."""
    measured = (out.status == Status.MEASURED) & (out.ids >= 0)
    ids_out = out.ids[measured]
    lab_out = out.labels[measured]
    conf_out = out.confidences[measured]
    if ids_out.size == inp.ids.size and np.array_equal(ids_out, inp.ids):
        return lab_out.astype(np.int16), conf_out.astype(np.float32)
    order = np.argsort(ids_out, kind="stable")
    pos = np.searchsorted(ids_out[order], inp.ids)
    pos = np.clip(pos, 0, max(0, ids_out.size - 1))
    found = ids_out.size > 0
    lab = np.full(inp.ids.size, -1, np.int16)
    conf = np.zeros(inp.ids.size, np.float32)
    if found:
        hit = ids_out[order][pos] == inp.ids
        lab[hit] = lab_out[order][pos[hit]]
        conf[hit] = conf_out[order][pos[hit]]
    return lab, conf


def stage_labels_for_inputs(inp: Frame, out: Frame, labels: np.ndarray | None) -> np.ndarray:
    """One labeller's `labels` (a stage's meta, e.g. `lstm_labels`, for the first len(labels)
    points of `out`) as labels of `inp`'s points; all -1 for None."""
    if labels is None:
        return np.full(inp.n, -1, np.int16)
    head = out.select(np.arange(out.n) < len(labels))
    return labels_for_inputs(inp, head.evolve(labels=labels))[0]


def write_assignments_csv(path: str | Path, a: Assignments, labels: list[str]) -> None:
    names = np.array([""] + list(labels), dtype=object)
    try:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["frame", "point", "label", "confidence"])
            lab_names = names[a.label.astype(np.int64) + 1]
            conf = np.where(a.label >= 0, a.confidence, 0.0)
            for f, p, lab, c in zip(
                a.frame.tolist(), a.point.tolist(), lab_names.tolist(), conf.tolist()
            ):
                w.writerow([f, p, lab, f"{c:.4f}"])
    except OSError as exc:
        raise InputFileError(f"{path}: cannot write ({exc.strerror or exc})") from None


def write_labelled_c3d(path: str | Path, rec: Recording, a: Assignments, labels: list[str]) -> None:
    """Our labels in marker-set order; predicted/reconstructed samples written as not measured."""
    assert a.labelled_positions is not None and a.labelled_status is not None
    pos = a.labelled_positions
    missing = np.isnan(pos[..., 0])
    res = np.where(missing, -1.0, 1.0).astype(np.float32)
    out = Recording(
        labels=list(labels),
        rate=rec.rate,
        positions=pos,
        residuals=res,
        first_frame=rec.first_frame,
        measured=a.labelled_status == Status.MEASURED,
    )
    write_c3d(path, out)
