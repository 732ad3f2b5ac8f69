"""Subjects the labeller has never seen, with no calibration: the figures of "a labeller that
knows many bodies", per take, the worst take beside the mean.

    .venv/bin/python bench/bench_subjects.py [--quick] [--checkpoint P] [--pig-checkpoint P]

Sets:
  subjects  qtm_live.synth.sets.HELDOUT_SUBJECTS_SET: ten held-out varied bodies (1.2-2.0 m,
            qtm_live.synth.subject), every action family, the default noise model with an
            L-frame of extraneous markers in every other take, generated for each marker set
            (swimmer21 and pig21) and labelled by its own checkpoint, with no calibration.
  real      the real takes in ../shared/data/c3d (Qualisys gait, Qualisys ISB at 200 Hz: whole
            takes, the ISB one mapped to the 21 roles), with the pig21 marker set and no
            calibration, corrupted with reorientation (qtm_live.synth.corrupt) under the default
            noise model and under the upper end of thesis table 5-3 (sets.upper_noise).
Labellers: `label` (what `qtm-live label` runs: the causal pipeline of configs/pipeline.yaml,
with the geometry labeller's votes fused and the self-calibration, both after publishing) and, on the
real takes, `clean` (the geometry labeller of thesis chapter 4, offline, whole take).
Accuracy: mean per-frame share of marker samples given their true label; F1 over all points
(thesis 5.3.9, qtm_live.metrics).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_labeller import isb_to_swimmer, run_take

from qtm_live.c3dio import read_c3d
from qtm_live.labeller.checkpoint import load_checkpoint
from qtm_live.markerset import load_markerset, markerset_checkpoint
from qtm_live.metrics import score
from qtm_live.pipeline import Pipeline, load_pipeline_config
from qtm_live.stages.base import StageContext

C3D = ROOT.parent / "shared" / "data" / "c3d"
PIG21 = ROOT / "configs" / "markersets" / "pig21.yaml"


def real_takes(ms):
    """(name, labelled recording) of every real take mapped to the 21 roles."""
    if not C3D.exists():
        print(f"# real takes: {C3D} absent, skipped")
        return
    yield (
        "gait_cgm2",
        read_c3d(C3D / "qualisys_gait_cgm2_1_swimmer21.c3d").select_points(list(ms.labels)),
    )
    yield "isb_200hz", isb_to_swimmer(read_c3d(C3D / "qualisys_isb_200hz.c3d"), ms)


# Stage parameter overrides from --stage-param (stage.key=value), for trying a setting.
OVERRIDES: dict[str, dict[str, float]] = {}


def label_pipeline(ms, rate, ckpt) -> Pipeline:
    """What `qtm-live label` runs: configs/pipeline.yaml whole, the after-publish stages (the
    geometry's votes for `fuse`, the self-calibration) included, no calibration given."""
    ctx = StageContext(markerset=ms, rate=rate, extras={"checkpoint": ckpt})
    cfg = load_pipeline_config()
    for entry in cfg.stages:
        entry.params.update(OVERRIDES.get(entry.stage, {}))
    return Pipeline.from_config(cfg, ctx)


def clean_scores(raw, truth, ms):
    """Scores of `clean` (geometry labeller, whole take, no calibration) on a raw take."""
    from qtm_live.geometry import pelvis_source
    from qtm_live.geometry.offline import label_take

    pelvis, src = pelvis_source.detect(raw, ms, None)
    result = label_take(raw, ms, calibration=None, pelvis_owner=pelvis, pelvis_source=src)
    sl = result.sample_labels
    f, p = np.nonzero(raw.present)
    return score(f, p, sl[f, p], np.asarray(truth.point_label)[p], label_names=ms.labels)


def fmt(name: str, s, extra: str = "") -> str:
    return (
        f"{name:<34} acc {100 * s.mean_frame_accuracy:6.2f}%  F1 {100 * s.f1:6.2f}%  "
        f"P {100 * s.precision:6.2f}%  R {100 * s.recall:6.2f}%  changes/1k {s.label_changes_per_1000:5.2f}{extra}"
    )


def summary(title: str, scores: list) -> str:
    if not scores:
        return f"{title}: no takes"
    acc = [s.mean_frame_accuracy for s in scores]
    f1 = [s.f1 for s in scores]
    return (
        f"{title}: mean acc {100 * np.mean(acc):.2f}% (worst {100 * np.min(acc):.2f}%), "
        f"mean F1 {100 * np.mean(f1):.2f}% (worst {100 * np.min(f1):.2f}%) over {len(scores)} takes"
    )


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="3 synthetic subjects per set, one corruption per real take",
    )
    ap.add_argument("--checkpoint", help="swimmer21 checkpoint (default: the shipped one)")
    ap.add_argument("--pig-checkpoint", help="pig21 checkpoint (default: the one pig21.yaml names)")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument(
        "--markersets", default="swimmer21,pig21", help="held-out subjects for these sets"
    )
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument(
        "--stage-param",
        action="append",
        default=[],
        metavar="STAGE.KEY=VALUE",
        help="override a stage parameter of configs/pipeline.yaml (e.g. pelvis.min_common_s=0.05)",
    )
    args = ap.parse_args()
    for item in args.stage_param:
        key, _, value = item.partition("=")
        stage, _, name = key.partition(".")
        OVERRIDES.setdefault(stage, {})[name] = float(value)
    torch.set_num_threads(1)
    from qtm_live.synth.corrupt import corrupt_recording
    from qtm_live.synth.sets import HELDOUT_SUBJECTS_SET, upper_noise

    t_start = time.perf_counter()
    sets = [(load_markerset(), args.checkpoint), (load_markerset(PIG21), args.pig_checkpoint)]
    specs = HELDOUT_SUBJECTS_SET[:3] if args.quick else HELDOUT_SUBJECTS_SET
    print(f"mode: {'quick' if args.quick else 'full'}; no calibration anywhere")
    if not args.skip_synthetic:
        for ms, ck_path in sets:
            if ms.name not in args.markersets.split(","):
                continue
            ck_path = ck_path or markerset_checkpoint(ms)
            ckpt = load_checkpoint(ck_path)
            print(f"\n== held-out subjects, {ms.name}, `label`, checkpoint {ck_path or 'default'}")
            got = []
            for spec in specs:
                take = spec.generate(ms)
                r = run_take(
                    spec.name,
                    take.raw,
                    take.truth.point_label,
                    label_pipeline(ms, take.raw.rate, ckpt),
                    ms,
                )
                got.append(r["scores"])
                print(
                    fmt(
                        f"{spec.name} ({spec.height_mm:.0f} mm)",
                        r["scores"],
                        f"  {r['fps']:5.0f} fps",
                    ),
                    flush=True,
                )
            print(summary(f"subjects {ms.name} label", got))
    if not args.skip_real:
        ms, ck_path = sets[1]
        ck_path = ck_path or markerset_checkpoint(ms)
        ckpt = load_checkpoint(ck_path)
        seeds = (1,) if args.quick else (1, 2, 3)
        for noise_name, noise in (
            ("default noise", None),
            ("table 5-3 upper noise", upper_noise()),
        ):
            print(f"\n== real takes, pig21, no calibration, corrupted + reoriented, {noise_name}")
            lab, cln = [], []
            for name, rec in real_takes(ms):
                for seed in seeds:
                    take = corrupt_recording(
                        rec, seed=seed, noise=noise, reorient=True, markerset=ms
                    )
                    r = run_take(
                        f"{name}/seed{seed}",
                        take.raw,
                        take.truth.point_label,
                        label_pipeline(ms, take.raw.rate, ckpt),
                        ms,
                    )
                    lab.append(r["scores"])
                    print(fmt(f"{name}/seed{seed} label", r["scores"]), flush=True)
                    c = clean_scores(take.raw, take.truth, ms)
                    cln.append(c)
                    print(fmt(f"{name}/seed{seed} clean", c), flush=True)
            print(summary(f"real pig21 {noise_name} label", lab))
            print(summary(f"real pig21 {noise_name} clean", cln))
    print(
        f"\nbench_subjects: {'quick' if args.quick else 'full'} mode, {time.perf_counter() - t_start:.0f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
