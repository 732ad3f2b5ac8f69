"""Builds what every command needs from its arguments: marker set, context, pipeline."""

from __future__ import annotations

import argparse
from pathlib import Path

from qtm_live.c3dio import Recording, read_c3d
from qtm_live.errors import C3DError, ConfigError
from qtm_live.markerset import MarkerSet, load_markerset
from qtm_live.pipeline import Pipeline, load_pipeline_config
from qtm_live.stages.base import StageContext


def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="pipeline config YAML (default: configs/pipeline.yaml)")
    p.add_argument("--markerset", help="marker set YAML (default: bundled swimmer21)")
    p.add_argument("--calibration", help="labelled trial (C3D with the marker-set labels) of this subject")
    p.add_argument("--checkpoint", help="labeller checkpoint (e.g. from `qtm-live calibrate`; default: shipped)")


def load_calibration(path: str | Path, markerset: MarkerSet) -> Recording:
    rec = read_c3d(path)
    try:
        return rec.select_points(markerset.labels)
    except KeyError as exc:
        raise C3DError(
            f"{path}: calibration trial lacks marker-set label {exc.args[0]!r} "
            f"(it needs all of: {' '.join(markerset.labels)})"
        ) from None


def build_context(args: argparse.Namespace, rate: float = 100.0) -> StageContext:
    ms = load_markerset(getattr(args, "markerset", None))
    cal_path = getattr(args, "calibration", None)
    calibration = load_calibration(cal_path, ms) if cal_path else None
    extras = {}
    ckpt = getattr(args, "checkpoint", None)
    if ckpt:
        if not Path(ckpt).exists():
            raise ConfigError(f"{ckpt}: checkpoint not found")
        extras["checkpoint"] = ckpt
    return StageContext(markerset=ms, rate=rate, calibration=calibration, extras=extras)


def build_pipeline(args: argparse.Namespace, context: StageContext) -> Pipeline:
    config = load_pipeline_config(getattr(args, "config", None))
    return Pipeline.from_config(config, context)
