"""Fuzzing the C3D reader (issue 11, item 4): mutated files give a Recording or one C3DError,
never another exception, a hang or an absurd allocation.

The seed is a small valid file written here. Hypothesis flips bytes (often in the header and
parameter blocks, where the sizes live), truncates, inserts and deletes bytes. A deadline per
example catches hangs; the example counts keep the whole file well under 30 s. Then a few
hand-made hostile headers that a random search is unlikely to hit: a huge frame count with
no point data, a huge frame count with point data, and a label parameter whose dimension count
turns the label text into dimensions (hundreds of millions of elements).
"""

from __future__ import annotations

import functools
import os
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qtm_live.c3dio import Recording, read_c3d, write_c3d
from qtm_live.errors import C3DError

pytestmark = pytest.mark.timeout(120)

# QTM_FUZZ_EXAMPLES=5000 runs a deeper, randomised campaign by hand; CI runs a fixed,
# reproducible set of examples that takes a few seconds.
_DEEP = int(os.environ.get("QTM_FUZZ_EXAMPLES", "0"))
FUZZ = settings(
    max_examples=_DEEP or 300,
    deadline=3000,  # ms per example: a hang fails here, not at the suite timeout
    derandomize=not _DEEP,
    suppress_health_check=[HealthCheck.too_slow],
    database=None,
)
SMALL = settings(FUZZ, max_examples=_DEEP or 100)


@functools.cache
def seed_bytes() -> bytes:
    """A small valid C3D: 12 frames, 3 points, some gaps, some gap-filled samples."""
    rng = np.random.default_rng(5)
    pos = rng.uniform(-1500, 1500, (12, 3, 3)).astype(np.float32)
    res = rng.uniform(0.2, 3.0, (12, 3)).astype(np.float32)
    pos[2:4, 1] = np.nan
    res[2:4, 1] = -1
    measured = np.ones((12, 3), bool)
    measured[6, 2] = False
    rec = Recording(["LHEAD", "RHEAD", "*2"], 100.0, pos, res, first_frame=3, measured=measured)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "seed.c3d"
        write_c3d(path, rec)
        return path.read_bytes()


