"""`qtm-live label raw.c3d --assignments out.csv [-o labelled.c3d]`: offline relabelling
through exactly the live causal pipeline, as fast as it runs."""

from __future__ import annotations

import argparse

from qtm_live.assembly import add_pipeline_arguments, build_context, build_pipeline
from qtm_live.c3dio import read_c3d
from qtm_live.offline import label_recording, write_assignments_csv, write_labelled_c3d


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("label", help="label a recorded take frame by frame with the live pipeline")
    p.add_argument("raw", help="raw C3D take (unidentified trajectories)")
    p.add_argument("--assignments", required=True, help="CSV out: frame,point,label,confidence")
    p.add_argument("-o", "--output", help="labelled C3D out (marker-set labels)")
    add_pipeline_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    rec = read_c3d(args.raw)
    context = build_context(args, rate=rec.rate)
    pipeline = build_pipeline(args, context)
    result = label_recording(rec, pipeline, context.markerset, keep_positions=bool(args.output))
    write_assignments_csv(args.assignments, result, context.markerset.labels)
    if args.output:
        write_labelled_c3d(args.output, rec, result, context.markerset.labels)
    labelled = int((result.label >= 0).sum())
    print(
        f"{args.raw}: {result.n_frames} frames, {result.label.size} points, {labelled} labelled, "
        f"{result.fps:.0f} frames/s -> {args.assignments}"
    )
    return 0
