"""`qtm-live calibrate trial.c3d|subject.yaml [-o subject.ckpt] [--save-calibration subject.yaml]`.

Calibrates to one subject (qtm_live.calibration): from a labelled trial (a partial one, a
static one or one that never shows the whole pelvis will do, and one line says what was
assumed) or a saved calibration YAML. `--save-calibration` writes the subject's geometry as
YAML, which `--calibration` on run/label/clean/demo accepts like the trial. `-o` writes a
labeller checkpoint: the subject's segment geometry and, from a trial, the network fine-tuned
on augmented copies of it (labeller.calibrate: a fixed number of steps, deterministic under
--seed, about 5 s here; --seconds is only a safety limit; a YAML has no trial to fine-tune on).
Pass that checkpoint to the labeller for later sessions.
"""

from __future__ import annotations

import argparse
import sys
import time

from qtm_live.errors import InputFileError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="calibrate to a subject from a labelled trial or a saved calibration"
    )
    p.add_argument(
        "trial", help="labelled C3D trial (the marker set's labels), or a calibration YAML"
    )
    p.add_argument("-o", "--output", help="subject checkpoint to write (the labeller, fitted)")
    p.add_argument(
        "--save-calibration",
        metavar="YAML",
        help="write the subject's calibration (geometry) as YAML",
    )
    p.add_argument("--checkpoint", help="base checkpoint (default: the shipped one)")
    p.add_argument("--markerset", help="marker set YAML (default: bundled swimmer21)")
    p.add_argument(
        "--frames", help="frame range START:STOP of the trial to use (0-based, stop excluded)"
    )
    p.add_argument(
        "--seconds",
        type=float,
        default=120.0,
        help="safety limit on fine-tuning, which is a fixed number of steps (0: geometry only, no fine-tuning)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from qtm_live.assembly import load_calibration
    from qtm_live.c3dio import read_c3d
    from qtm_live.calibration import from_trial
    from qtm_live.markerset import load_markerset

    if not args.output and not args.save_calibration:
        raise InputFileError(
            "calibrate: nothing to write: give -o subject.ckpt and/or --save-calibration subject.yaml"
        )
    t0 = time.time()
    ms = load_markerset(args.markerset)
    is_yaml = Path(args.trial).suffix.lower() in (".yaml", ".yml")
    if args.frames:
        if is_yaml:
            raise InputFileError(f"--frames: {args.trial} is a saved calibration, not a trial")
        try:
            a, b = (int(v) for v in args.frames.split(":"))
        except ValueError:
            raise InputFileError(f"--frames {args.frames!r}: expected START:STOP") from None
        try:
            rec = read_c3d(args.trial)
        except FileNotFoundError:
            raise InputFileError(f"{args.trial}: no such file") from None
        if not 0 <= a < b <= rec.n_frames:
            raise InputFileError(f"--frames {args.frames}: outside the trial's 0:{rec.n_frames}")
        cal = from_trial(rec.slice_frames(a, b), ms, source=f"{args.trial}[{a}:{b}]")
        if cal.summary():
            print(cal.summary(), file=sys.stderr, flush=True)
    else:
        cal = load_calibration(args.trial, ms)
    done = []
    if args.save_calibration:
        cal.subject.save(args.save_calibration)
        done.append(
            f"saved {args.save_calibration}: {len(cal.subject.measured)}/{ms.n_markers} markers measured"
            + (", static" if cal.static else "")
        )
    if args.output:
        import torch

        from qtm_live.labeller.calibrate import calibrate
        from qtm_live.labeller.checkpoint import load_checkpoint

        torch.set_num_threads(1)
        base = load_checkpoint(args.checkpoint)
        ck = calibrate(
            base,
            cal,
            ms,
            seed=args.seed,
            seconds=args.seconds,
            progress=True,
            command="qtm-live " + " ".join(sys.argv[1:]),
        )
        ck.save(args.output)
        rc = ck.record.get("calibration", {})
        val = rc.get("val") or {}
        done.append(
            f"saved {args.output}: subject geometry from {cal.subject.frames} frames"
            + (
                f", fine-tuned on {rc.get('on')} (val acc {100 * val.get('val_acc', 0):.2f}%)"
                if val
                else f", geometry only ({rc.get('why')})"
            )
        )
    print("; ".join(done) + f"; {time.time() - t0:.0f}s", file=sys.stderr)
    return 0
