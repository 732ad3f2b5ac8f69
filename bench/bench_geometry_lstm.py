"""Does `clean` output stand in for manual cleaning as LSTM training data? (issue 9; thesis ch. 4)

Trains the LSTM labeller (`qtm-live train`, C3D trials only) twice on the same synthetic training
takes: once on their true labelled positions, once on what `qtm-live clean` made of their raw
takes; then labels held-out raw takes with each model through the live stages (pelvis ->
label_lstm -> label_geometry) and prints the mean per-frame accuracy of both (and the geometry
cross-check's disagreement rate next to the LSTM's error rate).

    .venv/bin/python bench/bench_geometry_lstm.py [--takes 8] [--budget 240] [--heldout 4]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from qtm_live.c3dio import recording_frames, write_c3d
from qtm_live.geometry import pelvis_source
from qtm_live.geometry.offline import label_take
from qtm_live.markerset import load_markerset
from qtm_live.stages.base import StageContext, build_stage


def train(c3ds: list[Path], out: Path, budget: float, epochs: int) -> float:
    cmd = [sys.executable, "-m", "qtm_live.cli", "train", "--synth-takes", "0", "--c3d", *map(str, c3ds),
           "--c3d-copies", "6", "--epochs", str(epochs), "--time-budget", str(budget), "-o", str(out), "--seed", "0"]
    t0 = time.time()
    subprocess.run(cmd, cwd=ROOT, check=True)
    return time.time() - t0


def evaluate(ckpt: Path, takes, ms) -> tuple[float, float, float]:
    """Mean per-frame accuracy over valid marker points, mean LSTM error rate and mean
    geometry-disagreement rate (per usable point)."""
    accs, errs, dis = [], [], []
    for tk in takes:
        ctx = StageContext(markerset=ms, rate=tk.raw.rate)
        stages = [build_stage("pelvis", {}, ctx), build_stage("label_lstm", {"checkpoint": str(ckpt)}, ctx),
                  build_stage("label_geometry", {}, ctx)]
        pl = np.asarray(tk.truth.point_label)
        fa, fe, fd = [], [], []
        for f in recording_frames(tk.raw):
            for s in stages:
                f = s.step(f)
            truth = pl[f.ids]
            valid = truth >= 0
            if valid.any():
                fa.append(float(np.mean(f.labels[valid] == truth[valid])))
            usable = f.flags == 0
            if usable.any():
                fe.append(float(np.mean((f.labels != np.where(truth >= 0, truth, -1))[usable])))
                fd.append(f.meta["disagreement"]["fraction"])
        accs.append(np.mean(fa))
        errs.append(np.mean(fe))
        dis.append(np.mean(fd))
    return float(np.mean(accs)) * 100, float(np.mean(errs)) * 100, float(np.mean(dis)) * 100


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--takes", type=int, default=8, help="synthetic training takes")
    ap.add_argument("--budget", type=float, default=240.0, help="training seconds per model")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--heldout", type=int, default=4, help="held-out takes to evaluate on")
    args = ap.parse_args()
    from qtm_live.synth.sets import HELDOUT_SET, TRAINING_SPECS

    ms = load_markerset()
    tmp = Path(tempfile.mkdtemp(prefix="bench_geometry_lstm_"))
    truth_files, clean_files, accs = [], [], []
    for i, spec in enumerate(TRAINING_SPECS(1234, args.takes)):
        tk = spec.generate()
        write_c3d(tmp / f"truth_{i}.c3d", tk.clean)
        po, src = pelvis_source.detect(tk.raw, ms)
        r = label_take(tk.raw, ms, pelvis_owner=po, pelvis_source=src)
        write_c3d(tmp / f"clean_{i}.c3d", r.to_recording(tk.raw))
        sl, pl = r.sample_labels, np.asarray(tk.truth.point_label)
        valid = tk.raw.present & (pl[None, :] >= 0)
        nv = valid.sum(axis=1)
        accs.append(float(np.mean(((sl == pl[None, :]) & valid).sum(axis=1)[nv > 0] / nv[nv > 0])) * 100)
        truth_files.append(tmp / f"truth_{i}.c3d")
        clean_files.append(tmp / f"clean_{i}.c3d")
    print(f"training takes: {args.takes}; clean accuracy on them {np.mean(accs):.2f}% (worst {np.min(accs):.2f}%)")
    t_truth = train(truth_files, tmp / "truth.pt", args.budget, args.epochs)
    t_clean = train(clean_files, tmp / "clean.pt", args.budget, args.epochs)
    held = [s.generate() for s in HELDOUT_SET[: args.heldout]]
    a_truth, e_truth, d_truth = evaluate(tmp / "truth.pt", held, ms)
    a_clean, e_clean, d_clean = evaluate(tmp / "clean.pt", held, ms)
    print(f"LSTM trained on truth:         held-out accuracy {a_truth:.2f}%  (error {e_truth:.2f}%, geometry disagreement {d_truth:.2f}%)  train {t_truth:.0f} s")
    print(f"LSTM trained on clean output:  held-out accuracy {a_clean:.2f}%  (error {e_clean:.2f}%, geometry disagreement {d_clean:.2f}%)  train {t_clean:.0f} s")
    print(f"difference (truth - clean): {a_truth - a_clean:+.2f} points (goal: at most 0.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
