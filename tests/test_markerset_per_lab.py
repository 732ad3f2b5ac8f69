"""A marker set per lab, without code: train for a third set on a small budget, then label with
it end to end; the bundled pig21 set names its own checkpoint."""

from __future__ import annotations

import csv

import pytest

from qtm_live.cli import main
from qtm_live.errors import ConfigError
from qtm_live.labeller.checkpoint import load_checkpoint
from qtm_live.markerset import load_markerset, markerset_checkpoint
from tests.conftest import ROOT, TEST_DATA

LAB19 = TEST_DATA / "markersets" / "lab19.yaml"
PIG21 = ROOT / "configs" / "markersets" / "pig21.yaml"


@pytest.fixture(scope="module")
def lab_checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab") / "lab19.pt"
    code = main(
        [
            "train",
            "--markerset",
            str(LAB19),
            "--synth-takes",
            "4",
            "--synth-seconds",
            "3",
            "--epochs",
            "1",
            "--steps",
            "4",
            "--batch",
            "16",
            "-o",
            str(out),
        ]
    )
    assert code == 0
    return out


def test_training_for_a_lab_marker_set_records_it(lab_checkpoint):
    ckpt = load_checkpoint(lab_checkpoint)
    ms = load_markerset(LAB19)
    assert list(ckpt.labels) == ms.labels and len(ckpt.labels) == 19
    assert ckpt.record["markerset"] == "lab19"
    assert ckpt.cfg.n_classes == 20


def test_a_lab_marker_set_labels_a_take_end_to_end(lab_checkpoint, tmp_path, capsys, caplog):
    take = tmp_path / "t.c3d"
    assert (
        main(
            [
                "synth",
                "--action",
                "front_crawl",
                "--seconds",
                "3",
                "--subject-seed",
                "4",
                "--markerset",
                str(LAB19),
                "-o",
                str(take),
            ]
        )
        == 0
    )
    out = tmp_path / "a.csv"
    code = main(
        [
            "label",
            str(take),
            "--markerset",
            str(LAB19),
            "--checkpoint",
            str(lab_checkpoint),
            "--assignments",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    # the geometry chain needs the hands: said, not a crash
    assert "geometry cross-check is off" in caplog.text
    names = set(load_markerset(LAB19).labels)
    truth = {}
    with open(tmp_path / "t.truth.csv") as fh:
        for row in csv.DictReader(fh):
            truth[int(row["point"])] = row["label"]
    pelvis_right = 0
    with open(out) as fh:
        for row in csv.DictReader(fh):
            assert row["label"] in names or row["label"] == ""  # "": left unlabelled
            if row["label"] in ("SPINE", "LWAIST", "RWAIST"):
                pelvis_right += truth[int(row["point"])] == row["label"]
    assert pelvis_right > 3 * 150  # the pelvis stage works on the lab's own geometry


def test_a_checkpoint_of_another_marker_set_is_refused(lab_checkpoint, tmp_path, capsys):
    take = TEST_DATA / "synth_d07_walk_floor.c3d"
    code = main(
        [
            "label",
            str(take),
            "--checkpoint",
            str(lab_checkpoint),
            "--assignments",
            str(tmp_path / "a.csv"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "do not match marker set swimmer21" in err


def test_pig21_names_its_shipped_checkpoint():
    ms = load_markerset(PIG21)
    path = markerset_checkpoint(ms)
    assert path is not None and path.name == "pig21.pt"
    ckpt = load_checkpoint(path)
    assert list(ckpt.labels) == ms.labels
    assert ckpt.record.get("markerset") == "pig21"


def test_a_named_checkpoint_that_is_nowhere_is_one_clear_error(tmp_path):
    yaml_text = LAB19.read_text().replace("name: lab19", "name: lab19\ncheckpoint: missing.pt")
    path = tmp_path / "lab.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ConfigError, match="missing.pt"):
        markerset_checkpoint(load_markerset(path))
