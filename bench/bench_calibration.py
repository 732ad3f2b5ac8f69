"""Calibration trials as users have them (issue 17, part 2): the labellers calibrated from a
whole trial, a partial one, one without a whole-pelvis frame, a static one and a saved YAML.

    .venv/bin/python bench/bench_calibration.py [--seeds 0,1,2] [--checkpoint PATH] [--no-clean]

Take: qualisys_gait_cgm2_1_swimmer21.c3d (../shared/data/c3d); the calibration is made from
frames 0-171, the test is frames 172-343 corrupted with
`corrupt_recording(seed=172, reorient=True)`, as bench_labeller's real cases. Calibrations:
  (a) full     frames 0-171 as they are
  (b) partial  STOM and LHAND removed
  (c) pelvis   no frame with the whole pelvis (frame f lacks SPINE, LWAIST, RWAIST in turn)
  (d) static   frame 0 repeated 100 times with 0.5 mm Gaussian jitter
  (e) yaml     (a) saved with `SubjectCalibration.save` and read back (no trial: no fine-tuning)
label: bench_labeller's pipeline (configs/pipeline.yaml up to publishing), per-point accuracy
(mean over frames) and F1, for each label_lstm fine-tuning seed; clean: the geometry labeller
(`qtm-live clean`: pelvis from the stage, then the chain) over the test take, F1 per point.
Floor (issue 17): (b), (c) and (d) within 1 point of (a).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_labeller import C3D, make_pipeline, run_take

from qtm_live.c3dio import Recording, read_c3d
from qtm_live.calibration import Calibration, SubjectCalibration, from_trial
from qtm_live.labeller.checkpoint import load_checkpoint
from qtm_live.markerset import load_markerset
from qtm_live.metrics import score

PELVIS = ("SPINE", "LWAIST", "RWAIST")


def without(rec: Recording, names: list[str]) -> Recording:
    return rec.select_points([n for n in rec.labels if n not in names])


def no_whole_pelvis(rec: Recording) -> Recording:
    pos = rec.positions.copy()
    for f in range(rec.n_frames):
        pos[f, rec.labels.index(PELVIS[f % 3])] = np.nan
    res = np.where(np.isnan(pos[..., 0]), -1.0, rec.residuals).astype(np.float32)
    return Recording(list(rec.labels), rec.rate, pos, res, rec.first_frame, rec.source)


def static(rec: Recording, frame: int = 0, n: int = 100, jitter_mm: float = 0.5) -> Recording:
    rng = np.random.default_rng(0)
    pos = np.repeat(rec.positions[frame : frame + 1], n, axis=0)
    pos = (pos + rng.normal(0.0, jitter_mm, pos.shape)).astype(np.float32)
    res = np.repeat(rec.residuals[frame : frame + 1], n, axis=0)
    return Recording(list(rec.labels), rec.rate, pos, res, rec.first_frame, rec.source)


def calibrations(ms, trial: Recording, tmp: Path) -> dict[str, Calibration]:
    full = from_trial(trial, ms, source="(a) full trial")
    path = tmp / "subject.yaml"
    full.subject.save(path)
    return {
        "(a) full": full,
        "(b) partial": from_trial(
            without(trial, ["STOM", "LHAND"]), ms, source="(b) STOM, LHAND removed"
        ),
        "(c) pelvis": from_trial(no_whole_pelvis(trial), ms, source="(c) no whole-pelvis frame"),
        "(d) static": from_trial(static(trial), ms, source="(d) static"),
        "(e) yaml": Calibration(SubjectCalibration.load(path), None),
    }


def clean_f1(raw: Recording, point_label: np.ndarray, ms, cal: Calibration) -> float:
    from qtm_live.geometry import pelvis_source
    from qtm_live.geometry.offline import label_take

    po, src = pelvis_source.detect(raw, ms, cal)
    result = label_take(raw, ms, calibration=cal, pelvis_owner=po, pelvis_source=src)
    sl = result.sample_labels
    f, t = np.nonzero(raw.present)
    return score(f, t, sl[f, t].astype(np.int64), np.asarray(point_label)[t]).f1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2", help="label_lstm fine-tuning seeds")
    ap.add_argument(
        "--checkpoint", default=None, help="labeller checkpoint (default: the shipped one)"
    )
    ap.add_argument("--no-clean", action="store_true", help="skip the geometry labeller")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from qtm_live.synth.corrupt import corrupt_recording

    t_start = time.perf_counter()
    ms = load_markerset()
    ckpt = load_checkpoint(args.checkpoint)
    seeds = [int(s) for s in args.seeds.split(",")]
    gait = read_c3d(C3D / "qualisys_gait_cgm2_1_swimmer21.c3d").select_points(list(ms.labels))
    take = corrupt_recording(gait.slice_frames(172, 344), seed=172, reorient=True, markerset=ms)
    raw, truth = take.raw, take.truth.point_label
    print(
        f"checkpoint: {args.checkpoint or 'default'}; test: gait frames 172-343, corrupted (seed 172, reoriented)"
    )
    cals = calibrations(
        ms, gait.slice_frames(0, 172), Path(tempfile.mkdtemp(prefix="bench_calibration_"))
    )
    acc_a = None
    for name, cal in cals.items():
        print(f"\n== {name}: {cal.summary() or 'nothing assumed'}")
        accs = []
        for seed in seeds:
            t0 = time.perf_counter()
            # fine-tuning is a fixed number of steps; its time limit is moved out of the way so
            # that a loaded machine cannot cut it short: the figures depend on the seed only
            params = {"seed": seed, "calibration_finetune_s": 900.0}
            pipe = make_pipeline(ms, raw.rate, ckpt, cal, label_params=params)
            r = run_take(name, raw, truth, pipe, ms, time.perf_counter() - t0)
            s = r["scores"]
            lstm = next(st for st in pipe.stages if st.name == "label_lstm")
            tuned = lstm._ckpt.record.get("calibration", {})
            how = (
                f"fine-tuned on {tuned['on']}, {tuned['stopped']}"
                if "on" in tuned
                else f"geometry only: {tuned.get('why')}"
            )
            accs.append(100 * s.mean_frame_accuracy)
            low = " ".join(
                f"{x.name} {100 * x.recall:.0f}%" for x in s.per_label if x.recall < 0.98
            )
            print(
                f"label seed {seed}: acc {100 * s.mean_frame_accuracy:6.2f}%  F1 {100 * s.f1:6.2f}%  "
                f"({how}; {r['build_s']:.0f} s){'  recall below 98%: ' + low if low else ''}",
                flush=True,
            )
        mean = float(np.mean(accs))
        acc_a = mean if acc_a is None else acc_a
        gap = "" if name.startswith("(a)") else f"  ({mean - acc_a:+.2f} points against (a))"
        print(
            f"label mean over seeds {','.join(map(str, seeds))}: acc {mean:6.2f}% (min {min(accs):.2f}, max {max(accs):.2f}){gap}"
        )
        if not args.no_clean:
            t0 = time.perf_counter()
            print(
                f"clean: F1 {100 * clean_f1(raw, truth, ms, cal):6.2f}%  ({time.perf_counter() - t0:.1f} s)",
                flush=True,
            )
    print(f"\nbench_calibration: {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