def check(data: bytes) -> Recording | C3DError:
    """Read `data` as a file: a consistent Recording or a one-line C3DError naming the file."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzzed.c3d"
        path.write_bytes(data)
        try:
            rec = read_c3d(path)
        except C3DError as exc:
            msg = str(exc)
            assert msg.startswith(f"{path}: "), msg
            assert "\n" not in msg
            return exc
    f, p = rec.n_frames, rec.n_points
    assert rec.positions.shape == (f, p, 3) and rec.positions.dtype == np.float32
    assert rec.residuals.shape == (f, p) and len(rec.labels) == p
    assert np.isfinite(rec.rate) and rec.rate > 0
    assert (np.isnan(rec.positions[..., 0]) == (rec.residuals == -1)).all()
    return rec


def test_seed_file_reads():
    rec = check(seed_bytes())
    assert isinstance(rec, Recording)
    assert rec.labels == ["LHEAD", "RHEAD", "*2"] and rec.n_frames == 12 and rec.first_frame == 3


def _metadata_end() -> int:
    """Byte offset where the frame data starts: header word 9 is the first data block."""
    (data_block,) = struct.unpack("<h", seed_bytes()[16:18])
    return (data_block - 1) * 512


# Positions biased towards the header and parameter section, where sizes and counts live.
def _index(n: int):
    return st.one_of(st.integers(0, min(n, _metadata_end()) - 1), st.integers(0, n - 1))


@FUZZ
@given(st.data())
def test_byte_flips(data):
    buf = bytearray(seed_bytes())
    for _ in range(data.draw(st.integers(1, 8), label="flips")):
        i = data.draw(_index(len(buf)), label="at")
        buf[i] = data.draw(st.integers(0, 255), label="byte")
    check(bytes(buf))


@FUZZ
@given(st.data())
def test_truncations(data):
    good = seed_bytes()
    check(good[: data.draw(st.integers(0, len(good) - 1), label="cut")])


@FUZZ
@given(st.data())
def test_inserted_and_deleted_bytes(data):
    buf = bytearray(seed_bytes())
    i = data.draw(_index(len(buf)), label="at")
    if data.draw(st.booleans(), label="insert"):
        buf[i:i] = data.draw(st.binary(min_size=1, max_size=64), label="bytes")
    else:
        del buf[i : i + data.draw(st.integers(1, 64), label="length")]
    check(bytes(buf))


@SMALL
@given(st.binary(min_size=0, max_size=4096))
def test_random_bytes(blob):
    check(blob)


@SMALL
@given(st.binary(min_size=2, max_size=4096))
def test_random_bytes_behind_a_valid_header(blob):
    # Keeps the first block (header) and replaces the parameters with noise.
    check(seed_bytes()[:512] + blob)


# -- hand-made hostile headers -------------------------------------------------------------------


def _params(data: bytes) -> dict[str, tuple[int, int, list[int]]]:
    """'GROUP:NAME' -> (offset of its dimension-count byte, bytes per element, dimensions),
    read straight from the parameter section (C3D spec layout), independent of the c3d package."""
    start = (data[0] - 1) * 512 + 4
    groups, raw = {}, []
    i = start
    while True:
        n_chars, gid = struct.unpack("bb", data[i : i + 2])
        if n_chars == 0 or gid == 0:
            break
        name = data[i + 2 : i + 2 + abs(n_chars)].decode()
        j = i + 2 + abs(n_chars)
        (offset,) = struct.unpack("<h", data[j : j + 2])
        if gid < 0:
            groups[-gid] = name
        else:
            bpe = struct.unpack("b", data[j + 2 : j + 3])[0]
            n_dims = data[j + 3]
            raw.append((gid, name, j + 3, bpe, list(data[j + 4 : j + 4 + n_dims])))
        if offset == 0:
            break
        i = j + offset
    return {f"{groups[g]}:{n}": (k, b, d) for g, n, k, b, d in raw}


def _patch(data: bytearray, key: str, value: bytes) -> None:
    at, _bpe, dims = _params(bytes(data))[key]
    first = at + 1 + len(dims)
    data[first : first + len(value)] = value


def test_param_locator_agrees_with_the_reader():
    p = _params(seed_bytes())
    at, bpe, dims = p["POINT:LABELS"]
    assert bpe == -1 and dims == [5, 3]  # 3 labels of 5 characters ("LHEAD")
    assert seed_bytes()[at] == 2 and seed_bytes()[at + 3 : at + 8] == b"LHEAD"
    assert p["POINT:USED"][2] == [] and p["POINT:RATE"][1] == 4


# Each of these hung or would hang for minutes before c3dio's size checks: fail fast.
@pytest.mark.timeout(30)
def test_huge_frame_count_without_point_data():
    # POINT:USED = 0 (and header word 2 to match) with an end frame of ~4 billion: every frame
    # is 0 bytes, so the c3d package would loop 4e9 times. Must fail fast instead.
    buf = bytearray(seed_bytes())
    _patch(buf, "POINT:USED", struct.pack("<H", 0))
    buf[2:4] = struct.pack("<h", 0)
    _patch(buf, "TRIAL:ACTUAL_END_FIELD", struct.pack("<HH", 65535, 65535))
    out = check(bytes(buf))
    assert isinstance(out, C3DError) and "frames" in str(out)


@pytest.mark.timeout(30)
def test_huge_frame_count_with_point_data():
    buf = bytearray(seed_bytes())
    _patch(buf, "TRIAL:ACTUAL_END_FIELD", struct.pack("<HH", 65535, 65535))
    out = check(bytes(buf))
    assert isinstance(out, C3DError) and "truncated" in str(out)


def test_zero_points_and_a_sane_frame_count_reads_as_empty_frames():
    # A degenerate but consistent file: 12 frames of no points.
    buf = bytearray(seed_bytes())
    _patch(buf, "POINT:USED", struct.pack("<H", 0))
    buf[2:4] = struct.pack("<h", 0)
    out = check(bytes(buf))
    assert isinstance(out, Recording) and out.positions.shape == (12, 0, 3)


@pytest.mark.timeout(30)
def test_label_dimensions_of_empty_strings():
    # POINT:LABELS (5, 3) rewritten as 4 dimensions (0, 255, 255, 255): a word length of 0
    # makes the data 0 bytes, so the parameter parses, and the c3d package then builds 16.6
    # million empty strings one at a time (over 20 s measured). Must be refused at once.
    buf = bytearray(seed_bytes())
    at, _bpe, _dims = _params(bytes(buf))["POINT:LABELS"]
    buf[at : at + 5] = bytes([4, 0, 255, 255, 255])
    out = check(bytes(buf))
    assert isinstance(out, C3DError) and "POINT:LABELS has impossible dimensions" in str(out)


@pytest.mark.parametrize("n_dims", [3, 4, 6])
def test_label_dimension_count_flipped(n_dims):
    # Flipping the dimension count of POINT:LABELS makes the label text be read as
    # dimensions ("LHE..." = 76 * 72 * 69 ...): a clear error, not an allocation.
    buf = bytearray(seed_bytes())
    at, _bpe, _dims = _params(bytes(buf))["POINT:LABELS"]
    buf[at] = n_dims
    out = check(bytes(buf))
    assert isinstance(out, C3DError)
