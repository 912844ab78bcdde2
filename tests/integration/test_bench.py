"""Benchmarks end to end in their quick form: tables, JSON and the PNG plot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def bench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "skelfuse", "bench", *args],
                          capture_output=True, text=True, timeout=600)  # fmt: skip


def test_accuracy_quick_writes_tables_json_and_plot(tmp_path: Path):
    r = bench("accuracy", "--quick", "--no-mocap", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "[accuracy] 2/2" in r.stderr  # progress
    assert "static: wrist error" in r.stdout
    assert "dynamic: wrist error" in r.stdout
    data = json.loads((tmp_path / "accuracy.json").read_text())
    row = data["summary"]["dynamic"]["mediapipe_2d"]
    assert row["improved"]["n"] > 100
    assert row["improved"]["fused"][0] < row["improved"]["mean_baseline"][0]
    png = (tmp_path / "accuracy.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(png) > 10_000


def test_speed_quick_writes_json(tmp_path: Path):
    r = bench("speed", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "speed.json").read_text())
    assert data["push_2cam_paper"]["median_us"] > 0
    assert data["fuse_file_improved"]["frames_per_s_median"] > 100


def test_latency_quick_writes_json(tmp_path: Path):
    r = bench("latency", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "latency.json").read_text())
    assert data["observations"] > 500
    assert data["arrival_to_telegram_write"]["n"] > 100
    assert data["arrival_to_zenoh_put"]["n"] == data["observations"]
    assert 0.0 < data["cpu_share_of_one_core"] < 2.0
    assert "line time of a telegram" in r.stdout
