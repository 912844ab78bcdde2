"""Shared fixtures: paths, the shared data folder (skipped cleanly where absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

os.environ.setdefault("DEPTHAI_TELEMETRY", "0")
os.environ.setdefault("ORT_DISABLE_TELEMETRY", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def mocap_dir() -> Path:
    d = SHARED_DATA / "mocap" / "cmu"
    if not d.is_dir():
        pytest.skip(f"real motion capture not present at {d}")
    return d
