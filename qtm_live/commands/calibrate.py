"""`qtm-live calibrate labelled_trial.c3d -o subject.ckpt`: adapt the labeller to one subject.

Measures the subject's segment geometry from a trial labelled with the marker set's 21 names
and fine-tunes the network on augmented copies of it (labeller.calibrate): a fixed number of
steps, deterministic under --seed, about 5 s here; --seconds is only a safety limit.
Pass the result to the labeller as its checkpoint for later sessions.
"""

from __future__ import annotations

import argparse
import sys
import time

from qtm_live.errors import InputFileError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit the labeller to a subject from a labelled trial")
    p.add_argument("trial", help="labelled C3D trial (the marker set's 21 labels)")
    p.add_argument("-o", "--output", required=True, help="subject checkpoint to write")
    p.add_argument("--checkpoint", help="base checkpoint (default: the shipped one)")
    p.add_argument("--frames", help="frame range START:STOP of the trial to use (0-based, stop excluded)")
    p.add_argument("--seconds", type=float, default=120.0, help="safety limit on fine-tuning, which is a fixed number of steps (0: geometry only, no fine-tuning)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from qtm_live.c3dio import read_c3d
    from qtm_live.labeller.calibrate import calibrate
    from qtm_live.labeller.checkpoint import load_checkpoint
    from qtm_live.markerset import load_markerset

    torch.set_num_threads(1)
    t0 = time.time()
    try:
        rec = read_c3d(args.trial)
    except FileNotFoundError:
        raise InputFileError(f"{args.trial}: no such file") from None
    if args.frames:
        try:
            a, b = (int(v) for v in args.frames.split(":"))
        except ValueError:
            raise InputFileError(f"--frames {args.frames!r}: expected START:STOP") from None
        if not 0 <= a < b <= rec.n_frames:
            raise InputFileError(f"--frames {args.frames}: outside the trial's 0:{rec.n_frames}")
        rec = rec.slice_frames(a, b)
    ms = load_markerset()
    base = load_checkpoint(args.checkpoint)
    ck = calibrate(base, rec, ms, seed=args.seed, seconds=args.seconds, progress=True,
                   command="qtm-live " + " ".join(sys.argv[1:]))
    ck.save(args.output)
    cal = ck.record.get("calibration", {})
    val = cal.get("val") or {}
    print(f"saved {args.output}: subject geometry from {rec.n_frames} frames"
          + (f", fine-tuned (val acc {100 * val.get('val_acc', 0):.2f}%)" if val else "")
          + f"; {time.time() - t0:.0f}s", file=sys.stderr)
    return 0
