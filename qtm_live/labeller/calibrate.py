"""Subject calibration: adapt a checkpoint to one subject from its calibration.

Takes the subject's segment geometry from its `qtm_live.calibration.Calibration` (intra-segment
distance means and SDs, and the markers' mean positions in the pelvis body frame, the reference
of the Procrustes fill), and fine-tunes the network on corrupted, reoriented copies of the
trial (transfer learning, thesis 5.3.4.1), within a time budget. The normalisation stays the
base checkpoint's, so the fine-tuned network sees inputs on the scale it was trained on.

What a calibration cannot tell is taken from the base checkpoint: an SD it did not measure (a
static trial, an assumed marker) is the checkpoint's own, and a length to a marker placed from
the marker set's T-pose is not checked at all. What it fine-tunes on: `finetune_trials`.
"""

from __future__ import annotations

import copy
import time

import numpy as np

from qtm_live.c3dio import Recording
from qtm_live.calibration import Calibration, SubjectCalibration, as_calibration
from qtm_live.labeller.checkpoint import Checkpoint
from qtm_live.labeller.dataset import (
    PELVIS,
    c3d_takes,
    statistic_pairs,
    windows_for,
)
from qtm_live.labeller.model import LabellerNet
from qtm_live.labeller.train import TrainSettings, train


def subject_statistics(sc: SubjectCalibration, base: Checkpoint, markerset) -> dict:
    """The subject's segment statistics (`segment_statistics`' layout) from its calibration: the
    measured mean and SD of every statistic pair; an SD it did not measure is the base
    checkpoint's (what the labeller assumes without a calibration); a pair with a marker placed
    from the marker set's T-pose is left out (NaN: no rigid check on a guessed length)."""
    n = markerset.n_markers
    mean = np.full((n, n), np.nan)
    sd = np.full((n, n), np.nan)
    base_sd = base.seg_sd()
    for a, b in statistic_pairs(markerset):
        if sc.guessed[a] or sc.guessed[b]:
            continue
        s = sc.distance_sd[a, b]
        mean[a, b] = mean[b, a] = sc.distance_mean[a, b]
        sd[a, b] = sd[b, a] = s if np.isfinite(s) else base_sd[a, b]
    return {"mean": mean.tolist(), "sd": sd.tolist(), "count": int(sc.frames)}


def finetune_trials(cal: Calibration, window: int) -> tuple[list[Recording], str]:
    """What to fine-tune on, and a word on it. Rule: a moving trial is used as it is (assumed
    markers and hidden pelvis corners filled in). Nothing else teaches the network more than
    the geometry does, so there is no fine-tuning from a saved calibration (no trial), from a
    trial with fewer than two windows of frames with the whole (possibly assembled) pelvis, nor
    from a static trial: copies of one pose teach the network to expect that pose. (On the real
    gait take in ../shared with the shipped network, bench/bench_calibration.py: fine-tuned on
    copies of one held frame 94.5-96.7 % over three seeds, on that pose articulated, its limbs
    and trunk swung, 96.2-99.4 % over six, the geometry alone 98.7 %, a walking trial 99.4 %.)"""
    if cal.trial is None:
        return [], "a saved calibration (no trial)"
    if cal.static:
        return [], "a static trial (one pose teaches no motion)"
    pel = cal.trial.select_points(list(PELVIS)).positions
    whole = int(np.isfinite(pel[..., 0]).all(axis=1).sum())
    if whole < 2 * window:
        return [], f"{whole} frames with the whole pelvis (fewer than {2 * window})"
    return [cal.trial], "the trial"


def calibrate(
    base: Checkpoint,
    cal: Calibration | Recording,
    markerset,
    *,
    seed: int = 0,
    seconds: float = 120.0,
    copies: int = 24,
    epochs: int = 4,
    steps_per_epoch: int = 30,
    batch: int = 64,
    lr: float = 1e-3,
    window: int | None = None,
    progress: bool = True,
    command: str = "",
) -> Checkpoint:
    """A new checkpoint for the subject of `cal` (a Calibration, or a labelled trial Recording).

    Fine-tuning runs a fixed number of steps (`epochs` x `steps_per_epoch` batches of `batch`
    windows) and keeps the best validation epoch, so the result depends on the seed only, not
    on the machine's load; `seconds` is a safety limit (0: geometry only, no fine-tuning).
    Without anything to learn from (`finetune_trials`) it is geometry only.
    """
    t0 = time.time()
    calibration = as_calibration(cal, markerset)
    assert calibration is not None
    sc = calibration.subject
    sc.check_markerset(markerset)
    stats = subject_statistics(sc, base, markerset)
    tpose = sc.body_positions
    net = LabellerNet(base.cfg)
    net.load_state_dict(base.net.state_dict())
    record = copy.deepcopy(base.record)
    win = window or max(2, base.cfg.window // 2)
    recs, what = finetune_trials(calibration, win)
    if seconds > 0 and recs:
        takes = c3d_takes(recs, markerset, max(2, copies // len(recs)), seed)
        n_val = max(2, copies // 6)
        cfg = base.cfg
        tr = windows_for(
            takes[n_val:], cfg.k, base.normaliser, cfg.five_input, markerset.n_markers, seed
        )
        va = windows_for(
            takes[:n_val], cfg.k, base.normaliser, cfg.five_input, markerset.n_markers, seed + 1
        )
        budget = max(5.0, seconds - (time.time() - t0))
        res = train(
            tr,
            va,
            cfg,
            TrainSettings(
                seed=seed,
                lr=lr,
                batch=batch,
                steps_per_epoch=steps_per_epoch,
                max_epochs=epochs,
                patience=epochs,
                time_budget_s=budget,
                progress=progress,
                val_windows=400,
                window=win,
                optimizer="plain",
            ),
            init_state=base.net.state_dict(),
        )
        net = res.net
        record["calibration"] = {
            "trial": sc.source,
            "on": what,
            "frames": sum(r.n_frames for r in recs),
            "seed": seed,
            "copies": copies,
            "steps": epochs * steps_per_epoch,
            "batch": batch,
            "lr": lr,
            "window": win,
            "seconds": round(time.time() - t0, 1),
            "best_epoch": res.best_epoch,
            "val": res.history[res.best_epoch - 1] if res.best_epoch else None,
            "stopped": res.stopped,
            "assumed": sc.assumed,
            "command": command,
        }
    else:
        record["calibration"] = {
            "trial": sc.source,
            "frames": sc.frames,
            "geometry_only": True,
            "why": what if seconds > 0 else "fine-tuning switched off",
            "assumed": sc.assumed,
            "command": command,
        }
    return Checkpoint(
        net=net.eval(),
        normaliser=base.normaliser,
        segment_stats=stats,
        labels=list(base.labels),
        tpose=tpose.tolist(),
        record=record,
    )
