"""How long scoring takes: `score()` on arrays, and `qtm-live score` end to end on CSV files.

A synthetic take: 10 minutes at 100 Hz, 21 markers plus 10 noise points per frame (1.86 M
track-frames), markers re-identified every 5 s (new tracklets), 5 % wrong labels and 5 %
unlabelled. Prints medians of repeated runs.

    .venv/bin/python bench/bench_metrics.py [--minutes 10] [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from qtm_live.commands.score import score_files
from qtm_live.markerset import SWIMMER21_LABELS
from qtm_live.metrics import score


def synthetic(minutes: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    n_frames = int(minutes * 60 * 100)
    n_markers, n_noise = 21, 10
    f = np.repeat(np.arange(n_frames), n_markers + n_noise)
    slot = np.tile(np.arange(n_markers + n_noise), n_frames)
    epoch = f // 500  # a new trajectory id per marker every 5 s
    point = epoch * (n_markers + n_noise) + slot
    true = np.where(slot < n_markers, slot, -1)
    pred = true.copy()
    u = rng.random(f.size)
    pred[u < 0.05] = rng.integers(0, n_markers, (u < 0.05).sum())
    pred[(u >= 0.05) & (u < 0.10)] = -1
    return f, point, pred, true


def write_csvs(tmp: Path, f, point, pred, true) -> tuple[Path, Path]:
    names = np.array([""] + list(SWIMMER21_LABELS), dtype=object)
    pred_path, truth_path = tmp / "pred.csv", tmp / "truth.csv"
    with pred_path.open("w") as fh:
        fh.write("frame,point,label,confidence\n")
        fh.writelines(f"{a},{b},{names[c + 1]},0.9\n" for a, b, c in zip(f, point, pred))
    pts, first = np.unique(point, return_index=True)
    with truth_path.open("w") as fh:
        fh.write("point,name,kind,label\n")
        for p, i in zip(pts, first):
            lab = true[i]
            kind = "marker" if lab >= 0 else "ghost"
            fh.write(f"{p},*{p},{kind},{names[lab + 1]}\n")
    return pred_path, truth_path


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    f, point, pred, true = synthetic(args.minutes)
    n = f.size
    t_arr = median_time(
        lambda: score(f, point, pred, true, label_names=SWIMMER21_LABELS), args.repeat
    )
    print(f"score() on {n} track-frames: median {t_arr * 1e3:.0f} ms ({n / t_arr / 1e6:.1f} M/s)")
    with tempfile.TemporaryDirectory() as tmp:
        pred_path, truth_path = write_csvs(Path(tmp), f, point, pred, true)
        t_cli = median_time(lambda: score_files(pred_path, truth_path), max(1, args.repeat // 2))
        size = pred_path.stat().st_size / 1e6
        print(
            f"score_files() with a {size:.0f} MB predictions CSV: median {t_cli:.2f} s "
            f"({n / t_cli / 1e3:.0f} k rows/s; {t_cli / t_arr:.0f}x the array scoring)"
        )
    s = score(f, point, pred, true, label_names=SWIMMER21_LABELS)
    print(f"check: accuracy {s.accuracy:.4f}, mean per-frame {s.mean_frame_accuracy:.4f}")


if __name__ == "__main__":
    main()
