"""C3D reading and writing: the five real recordings, round trips of files we write, broken files."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from qtm_live.c3dio import Recording, read_c3d, recording_frames, write_c3d
from qtm_live.errors import C3DError


def raw_point_block(path: Path) -> tuple[np.ndarray, float]:
    """Read the point data of a float, Intel, analog-free C3D straight from its bytes.

    Independent of the c3d package: header word 2 = points, words 4-5 = first/last frame,
    words 7-8 = scale (float), word 9 = first data block. Returns (frames, points, 4) float32
    (x, y, z, fourth word) and the scale.
    """
    b = path.read_bytes()
    assert b[1] == 0x50, "not a C3D header"
    n_points, n_analog, first, last = struct.unpack("<hhHH", b[2:10])
    (scale,) = struct.unpack("<f", b[12:16])
    (data_block,) = struct.unpack("<h", b[16:18])
    param_block = b[0]
    assert b[(param_block - 1) * 512 + 3] == 84, "expected Intel processor type"
    assert scale < 0 and n_analog == 0, "this helper reads float, analog-free files only"
    n_frames = last - first + 1
    block = np.frombuffer(
        b, dtype="<f4", offset=(data_block - 1) * 512, count=n_frames * n_points * 4
    ).reshape(n_frames, n_points, 4)
    return block, abs(scale)


# -- the real recordings -------------------------------------------------------------------------


def test_raw_240hz_take_shapes_and_gaps_match_the_bytes(shared_c3d):
    path = shared_c3d("raw_kneeltorun_240hz.c3d")
    rec = read_c3d(path)
    assert rec.positions.shape == (1479, 75, 3) and rec.positions.dtype == np.float32
    assert rec.residuals.shape == (1479, 75)
    assert rec.rate == 240.0 and rec.first_frame == 1
    assert rec.labels == [f"*{i}" for i in range(75)]
    assert rec.unidentified().all()
    assert rec.source == str(path)

    block, scale = raw_point_block(path)
    word = np.nan_to_num(block[..., 3]).astype(np.int32)
    # A gap in the bytes is a negative fourth word (residual -1) or NaN coordinates. This
    # export writes its gaps as NaN x, y, z with a fourth word of 0 (none is negative); the
    # reader reports every gap, of either kind, as NaN position and residual -1.
    missing = (word < 0) | np.isnan(block[..., :3]).any(axis=-1)
    assert missing.sum() > 1000  # this take is full of gaps (about 980 tracklets)
    np.testing.assert_array_equal(~rec.present, missing)
    np.testing.assert_array_equal(np.isnan(rec.positions).any(axis=-1), missing)
    np.testing.assert_array_equal(rec.residuals[missing], -1.0)
    # Present samples: positions exactly the file's floats, residual = low byte * scale.
    np.testing.assert_array_equal(rec.positions[~missing], block[..., :3][~missing])
    np.testing.assert_allclose(rec.residuals[~missing], (word[~missing] & 0xFF) * scale, rtol=1e-6)
    assert (rec.residuals[~missing] >= 0).all()


@pytest.mark.parametrize(
    ("name", "frames", "n_labels", "rate", "first_label", "last_label"),
    [
        ("qualisys_gait_cgm2_1.c3d", 344, 49, 100.0, "LFHD", None),
        ("qualisys_gait_cgm2_1_swimmer21.c3d", 344, 21, 100.0, "LHEAD", "RHAND"),
        ("qualisys_isb_200hz.c3d", 340, 55, 200.0, "L_IAS", None),
        ("qualisys_isb_200hz_swimmer21.c3d", 170, 21, 200.0, "LHEAD", "RHAND"),
    ],
)
def test_labelled_takes(shared_c3d, name, frames, n_labels, rate, first_label, last_label):
    rec = read_c3d(shared_c3d(name))
    assert rec.positions.shape == (frames, n_labels, 3)
    assert rec.residuals.shape == (frames, n_labels)
    assert rec.rate == rate and len(rec.labels) == n_labels
    assert rec.labels[0] == first_label
    if last_label:
        assert rec.labels[-1] == last_label
    assert len(set(rec.labels)) == n_labels and not rec.unidentified().any()
    assert rec.present.all()  # labelled exports with no gaps
    assert (rec.residuals >= 0).all()
    # Millimetres: a walking subject's markers span about a metre or more in height.
    z = rec.positions[..., 2]
    assert 800 < np.nanmax(z) - np.nanmin(z) < 2500


def test_swimmer21_takes_use_the_marker_set_order(shared_c3d):
    from qtm_live.markerset import SWIMMER21_LABELS

    for name in ("qualisys_gait_cgm2_1_swimmer21.c3d", "qualisys_isb_200hz_swimmer21.c3d"):
        assert read_c3d(shared_c3d(name)).labels == list(SWIMMER21_LABELS)


def test_reduced_take_equals_its_source(shared_c3d):
    # The _swimmer21 gait file is the full take renamed: LHEAD = LFHD, frame for frame.
    full = read_c3d(shared_c3d("qualisys_gait_cgm2_1.c3d"))
    small = read_c3d(shared_c3d("qualisys_gait_cgm2_1_swimmer21.c3d"))
    np.testing.assert_allclose(
        small.select_points(["LHEAD"]).positions, full.select_points(["LFHD"]).positions, atol=0.01
    )


# -- round trips --------------------------------------------------------------------------------


def _recording(n_frames=40, n_points=6, seed=0, first_frame=17, rate=150.0) -> Recording:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-2000, 2000, (n_frames, n_points, 3)).astype(np.float32)
    res = rng.uniform(0.1, 25.0, (n_frames, n_points)).astype(np.float32)
    gaps = rng.random((n_frames, n_points)) < 0.2
    pos[gaps] = np.nan
    res[gaps] = -1.0
    measured = rng.random((n_frames, n_points)) > 0.1
    return Recording(
        labels=[f"M{i}" for i in range(n_points)],
        rate=rate,
        positions=pos,
        residuals=res,
        first_frame=first_frame,
        measured=measured,
    )


def test_round_trip(tmp_path):
    rec = _recording()
    path = tmp_path / "rt.c3d"
    write_c3d(path, rec)
    back = read_c3d(path)
    assert back.labels == rec.labels
    assert back.rate == rec.rate and back.first_frame == 17
    gaps = np.isnan(rec.positions[..., 0])
    np.testing.assert_array_equal(~back.present, gaps)
    np.testing.assert_array_equal(back.positions, rec.positions)  # exact, NaN where missing
    np.testing.assert_array_equal(back.residuals[gaps], -1.0)
    measured = rec.measured & ~gaps
    modelled = ~rec.measured & ~gaps
    assert measured.any() and modelled.any()
    np.testing.assert_allclose(back.residuals[measured], rec.residuals[measured], atol=0.1)
    # Samples marked not measured (gap-filled) come back with residual 0 but are present.
    np.testing.assert_array_equal(back.residuals[modelled], 0.0)
    assert back.present[modelled].all()


def test_round_trip_residual_range_and_label_length(tmp_path):
    rec = _recording(n_frames=3, n_points=3)
    rec.measured = None
    rec.positions[:] = 100.0
    rec.residuals[:] = np.array([0.0, 0.04, 99.0], np.float32)  # below and above the range
    rec.labels = ["A" * 40, "B", ""]
    path = tmp_path / "r.c3d"
    write_c3d(path, rec)
    back = read_c3d(path)
    # A measured sample keeps a positive residual (0 would mean modelled); 25.5 mm is the top.
    np.testing.assert_allclose(back.residuals[0], [0.1, 0.1, 25.5], atol=1e-5)
    assert back.labels[0] == "A" * 30 and back.labels[1] == "B"


def test_round_trip_many_points_and_frames(tmp_path):
    # A raw synthetic export can hold hundreds of trajectories (more than the 255 a C3D
    # parameter dimension allows, so labels go to LABELS, LABELS2, ...) and > 65535 frames.
    rec = _recording(n_frames=4, n_points=600, first_frame=1)
    rec.labels = [f"*{i}" for i in range(600)]
    write_c3d(tmp_path / "wide.c3d", rec)
    back = read_c3d(tmp_path / "wide.c3d")
    assert back.labels == rec.labels
    np.testing.assert_array_equal(back.positions, rec.positions)

    n = 70_000
    long = Recording(
        labels=["a"],
        rate=100.0,
        positions=np.full((n, 1, 3), 5.0, np.float32),
        residuals=np.ones((n, 1), np.float32),
    )
    write_c3d(tmp_path / "long.c3d", long)
    assert read_c3d(tmp_path / "long.c3d").n_frames == n


def test_zero_xyz_is_read_as_a_gap(tmp_path):
    # Some QTM versions write gaps as x=y=z=0 with residual 0: read as missing. (A real
    # marker exactly at the origin is therefore lost; it never happens in practice.)
    rec = _recording(n_frames=2, n_points=2)
    rec.measured = None
    rec.positions[:] = 50.0
    rec.residuals[:] = 1.0
    rec.positions[1, 0] = 0.0
    path = tmp_path / "z.c3d"
    write_c3d(path, rec)
    back = read_c3d(path)
    assert back.present.tolist() == [[True, True], [False, True]]
    assert back.residuals[1, 0] == -1.0


def test_write_rejects_inconsistent_recordings(tmp_path):
    rec = _recording(n_frames=2, n_points=2)
    with pytest.raises(C3DError, match="2 labels for 3 points"):
        write_c3d(
            tmp_path / "a.c3d", Recording(["a", "b"], 100.0, np.zeros((2, 3, 3)), np.zeros((2, 3)))
        )
    with pytest.raises(C3DError, match="empty C3D"):
        write_c3d(tmp_path / "a.c3d", Recording([], 100.0, np.zeros((0, 0, 3)), np.zeros((0, 0))))
    with pytest.raises(C3DError, match=r"positions must be \(frames, points, 3\)"):
        write_c3d(
            tmp_path / "a.c3d", Recording(["a"], 100.0, np.zeros((2, 1, 2)), np.zeros((2, 1)))
        )
    with pytest.raises(C3DError, match="cannot write"):
        write_c3d(tmp_path / "no" / "such" / "dir.c3d", rec)


# -- broken files --------------------------------------------------------------------------------


def _valid_bytes(tmp_path) -> bytes:
    path = tmp_path / "valid.c3d"
    write_c3d(path, _recording(n_frames=30, n_points=4))
    return path.read_bytes()


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda good: good[: len(good) // 2], "truncated"),
        (lambda good: good[:1000], ""),
        (lambda good: np.random.default_rng(1).bytes(4096), "not a readable C3D"),
        (lambda good: b"", "only 0 bytes"),
        (lambda good: b"hello", "only 5 bytes"),
    ],
    ids=["truncated-half", "truncated-in-parameters", "garbage", "empty", "tiny"],
)
def test_broken_files_give_one_c3derror_naming_the_file(tmp_path, make, expected):
    path = tmp_path / "broken.c3d"
    path.write_bytes(make(_valid_bytes(tmp_path)))
    with pytest.raises(C3DError) as err:
        read_c3d(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg
    assert expected in msg


@pytest.mark.parametrize(
    ("rate", "words"),
    [
        (1e7, "POINT:RATE 1e+07 Hz is outside the supported 1-5000 Hz"),  # was a MemoryError
        (5000.5, "POINT:RATE 5000.5 Hz is outside"),
        (0.5, "POINT:RATE 0.5 Hz is outside"),
    ],
)
def test_frame_rate_outside_the_supported_range_is_refused(tmp_path, rate, words):
    path = tmp_path / "fast.c3d"
    write_c3d(path, _recording(n_frames=3, n_points=2, rate=rate))
    with pytest.raises(C3DError) as err:
        read_c3d(path)
    assert str(err.value).startswith(f"{path}: {words}")


@pytest.mark.parametrize("rate", [1.0, 5000.0])
def test_frame_rate_at_the_limits_is_read(tmp_path, rate):
    path = tmp_path / "edge.c3d"
    write_c3d(path, _recording(n_frames=3, n_points=2, rate=rate))
    assert read_c3d(path).rate == rate


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(C3DError, match=r"nope\.c3d: cannot read"):
        read_c3d(tmp_path / "nope.c3d")
    with pytest.raises(C3DError, match="cannot read"):
        read_c3d(tmp_path)


# -- helpers -------------------------------------------------------------------------------------


def test_recording_frames():
    rec = _recording(n_frames=5, n_points=4, first_frame=10, rate=200.0)
    frames = list(recording_frames(rec))
    assert len(frames) == 5
    for i, fr in enumerate(frames):
        present = rec.present[i]
        assert fr.number == 10 + i and fr.timestamp_us == i * 5000
        np.testing.assert_array_equal(fr.ids, np.flatnonzero(present))
        np.testing.assert_array_equal(fr.positions, rec.positions[i, present])
        np.testing.assert_array_equal(fr.residuals, rec.residuals[i, present])
        assert (fr.labels == -1).all() and (fr.track_ids == -1).all()
    # Restricted to some points: ids stay the file's point indices.
    sub = list(recording_frames(rec, points=np.array([3, 1])))
    for i, fr in enumerate(sub):
        expected = [p for p in (3, 1) if rec.present[i, p]]
        assert fr.ids.tolist() == expected


def test_slice_and_select():
    rec = _recording(n_frames=10, n_points=4, first_frame=5)
    part = rec.slice_frames(2, 6)
    assert part.n_frames == 4 and part.first_frame == 7
    np.testing.assert_array_equal(part.positions, rec.positions[2:6])
    np.testing.assert_array_equal(part.measured, rec.measured[2:6])
    sel = rec.select_points(["M3", "M0"])
    assert sel.labels == ["M3", "M0"]
    np.testing.assert_array_equal(sel.positions[:, 0], rec.positions[:, 3])
    with pytest.raises(KeyError, match="NOPE"):
        rec.select_points(["M0", "NOPE"])
    # Copies, not views: changing the slice leaves the recording alone.
    part.positions[:] = 0
    assert not (rec.positions[2:6] == 0).all()
