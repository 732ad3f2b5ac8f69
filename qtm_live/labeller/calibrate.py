"""Subject calibration: adapt a checkpoint to one subject from a labelled trial.

Measures the subject's segment geometry (intra-segment distance means and SDs, and the
markers' mean positions in the pelvis body frame, the reference of the Procrustes fill), and
fine-tunes the network on corrupted, reoriented copies of the trial (transfer learning,
thesis 5.3.4.1), within a time budget. The normalisation stays the base checkpoint's, so the
fine-tuned network sees inputs on the scale it was trained on.
"""

from __future__ import annotations

import copy
import time

import numpy as np

from qtm_live.labeller.checkpoint import Checkpoint
from qtm_live.labeller.dataset import (
    PELVIS,
    c3d_takes,
    labelled_clean,
    segment_statistics,
    windows_for,
)
from qtm_live.labeller.features import body_frames
from qtm_live.labeller.model import LabellerNet
from qtm_live.labeller.train import TrainSettings, train


def body_frame_positions(clean: np.ndarray, markerset) -> np.ndarray:
    """(M, 3) mean marker positions in the pelvis body frame over the frames where all exist."""
    pi = [markerset.index[p] for p in PELVIS]
    t = body_frames(clean[:, pi[0]], clean[:, pi[1]], clean[:, pi[2]])
    al = np.einsum("tij,tmj->tmi", t[:, :3, :3], clean) + t[:, None, :3, 3]
    ok = np.isfinite(al).all(axis=(1, 2))
    if not ok.any():
        return np.nanmean(al, axis=0)
    return al[ok].mean(axis=0)


def calibrate(
    base: Checkpoint,
    rec,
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
    """A new checkpoint for the subject of `rec` (a labelled Recording with the 21 labels).

    Fine-tuning runs a fixed number of steps (`epochs` x `steps_per_epoch` batches of `batch`
    windows) and keeps the best validation epoch, so the result depends on the seed only, not
    on the machine's load; `seconds` is a safety limit (0: geometry only, no fine-tuning).
    """
    t0 = time.time()
    clean = labelled_clean(rec, markerset)
    stats = segment_statistics([clean], markerset)
    tpose = body_frame_positions(clean, markerset)
    net = LabellerNet(base.cfg)
    net.load_state_dict(base.net.state_dict())
    record = copy.deepcopy(base.record)
    if seconds > 0:
        takes = c3d_takes([rec], markerset, copies, seed)
        n_val = max(2, copies // 6)
        cfg = base.cfg
        tr = windows_for(takes[n_val:], cfg.k, base.normaliser, cfg.five_input, markerset.n_markers, seed)
        va = windows_for(takes[:n_val], cfg.k, base.normaliser, cfg.five_input, markerset.n_markers, seed + 1)
        budget = max(5.0, seconds - (time.time() - t0))
        res = train(
            tr, va, cfg,
            TrainSettings(seed=seed, lr=lr, batch=batch, steps_per_epoch=steps_per_epoch, max_epochs=epochs,
                          patience=epochs, time_budget_s=budget, progress=progress, val_windows=400,
                          window=window or max(2, base.cfg.window // 2), optimizer="plain"),
            init_state=base.net.state_dict(),
        )
        net = res.net
        record["calibration"] = {
            "trial": rec.source, "frames": rec.n_frames, "seed": seed, "copies": copies,
            "steps": epochs * steps_per_epoch, "batch": batch, "lr": lr,
            "window": window or max(2, base.cfg.window // 2), "seconds": round(time.time() - t0, 1), "best_epoch": res.best_epoch,
            "val": res.history[res.best_epoch - 1] if res.best_epoch else None, "stopped": res.stopped,
            "command": command,
        }
    else:
        record["calibration"] = {"trial": rec.source, "frames": rec.n_frames, "geometry_only": True, "command": command}
    return Checkpoint(
        net=net.eval(),
        normaliser=base.normaliser,
        segment_stats=stats,
        labels=list(base.labels),
        tpose=tpose.tolist(),
        record=record,
    )
