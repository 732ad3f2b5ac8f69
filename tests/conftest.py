"""Shared fixtures. Real recordings live in ../shared/data/c3d and are never copied here."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_C3D = ROOT.parent / "shared" / "data" / "c3d"
TEST_DATA = ROOT / "tests" / "data"


def shared_c3d_path(name: str) -> Path:
    """Path of a real recording in ../shared/data/c3d, or skip the test saying why."""
    path = SHARED_C3D / name
    if not path.exists():
        pytest.skip(f"real recording {name} not available: ../shared/data/c3d is absent")
    return path


@pytest.fixture
def shared_c3d():
    return shared_c3d_path
