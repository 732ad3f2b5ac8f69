"""The pelvis candidates' shape tests (qtm_live/kernels/triangles.py, via candidates._passing)
against the numpy code they replaced: random window shapes near and far from the reference
of swimmer21 (spine angle dominant) and pig21 (not), with and without the calibrated short
cut, every spine choice: the same triangles pass, in the same order, with the same costs."""

from __future__ import annotations

import numpy as np
import pytest

from qtm_live.markerset import load_markerset
from qtm_live.pelvis.candidates import _OTHERS, FastMatch, _passing, _Shapes
from qtm_live.stages.base import StageContext, build_stage

PIG21 = "configs/markersets/pig21.yaml"


def reference_passing(shapes, spine, ref, tol, min_common, max_triangles, fast):
    """candidates._passing's tests before the kernel (numpy), as (cost, index) best first."""
    ang_mean, ang_sd, sides, size = shapes.ang_mean, shapes.ang_sd, shapes.sides, shapes.size
    n_common, verts = shapes.n_common, shapes.verts
    sw, ww = ref.d_spine_waist, ref.d_waists
    m_sp, m_w = ref.angles[0], 0.5 * (ref.angles[1] + ref.angles[2])
    t = np.arange(len(verts))
    w1, w2 = _OTHERS[spine, 0], _OTHERS[spine, 1]
    th_sp, th_w1, th_w2 = ang_mean[t, spine], ang_mean[t, w1], ang_mean[t, w2]
    d1, d2, dw = sides[t, spine, 0], sides[t, spine, 1], sides[t, spine, 2]
    k = size[t, spine]
    sw_k, ww_k = sw * k, ww * k
    good = np.all(ang_sd < tol.sd_angle_deg, axis=1)
    iso = (np.abs(d1 - d2) < tol.side_mm) & (np.abs(th_w1 - th_w2) < tol.waist_angle_deg)
    if ref.spine_dominant:
        good &= th_sp > th_w1 + th_w2
    good &= np.abs(th_sp - m_sp) < tol.spine_angle_deg
    good &= (np.abs(th_w1 - m_w) < tol.waist_angle_deg) & (
        np.abs(th_w2 - m_w) < tol.waist_angle_deg
    )
    good &= (
        (np.abs(d1 - sw_k) < tol.side_mm)
        & (np.abs(d2 - sw_k) < tol.side_mm)
        & (np.abs(dw - ww_k) < tol.side_mm)
    )
    is_fast = n_common < min_common
    tight = np.zeros(len(verts), bool)
    if fast is not None:
        lo_ref, hi_ref = sorted((ref.d_spine_left, ref.d_spine_right))
        w_lo_ref, w_hi_ref = sorted((ref.angles[1], ref.angles[2]))
        tight = (
            (np.abs(np.minimum(d1, d2) - lo_ref * k) < fast.side_mm)
            & (np.abs(np.maximum(d1, d2) - hi_ref * k) < fast.side_mm)
            & (np.abs(dw - ww_k) < fast.side_mm)
            & (np.abs(th_sp - m_sp) < fast.angle_deg)
            & (np.abs(np.minimum(th_w1, th_w2) - w_lo_ref) < fast.angle_deg)
            & (np.abs(np.maximum(th_w1, th_w2) - w_hi_ref) < fast.angle_deg)
        )
    good &= np.where(is_fast, tight, iso | tight)
    cost = (
        (np.abs(d1 - sw_k) + np.abs(d2 - sw_k) + np.abs(dw - ww_k)) / tol.side_mm
        + np.abs(th_sp - m_sp) / tol.spine_angle_deg
        + (np.abs(th_w1 - m_w) + np.abs(th_w2 - m_w)) / tol.waist_angle_deg
    )
    best = np.flatnonzero(good)[np.argsort(cost[good])][:max_triangles]
    return list(zip(cost[best].tolist(), best.tolist()))


def _shapes(rng, ref, n):
    """Random window geometry of n triangles around the reference's."""
    base_ang = np.array([ref.angles[0], ref.angles[1], ref.angles[2]])
    ang_mean = base_ang[rng.permutation(3)] + rng.normal(0, 6, (n, 3))
    ang_sd = np.abs(rng.normal(0, 3, (n, 3)))
    lengths = np.array([ref.d_spine_left, ref.d_spine_right, ref.d_waists])
    sides = lengths[None, None, :] * rng.uniform(0.85, 1.15, (n, 3, 1)) + rng.normal(
        0, 20, (n, 3, 3)
    )
    size = np.clip(rng.uniform(0.8, 1.2, (n, 3)), 0.85, 1.15)
    n_common = rng.integers(2, 25, n)
    verts = np.arange(3 * n).reshape(n, 3)
    both = np.ones((20, n), bool)
    return _Shapes(verts, both, n_common, ang_mean, ang_sd, sides, size, np.zeros((n, 3)))


@pytest.mark.parametrize("markerset", [None, PIG21])
def test_passing_matches_numpy(markerset):
    stage = build_stage("pelvis", {}, StageContext(markerset=load_markerset(markerset)))
    ref, tol = stage.ref, stage.tol
    rng = np.random.default_rng(17)
    passed = 0
    for trial in range(1500):
        shapes = _shapes(rng, ref, int(rng.integers(1, 120)))
        spine = rng.integers(0, 3, len(shapes.verts))
        fast = FastMatch(3, 12.0, 6.0) if trial % 2 else None
        args = (shapes, spine, ref, tol, 10, 64, fast)
        want = reference_passing(*args)
        assert _passing(*args) == want
        passed += len(want)
    assert passed > 500  # the tests pass often enough to mean something
