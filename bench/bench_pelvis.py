"""Pelvis detection, side and alignment figures per take, and the per-frame cost.

    .venv/bin/python bench/bench_pelvis.py            # default synthetic set + corrupted real takes
    .venv/bin/python bench/bench_pelvis.py --quick    # three synthetic takes + one real take each
    .venv/bin/python bench/bench_pelvis.py --upstream clean_invalid,clean_overlap,stitch

Takes: `qtm_live.synth.sets.DEFAULT_SET` (all action families, free orientation; each also
re-fragmented by `from_labelled` below for many more pelvis reappearances), and the two real
labelled takes in ../shared/data/c3d corrupted twice: by `qtm_live.synth.corrupt.corrupt_recording`
(reoriented, the synthetic noise model), and by `qtm_live.pelvis.scenarios.from_labelled`
(continuous tumbling at 45 deg/s, tracklets of 0.8 s mean, 30 uncleaned noise points around the
body). Real takes are calibrated on their first third (their waist markers sit on the ASIS).

Per take: cases found within 0.3 s / cases, labels right on reported frames, false pelvis frames,
heading and body frames within 5 degrees of those from the true pelvis (all frames reporting the
pelvis found; then "3 seen": both within 5 degrees on the frames with all three measured, and
"carried": the share of frames with some pelvis marker hidden, carried by the tracker); then the cost of
pelvis + align per frame on a take with 21 markers and 30 noise points: wall time (this machine is
shared, so also the thread CPU time, which other processes do not inflate).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from qtm_live.c3dio import read_c3d, recording_frames
from qtm_live.markerset import load_markerset
from qtm_live.pelvis import scenarios, scoring
from qtm_live.stages.base import StageContext, build_stage

REAL = ("qualisys_gait_cgm2_1_swimmer21.c3d", "qualisys_isb_200hz_swimmer21.c3d")
SHARED = ROOT.parent / "shared" / "data" / "c3d"


def run_take(
    sc: scenarios.Scenario, ms, upstream: list[str], params: dict | None = None
) -> tuple[scoring.PelvisScore, np.ndarray]:
    ctx = StageContext(markerset=ms, rate=sc.rate, calibration=sc.calibration)
    pre = [build_stage(name, {}, ctx) for name in upstream]
    pelvis = build_stage("pelvis", params or {}, ctx)
    align = build_stage("align", {"mode": "body"}, ctx)
    outs, cost = [], []
    for f in sc.frames:
        for st in pre:
            f = st.step(f)
        t0 = time.perf_counter()
        o = align.step(pelvis.step(f))
        cost.append(time.perf_counter() - t0)
        outs.append(o)
    roles = tuple(ms.index[n] for n in scenarios.PELVIS_NAMES)
    # Upstream stages keep the points (they flag, not drop), so the truth per point still holds.
    return scoring.score(
        outs, sc.point_truth, sc.pelvis_true, roles, pelvis.ref, sc.rate
    ), np.array(cost)


def takes(quick: bool, ms, which: str = "default", calibrate_real: bool = True):
    from qtm_live.synth import sets
    from qtm_live.synth.corrupt import corrupt_recording

    chosen = sets.NAMED_SETS[which]
    specs = chosen[:3] if quick else chosen
    for spec in specs:
        take = spec.generate(ms)
        yield scenarios.from_synth(take, ms, spec.name)
        if not quick:
            # The same motion fragmented harder (0.8 s tracklets, so the pelvis reappears
            # often), tumbling on top of its own attitudes, with 30 uncleaned noise points.
            yield scenarios.from_labelled(take.clean, ms, spec.seed, name=f"{spec.name}/tumble")
    for name in REAL:
        path = SHARED / name
        if not path.exists():
            print(f"# {name}: not available ({SHARED} absent), skipped")
            continue
        rec = read_c3d(path)
        cal = rec.slice_frames(0, rec.n_frames // 3)
        seeds = (1,) if quick else (1, 2, 3)
        for seed in seeds:
            sc = scenarios.from_synth(
                corrupt_recording(rec, seed=seed, reorient=True, markerset=ms),
                ms,
                f"{name.split('_swimmer')[0]}/corrupt{seed}",
            )
            sc.calibration = cal if calibrate_real else None
            yield sc
            yield scenarios.from_labelled(
                rec,
                ms,
                seed,
                calibration=cal if calibrate_real else None,
                name=f"{name.split('_swimmer')[0]}/tumble{seed}",
            )


def cost_take(ms, seconds: float):
    """21 clean markers of a synthetic take plus 30 unflagged noise points per frame, and its
    first second as a calibration trial (the fast calibrated search is timed with it)."""
    from qtm_live.synth import generate_take

    take = generate_take(["front_crawl", "turn", "backstroke"], [seconds / 3] * 3, 7)
    frames = list(recording_frames(take.clean))
    cal = take.clean.slice_frames(0, 100)
    return scenarios.with_noise_points(frames, 30, seed=7), cal


def time_frames(frames, ms, params=None, calibration=None) -> tuple[np.ndarray, np.ndarray]:
    ctx = StageContext(markerset=ms, rate=100.0, calibration=calibration)
    pelvis = build_stage("pelvis", params or {}, ctx)
    align = build_stage("align", {"mode": "body"}, ctx)
    wall, cpu = [], []
    for f in frames:
        t0, c0 = time.perf_counter(), time.thread_time()
        align.step(pelvis.step(f))
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return np.array(wall) * 1e3, np.array(cpu) * 1e3


def _delays(d) -> str:
    """Median/max frames from a case's onset to the first right report."""
    return f"{np.median(d):.0f}/{max(d)}" if len(d) else "-"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="3 synthetic takes and one corruption per real take"
    )
    ap.add_argument(
        "--set",
        default="default",
        choices=("default", "heldout", "subjects"),
        help="synthetic take set (subjects: held-out varied bodies of 1.2-2.0 m)",
    )
    ap.add_argument("--markerset", help="marker set YAML (default: swimmer21)")
    ap.add_argument(
        "--uncalibrated", action="store_true", help="real takes without their calibration third"
    )
    ap.add_argument(
        "--upstream", default="", help="comma-separated stages to run before pelvis (e.g. stitch)"
    )
    ap.add_argument(
        "--param",
        action="append",
        default=[],
        help="pelvis stage parameter as key=value (e.g. fast_common_s=0 for the slow search)",
    )
    args = ap.parse_args(argv)
    params = {}
    for kv in args.param:
        key, _, value = kv.partition("=")
        params[key] = float(value)
    ms = load_markerset(args.markerset)
    upstream = [s for s in args.upstream.split(",") if s]
    print(
        f"{'take':34s} {'frames':>6s} {'found<=0.3s':>12s} {'labels ok':>10s} {'false':>7s} "
        f"{'heading<5':>9s} {'body<5':>7s} {'3 seen<5':>8s} {'carried':>7s} {'cost med/p99 ms':>16s} "
        f"{'delay fr':>9s}"
    )
    totals = {
        k: 0
        for k in ("cases", "found", "rep", "right", "false", "frames", "al", "h", "b", "ff", "fw")
    }
    all_delays: list[int] = []
    worst = {"found": 1.0, "right": 1.0, "false": 0.0, "h": 1.0, "b": 1.0}
    for sc in takes(args.quick, ms, args.set, not args.uncalibrated):
        s, cost = run_take(sc, ms, upstream, params)
        found = f"{s.cases_found}/{s.cases} {100 * s.found_rate:5.1f}%" if s.cases else "0/0"
        print(
            f"{sc.name:34s} {s.frames:6d} {found:>12s} {100 * s.labels_right_rate:9.2f}% "
            f"{100 * s.false_rate:6.2f}% {100 * s.heading_rate:8.2f}% {100 * s.body_rate:6.2f}% "
            f"{100 * s.full_rate:7.2f}% {100 * s.partial_share:6.1f}% "
            f"{1e3 * np.median(cost):7.2f}/{1e3 * np.percentile(cost, 99):.2f} "
            f"{_delays(s.delays):>9s}"
        )
        all_delays.extend(s.delays)
        for k, v in (
            ("cases", s.cases),
            ("found", s.cases_found),
            ("rep", s.frames_reported),
            ("right", s.frames_labels_right),
            ("false", s.frames_false),
            ("frames", s.frames),
            ("al", s.align_frames),
            ("h", s.heading_within),
            ("b", s.body_within),
            ("ff", s.full_frames),
            ("fw", s.full_within),
        ):
            totals[k] += v
        for k, v in (
            ("found", s.found_rate),
            ("right", s.labels_right_rate),
            ("h", s.heading_rate),
            ("b", s.body_rate),
        ):
            if np.isfinite(v):
                worst[k] = min(worst[k], v)
        worst["false"] = max(worst["false"], s.false_rate)
    t = totals
    print(
        f"{'ALL':34s} {t['frames']:6d} {t['found']}/{t['cases']} {100 * t['found'] / max(t['cases'], 1):5.1f}% "
        f"{100 * t['right'] / max(t['rep'], 1):9.2f}% {100 * t['false'] / max(t['frames'], 1):6.2f}% "
        f"{100 * t['h'] / max(t['al'], 1):8.2f}% {100 * t['b'] / max(t['al'], 1):6.2f}% "
        f"{100 * t['fw'] / max(t['ff'], 1):7.2f}% {100 * (1 - t['ff'] / max(t['al'], 1)):6.1f}%"
    )
    print(
        f"worst take: found {100 * worst['found']:.1f}%  labels {100 * worst['right']:.2f}%  "
        f"false {100 * worst['false']:.3f}%  heading {100 * worst['h']:.2f}%  body {100 * worst['b']:.2f}%"
    )
    print(
        f"first report after onset (frames, found cases): {_delays(all_delays)} "
        f"(median/max over {len(all_delays)})"
    )
    frames, cal = cost_take(ms, 6.0 if args.quick else 15.0)
    from qtm_live.machine import measure as reference_loops

    ref = reference_loops()
    print(ref.line())
    for what, calibration in (("", None), (", calibrated", cal)):
        wall, cpu = time_frames(frames, ms, params, calibration)
        print(
            f"cost, 21 markers + 30 noise points{what}, {len(frames)} frames: wall median "
            f"{ref.ms_rel(np.median(wall), 3)} p99 {ref.ms_rel(np.percentile(wall, 99), 3)}; thread CPU median "
            f"{ref.ms_rel(np.median(cpu), 3)} p99 {ref.ms_rel(np.percentile(cpu, 99), 3)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
