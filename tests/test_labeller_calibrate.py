"""Subject calibration: geometry from the trial, fine-tuning within budget, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from qtm_live.c3dio import Recording, read_c3d
from qtm_live.errors import InputFileError
from qtm_live.labeller.calibrate import calibrate
from qtm_live.markerset import load_markerset
from tests.test_labeller_stage import tiny_checkpoint

MS = load_markerset()


def test_geometry_comes_from_the_trial(shared_c3d):
    rec = read_c3d(shared_c3d("qualisys_gait_cgm2_1_swimmer21.c3d")).slice_frames(0, 172)
    ck = calibrate(tiny_checkpoint(), rec, MS, seconds=0)
    mean, sd = ck.seg_mean(), ck.seg_sd()
    i, j = MS.index["LWAIST"], MS.index["RWAIST"]
    pos = rec.select_points(MS.labels).positions
    d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
    assert mean[i, j] == pytest.approx(d.mean(), rel=1e-6)
    assert sd[i, j] == pytest.approx(d.std(), rel=1e-3, abs=1e-3)
    assert np.isnan(mean[i, MS.index["LHEAD"]])  # different segments: no statistic
    assert ck.record["calibration"]["geometry_only"]


def test_fine_tuning_changes_the_weights_within_budget(shared_c3d):
    rec = read_c3d(shared_c3d("qualisys_gait_cgm2_1_swimmer21.c3d")).slice_frames(0, 60)
    base = tiny_checkpoint()
    ck = calibrate(base, rec, MS, seconds=8, copies=4, progress=False)
    a = base.net.state_dict()["head.2.bias"]
    b = ck.net.state_dict()["head.2.bias"]
    assert not np.allclose(a.numpy(), b.numpy())
    assert ck.record["calibration"]["seconds"] < 60


def test_missing_labels_are_named():
    rec = Recording(labels=["LHEAD", "RHEAD"], rate=100.0, positions=np.zeros((5, 2, 3), np.float32),
                    residuals=np.zeros((5, 2), np.float32), source="trial.c3d")
    with pytest.raises(InputFileError, match="trial.c3d: labelled trial lacks marker-set labels LSHO"):
        calibrate(tiny_checkpoint(), rec, MS, seconds=0)


def test_stage_takes_the_subject_geometry_from_context_calibration(shared_c3d):
    from qtm_live.stages import catalog  # noqa: F401
    from qtm_live.stages.base import StageContext, build_stage

    rec = read_c3d(shared_c3d("qualisys_gait_cgm2_1_swimmer21.c3d")).slice_frames(0, 100)
    ctx = StageContext(markerset=MS, calibration=rec, extras={"checkpoint": tiny_checkpoint()})
    stage = build_stage("label_lstm", {"calibration_finetune_s": 0}, ctx)
    i, j = MS.index["LKNEE"], MS.index["LHIP"]
    pos = rec.select_points(MS.labels).positions
    assert stage._mean[i, j] == pytest.approx(np.linalg.norm(pos[:, i] - pos[:, j], axis=1).mean(), rel=1e-6)
