"""The swimmer marker set: labels, broken YAMLs rejected with one line naming the key, scaling,
reference geometry."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from qtm_live.cli import main
from qtm_live.errors import ConfigError
from qtm_live.markerset import (
    DEFAULT_MARKERSET,
    SWIMMER21_LABELS,
    load_markerset,
    reference_geometry,
    triangle_angles_deg,
)

ROOT = Path(__file__).resolve().parent.parent
# fmt: off
ISSUE_ORDER = [
    "LHEAD", "RHEAD", "LSHO", "RSHO", "CHST", "STOM", "SPINE", "LWAIST", "RWAIST", "LHIP", "RHIP",
    "LKNEE", "RKNEE", "LCALF", "RCALF", "LANKLE", "RANKLE", "LELBOW", "RELBOW", "LHAND", "RHAND",
]
# fmt: on


@pytest.fixture(scope="module")
def ms():
    return load_markerset()


@pytest.fixture(scope="module")
def base_yaml() -> dict:
    return yaml.safe_load(DEFAULT_MARKERSET.read_text())


def test_loads_21_labels_in_the_issue_order(ms):
    assert ms.labels == ISSUE_ORDER == list(SWIMMER21_LABELS)
    assert ms.n_markers == 21
    assert ms.index["SPINE"] == 6 and ms.index["RHAND"] == 20
    assert ms.tpose_array.shape == (21, 3)


def test_segments_sides_colours_and_bones(ms):
    assert sorted(ms.segment_members["pelvis"]) == [
        ms.index[n] for n in ("SPINE", "LWAIST", "RWAIST")
    ]
    assert sum(len(v) for v in ms.segment_members.values()) == 21
    for m in ms.markers:
        expected = (
            "left" if m.name.startswith("L") else "right" if m.name.startswith("R") else "centre"
        )
        assert m.side == expected, m.name
        # Left markers at +y, right at -y, centre on the midline (+y is left).
        y = m.tpose[1]
        assert (y > 0) if expected == "left" else (y < 0) if expected == "right" else (y == 0)
    rgb = ms.colors_rgb()
    assert len(rgb) == 21 and all(0 <= c <= 255 for col in rgb for c in col)
    assert len(set(rgb)) == 21  # every marker its own colour
    for a, b in ms.bone_indices:
        assert 0 <= a < 21 and 0 <= b < 21 and a != b


def test_tpose_is_plausible_for_a_175_cm_adult(ms):
    pos = {m.name: np.array(m.tpose) for m in ms.markers}
    assert ms.reference_height_mm == 1750
    assert 1550 < pos["LHEAD"][2] < 1750  # temples below the vertex
    assert pos["LANKLE"][2] < pos["LCALF"][2] < pos["LKNEE"][2] < pos["LHIP"][2] < pos["LWAIST"][2]
    assert pos["SPINE"][0] < 0 < pos["CHST"][0]  # sacrum behind, sternum in front (+x forward)
    # T-pose: arms out sideways, hands farther out than elbows, about shoulder height.
    assert pos["LHAND"][1] > pos["LELBOW"][1] > pos["LSHO"][1]
    assert abs(pos["LHAND"][2] - pos["LSHO"][2]) < 100


def test_scaling_multiplies_every_coordinate(ms):
    small = ms.scaled(1600)
    assert small.reference_height_mm == 1600
    np.testing.assert_allclose(small.tpose_array, ms.tpose_array * (1600 / 1750))
    assert small.labels == ms.labels
    # Distances scale the same way, angles do not change.
    g, gs = reference_geometry(ms), reference_geometry(small)
    assert gs.distance("LSHO", "RSHO") == pytest.approx(g.distance("LSHO", "RSHO") * 1600 / 1750)
    for tri, angles in g.triangle_angles_deg.items():
        assert gs.triangle_angles_deg[tri] == pytest.approx(angles)
    with pytest.raises(ValueError):
        ms.scaled(0)
    # The original is unchanged (models are frozen copies).
    assert ms.reference_height_mm == 1750


def test_with_positions(ms):
    pos = ms.tpose_array + 10.0
    moved = ms.with_positions(pos)
    np.testing.assert_allclose(moved.tpose_array, pos)
    with pytest.raises(ValueError, match=r"\(21, 3\)"):
        ms.with_positions(pos[:20])


def test_reference_geometry_of_the_pelvis_triangle_by_hand(ms):
    # T-pose: SPINE (-105, 0, 1000), LWAIST (0, 150, 1055), RWAIST (0, -150, 1055).
    # |SPINE-LWAIST| = sqrt(105^2 + 150^2 + 55^2) = sqrt(11025 + 22500 + 3025) = sqrt(36550)
    # |LWAIST-RWAIST| = 300. Isosceles: the angle at each waist marker has
    # cos = (300/2) / sqrt(36550), and the angle at SPINE is 180 - 2 * that.
    geo = reference_geometry(ms)
    side = math.sqrt(36550.0)
    assert geo.distance("SPINE", "LWAIST") == pytest.approx(side)
    assert geo.distance("RWAIST", "SPINE") == pytest.approx(side)  # either order
    assert geo.distance("LWAIST", "RWAIST") == pytest.approx(300.0)
    waist = math.degrees(math.acos(150.0 / side))
    a_spine, a_l, a_r = geo.triangle_angles_deg[("SPINE", "LWAIST", "RWAIST")]
    assert a_l == pytest.approx(waist) and a_r == pytest.approx(waist)
    assert a_spine == pytest.approx(180.0 - 2 * waist)
    assert len(geo.distances_mm) == 21 * 20 // 2


def test_triangle_angles_vectorised():
    a = np.array([[0.0, 0, 0], [0, 0, 0]])
    b = np.array([[1.0, 0, 0], [2, 0, 0]])
    c = np.array([[0.0, 1, 0], [0, 2 * math.sqrt(3), 0]])
    ang = triangle_angles_deg(a, b, c)
    np.testing.assert_allclose(ang[0], [90, 45, 45])
    np.testing.assert_allclose(ang[1], [90, 60, 30])
    np.testing.assert_allclose(ang.sum(axis=1), 180)


def test_reference_geometry_from_given_positions(ms):
    pos = ms.tpose_array.copy()
    pos[ms.index["LWAIST"]] += [0, 50, 0]
    geo = reference_geometry(ms, pos)
    assert geo.distance("LWAIST", "RWAIST") == pytest.approx(350.0)


def _edit(d: dict, change: str) -> None:
    if change == "unknown top key":
        d["colour_scheme"] = "bright"
    elif change == "unknown marker key":
        d["markers"][3]["colour"] = "#ffffff"
    elif change == "bone naming a missing marker":
        d["bones"].append(["LHEAD", "LFOOT"])
    elif change == "duplicate marker name":
        d["markers"][4]["name"] = "LSHO"
    elif change == "segment with no markers":
        d["segments"].append({"name": "tail"})
    elif change == "marker naming an unknown segment":
        d["markers"][5]["segment"] = "belly"
    elif change == "triangle naming a missing marker":
        d["triangles"].append(["LHEAD", "RHEAD", "NOSE"])
    elif change == "bad colour":
        d["markers"][0]["color"] = "red"
    elif change == "tpose with two coordinates":
        d["markers"][0]["tpose"] = [1, 2]
    else:  # pragma: no cover
        raise AssertionError(change)


BROKEN = {
    "unknown top key": "colour_scheme: unknown key",
    "unknown marker key": "markers.3.colour: unknown key",
    "bone naming a missing marker": "bones.24: names missing marker 'LFOOT'",
    "duplicate marker name": "duplicate marker name 'LSHO' (markers.2 and markers.4)",
    "segment with no markers": "segments.11: segment 'tail' has no markers",
    "marker naming an unknown segment": "markers.5.segment: STOM names unknown segment 'belly'",
    "triangle naming a missing marker": "triangles.10: names missing marker 'NOSE'",
    "bad colour": "markers.0.color:",
    "tpose with two coordinates": "markers.0.tpose",
}


@pytest.mark.parametrize("change", list(BROKEN))
def test_broken_yaml_gives_one_line_naming_the_key(tmp_path, base_yaml, change):
    d = copy.deepcopy(base_yaml)
    _edit(d, change)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError) as err:
        load_markerset(path)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    assert BROKEN[change] in msg
    # pydantic's internal wording stays out of the user's way.
    assert "Value error" not in msg and "<root>" not in msg


@pytest.mark.parametrize("change", ["bone naming a missing marker", "unknown marker key"])
def test_broken_yaml_through_the_command(tmp_path, capsys, base_yaml, change):
    d = copy.deepcopy(base_yaml)
    _edit(d, change)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(d))
    assert main(["markerset", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("qtm-live markerset: error: ")
    assert BROKEN[change] in err


def test_broken_yaml_console_command_has_no_traceback(tmp_path):
    errors = {}
    for name, text in {
        "bad.yaml": "name: x\nreference_height_mm: 1750\nsegments: []\nmarkers: []\nwings: 2\n",
        "notyaml.yaml": "markers: [unclosed\n",
        "list.yaml": "- 1\n- 2\n",
    }.items():
        (tmp_path / name).write_text(text)
        proc = subprocess.run(
            [sys.executable, "-m", "qtm_live.cli", "markerset", str(tmp_path / name)],
            check=False,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        assert proc.stderr.count("\n") == 1 and name in proc.stderr
        errors[name] = proc.stderr
    assert "wings: unknown key" in errors["bad.yaml"]
    assert "not valid YAML at line" in errors["notyaml.yaml"]
    assert "expected a mapping" in errors["list.yaml"]


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: cannot read"):
        load_markerset(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("markers: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML at line \d"):
        load_markerset(bad)


def test_markerset_command_prints_geometry(capsys):
    assert main(["markerset", "--height", "1600"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("swimmer21: 21 markers, 11 segments")
    # Pelvis triangle scaled: 300 * 1600 / 1750 = 274 mm between the waist markers.
    assert "SPINE-LWAIST-RWAIST: sides" in out and " 274 " in out
