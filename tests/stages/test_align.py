"""The align stage: a transform on every frame, from the pelvis stage's output."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qtm_live.errors import ConfigError
from qtm_live.frame import Frame
from qtm_live.markerset import load_markerset
from qtm_live.pelvis.alignment import rotation_error_deg
from qtm_live.pelvis.estimate import Alignment
from qtm_live.stages.align import AlignStage
from qtm_live.stages.base import StageContext, build_stage
from qtm_live.stages.pelvis import PelvisStage
from qtm_live.testing.stage_checks import check_stage
from qtm_live.triangle_frame import apply
from tests.stages.test_pelvis_stage import ROLES, body_stream

MS = load_markerset()
CTX = StageContext(markerset=MS)


def pelvis_outputs(frames):
    st = PelvisStage(context=CTX)
    return [st.step(f) for f in frames]


def aligned(frames, mode="body"):
    st = AlignStage(AlignStage.Params(mode=mode), context=CTX)
    return [st.step(f) for f in pelvis_outputs(frames)]


def test_generic_stage_checks():
    frames, _ = body_stream(100, hide=ROLES, hide_from=50, hide_to=70)
    inputs = pelvis_outputs(frames)
    for mode in ("heading", "body"):
        check_stage(lambda m=mode: AlignStage(AlignStage.Params(mode=m), context=CTX), inputs)


def test_sources_through_a_loss():
    frames, _ = body_stream(200, hide=ROLES, hide_from=60, hide_to=150, new_ids_after=150)
    outs = aligned(frames)
    assert all(isinstance(o.meta["alignment"], Alignment) for o in outs)
    src = [o.meta["alignment"].source for o in outs]
    assert src[0] == "none" and np.array_equal(outs[0].meta["transform"], np.eye(4))
    assert src[40] == "measured"
    assert src[70] == "carried"
    assert src[140] == "held"
    assert np.array_equal(outs[140].meta["transform"], outs[120].meta["transform"])
    assert "measured" in src[150:185]
    for o in outs:
        t = o.meta["transform"]
        assert t.dtype == np.float64 and t.shape == (4, 4)
        assert o.meta["alignment_mode"] == "body"


def test_body_mode_brings_the_body_upright():
    frames, truth = body_stream(60)
    out = aligned(frames)[-1]
    upright = apply(out.meta["transform"], out.positions)
    tr = truth[-1]
    centre = MS.tpose_array[list(ROLES)].mean(axis=0)
    for i, label in enumerate(tr):
        if label >= 0:
            np.testing.assert_allclose(
                upright[i], MS.tpose_array[label] - centre, atol=8.0
            )  # 0.5 mm jitter x 0.8 m lever


def test_carried_transform_follows_the_visible_motion():
    # The body keeps turning while the whole pelvis is hidden: the carried transform must turn
    # with it (not stay frozen) for the coasting time.
    frames, _ = body_stream(120, hide=ROLES, hide_from=60, hide_to=120)
    outs = aligned(frames)
    t_hidden_start, t_later = outs[60].meta["transform"], outs[100].meta["transform"]
    assert outs[100].meta["alignment"].source == "carried"
    assert rotation_error_deg(t_hidden_start, t_later) > 5.0  # it moved with the body
    # ... and by about the right amount: compare with the transform the true pelvis would give.
    from qtm_live.pelvis.alignment import body_transform
    from qtm_live.pelvis.reference import reference_from_markerset

    rot = Rotation.from_euler(
        "xyz", [170 + 0.3 * 100, 40 + 0.2 * 100, 0.5 * 100], degrees=True
    ).as_matrix()
    p = MS.tpose_array @ rot.T + np.array([500.0, 0.0, 2000.0])
    true_t = body_transform(*(p[r] for r in ROLES), reference_from_markerset(MS))
    assert rotation_error_deg(true_t, t_later) < 5.0


def test_heading_mode_keeps_height():
    frames, _ = body_stream(60)
    out = aligned(frames, "heading")[-1]
    t = out.meta["transform"]
    np.testing.assert_allclose(t[2], [0, 0, 1, 0], atol=1e-12)
    assert out.meta["alignment_mode"] == "heading"


def test_needs_the_pelvis_stage_first():
    f = Frame(number=0, timestamp_us=0, positions=np.zeros((1, 3)), ids=np.zeros(1))
    with pytest.raises(RuntimeError, match="pelvis"):
        AlignStage(context=CTX).step(f)


def test_unknown_mode_is_a_config_error():
    with pytest.raises(ConfigError, match="mode"):
        build_stage("align", {"mode": "roll"}, CTX)
