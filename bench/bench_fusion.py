"""The better of two labellers: published (fused) labels against the LSTM and the geometry
labeller alone, per take, on every labelling benchmark take.

    .venv/bin/python bench/bench_fusion.py [--quick] [--json out.json]

One run of the pipeline of configs/pipeline.yaml per take (`label_three_ways`: each frame's
step, then the after-publish geometry stage on the published frame, as `qtm-live label`
runs it) gives all three: the LSTM alone (`meta["lstm_labels"]`, label_lstm's own labels),
the geometry alone (`meta["geometry_labels"]` of label_geometry, which labels each frame from
that frame) and the published labels of the fuse stage, which reads the geometry's votes of
frame t - 1 (qtm_live/fusion/rule.py). Neither labeller reads the published labels, so the
two "alone" columns are what each would publish by itself.

Sets (those of bench_labeller and bench_subjects):
  heldout   qtm_live.synth.sets.HELDOUT_SET (quick: the first 3), no calibration.
  real      bench_labeller.real_cases: gait and ISB (200 Hz) test halves, calibrated on the
            other halves, corrupted + reoriented.
  pig21     the whole real takes with the pig21 marker set and its checkpoint, no calibration,
            corrupt_recording(seed=1, noise=upper_noise(), reorient=True) as bench_subjects
            (full: seeds 1-3).
  handicap  a synthetic swimmer21 take labelled by the pig21 network (trained for another
            marker placement): the LSTM alone is poor, the geometry right.
Per take: accuracy (mean per-frame) and F1 of each, max(LSTM, geometry) beside the fused and
their difference; label changes per 1000 track-frames of the fused labels beside the LSTM's;
the fuse stage's cost per frame on the latency path.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_labeller import C3D, heldout_takes, isb_to_swimmer, real_cases

from qtm_live.c3dio import read_c3d
from qtm_live.fusion.compare import label_three_ways
from qtm_live.labeller.checkpoint import load_checkpoint
from qtm_live.machine import measure
from qtm_live.markerset import load_markerset, markerset_checkpoint
from qtm_live.metrics import score
from qtm_live.pipeline import Pipeline, load_pipeline_config
from qtm_live.stages.base import StageContext

PIG21 = ROOT / "configs" / "markersets" / "pig21.yaml"
LABELLERS = ("lstm", "geometry", "fused")


def run_take(name: str, raw, point_label, ms, ckpt, calibration=None) -> dict:
    ctx = StageContext(
        markerset=ms, rate=raw.rate, calibration=calibration, extras={"checkpoint": ckpt}
    )
    pipe = Pipeline.from_config(load_pipeline_config(), ctx)
    got = label_three_ways(raw, pipe)
    truth = np.asarray(point_label)[got.point]
    s = {
        k: score(got.frame, got.point, getattr(got, k), truth, label_names=ms.labels)
        for k in LABELLERS
    }
    timing = pipe.timing_summary()
    return {
        "name": name,
        "scores": s,
        "fuse_ms": next((v for k, v in timing.items() if k.endswith(":fuse")), {}),
        "lstm_ms": next((v for k, v in timing.items() if k.endswith(":label_lstm")), {}),
        "fps": got.n_frames / max(got.seconds, 1e-9),
        "behind_geometry": behind_geometry(got, truth),
    }


def behind_geometry(got, truth: np.ndarray) -> tuple[int, int]:
    """Points the geometry alone labels right and the fused labels not, and how many of them
    the geometry labels in the first frame of a run of frames in which it labels that
    trajectory: it labels a frame from that frame, the fused labels have its votes a frame
    later, so there the lag is the whole difference (the rest: a noise point the LSTM labels
    and the geometry leaves, or an LSTM label the geometry's vote does not overrule)."""
    bad = (got.geometry == truth) & (got.fused != truth)
    if not bad.any():
        return 0, 0
    frames, points, geo = got.frame.tolist(), got.point.tolist(), got.geometry.tolist()
    labelled = {(f, p) for f, p, g in zip(frames, points, geo) if g >= 0}
    first = sum(
        got.geometry[i] >= 0 and (frames[i] - 1, points[i]) not in labelled
        for i in np.flatnonzero(bad).tolist()
    )
    return int(bad.sum()), int(first)


def row(r: dict) -> str:
    s = r["scores"]
    acc = {k: 100 * s[k].mean_frame_accuracy for k in LABELLERS}
    f1 = {k: 100 * s[k].f1 for k in LABELLERS}
    best_a, best_f = max(acc["lstm"], acc["geometry"]), max(f1["lstm"], f1["geometry"])
    return (
        f"{r['name']:<28} acc LSTM {acc['lstm']:6.2f}  geometry {acc['geometry']:6.2f}  max {best_a:6.2f}  "
        f"fused {acc['fused']:6.2f} ({acc['fused'] - best_a:+5.2f})  |  F1 LSTM {f1['lstm']:6.2f}  "
        f"geometry {f1['geometry']:6.2f}  max {best_f:6.2f}  fused {f1['fused']:6.2f} ({f1['fused'] - best_f:+5.2f})  "
        f"|  changes/1k fused {s['fused'].label_changes_per_1000:4.2f} (LSTM {s['lstm'].label_changes_per_1000:4.2f})"
        + (
            f"  |  behind geometry on {r['behind_geometry'][0]} points, {r['behind_geometry'][1]} "
            "in a trajectory's first geometry-labelled frame"
            if r["behind_geometry"][0]
            else ""
        )
    )


def summary(results: list[dict]) -> str:
    d_acc = [
        r["scores"]["fused"].mean_frame_accuracy
        - max(r["scores"]["lstm"].mean_frame_accuracy, r["scores"]["geometry"].mean_frame_accuracy)
        for r in results
    ]
    d_f1 = [
        r["scores"]["fused"].f1 - max(r["scores"]["lstm"].f1, r["scores"]["geometry"].f1)
        for r in results
    ]
    ok = sum(a >= 0 and f >= 0 for a, f in zip(d_acc, d_f1))
    med = [r["fuse_ms"].get("median_ms", float("nan")) for r in results]
    p99 = [r["fuse_ms"].get("p99_ms", float("nan")) for r in results]
    lstm = [r["lstm_ms"].get("median_ms", float("nan")) for r in results]
    behind = sum(r["behind_geometry"][0] for r in results)
    lag = sum(r["behind_geometry"][1] for r in results)
    ref = measure()
    return (
        f"fused >= max(LSTM, geometry) in accuracy and F1 on {ok} of {len(results)} takes; fused - max: "
        f"accuracy worst {100 * min(d_acc):+.2f} mean {100 * np.mean(d_acc):+.2f} points, "
        f"F1 worst {100 * min(d_f1):+.2f} mean {100 * np.mean(d_f1):+.2f} points; "
        f"behind the geometry alone on {behind} points in all, {lag} of them in a trajectory's "
        "first geometry-labelled frame (the one-frame lag)\n"
        f"fuse stage (latency path) median {ref.ms_rel(float(np.nanmedian(med)), 3)} a frame, "
        f"p99 (worst take) {ref.ms_rel(float(np.nanmax(p99)), 3)}; label_lstm median "
        f"{ref.ms_rel(float(np.nanmedian(lstm)), 3)} alongside\n  {ref.line()}"
    )


def handicap_take():
    from qtm_live.synth import generate_take

    return generate_take(["front_crawl", "turn", "backstroke"], [4.0, 2.0, 4.0], seed=4242)


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="3 held-out takes, one corruption seed")
    ap.add_argument("--skip-heldout", action="store_true")
    ap.add_argument("--json", help="write the per-take figures here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    t_start = time.perf_counter()
    ms = load_markerset()
    ckpt = load_checkpoint(None)
    pig = load_markerset(PIG21)
    pig_ckpt = load_checkpoint(markerset_checkpoint(pig))
    cfg = load_pipeline_config()
    fuse = next((e for e in cfg.stages if e.stage == "fuse" and e.enabled), None)
    print(
        f"pipeline: configs/pipeline.yaml; fuse {dict(fuse.params) if fuse else 'absent'} "
        f"(evidence_from {fuse.evidence_from if fuse else None}); mode {'quick' if args.quick else 'full'}"
    )
    results: list[dict] = []

    def report(r: dict) -> None:
        results.append(r)
        print(row(r), flush=True)

    if not args.skip_heldout:
        print("\n== held-out synthetic takes (swimmer21, no calibration)")
        for name, raw, pl in heldout_takes(args.quick):
            report(run_take(name, raw, pl, ms, ckpt))
    if C3D.exists():
        print("\n== real takes, calibrated (bench_labeller's real cases)")
        for name, cal, raw, pl in real_cases(ms):
            report(run_take(name, raw, pl, ms, ckpt, cal))
        from qtm_live.synth.corrupt import corrupt_recording
        from qtm_live.synth.sets import upper_noise

        print(
            "\n== real takes, pig21, no calibration, table 5-3 upper noise, corrupted + reoriented"
        )
        takes = [
            (
                "gait_cgm2",
                read_c3d(C3D / "qualisys_gait_cgm2_1_swimmer21.c3d").select_points(
                    list(pig.labels)
                ),
            ),
            ("isb_200hz", isb_to_swimmer(read_c3d(C3D / "qualisys_isb_200hz.c3d"), pig)),
        ]
        for name, rec in takes:
            for seed in (1,) if args.quick else (1, 2, 3):
                take = corrupt_recording(
                    rec, seed=seed, noise=upper_noise(), reorient=True, markerset=pig
                )
                report(
                    run_take(
                        f"pig21 {name}/seed{seed}", take.raw, take.truth.point_label, pig, pig_ckpt
                    )
                )
    else:
        print(f"\n# real takes: {C3D} absent, skipped")
    print(
        "\n== handicap: a swimmer21 take labelled by the pig21 network (another marker placement)"
    )
    tk = handicap_take()
    report(run_take("synthetic, pig21 network", tk.raw, tk.truth.point_label, ms, pig_ckpt))
    print("\n" + summary(results))
    print(
        f"bench_fusion: {'quick' if args.quick else 'full'} mode, {time.perf_counter() - t_start:.0f} s"
    )
    if args.json:
        per_take = {
            r["name"]: {
                k: {
                    "mean_frame_accuracy": r["scores"][k].mean_frame_accuracy,
                    "f1": r["scores"][k].f1,
                    "label_changes_per_1000": r["scores"][k].label_changes_per_1000,
                }
                for k in LABELLERS
            }
            | {"fuse_ms": r["fuse_ms"], "behind_geometry": list(r["behind_geometry"])}
            for r in results
        }
        Path(args.json).write_text(json.dumps({"per_take": per_take}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
