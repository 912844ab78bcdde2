"""`skelfuse fuse` with zones: every line carries the zones object, and a gap in the data
gets heartbeat lines every 50 ms that turn UNKNOWN once the cameras are stale."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
from daemon_process import CONFIG, ROOT

ZONES = """
[[zones]]
name = "table"
set = "run"
level = "protective"
shape = "box"
min = [-2.0, 0.3, 0.0]
max = [2.0, 2.0, 2.2]

[[zones]]
name = "far"
set = "run"
level = "warning"
shape = "prism"
polygon = [[0.0, -5.0], [1.0, -5.0], [1.0, -4.0]]
z_min = 0.0
z_max = 2.0
"""


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skelfuse", *args], capture_output=True, text=True, timeout=300
    )


def test_offline_zones_and_heartbeats_over_a_gap(tmp_path: Path):
    obs = tmp_path / "obs.jsonl"
    assert _run("sim", "--task", "dynamic", "--out", str(obs)).returncode == 0
    lines = obs.read_text().splitlines()
    t = [json.loads(x)["t"] for x in lines]
    t0 = t[len(t) // 2]
    gapped = [x for x, ti in zip(lines, t, strict=True) if not t0 <= ti < t0 + 0.6]
    obs.write_text("\n".join(gapped) + "\n")
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + ZONES)
    out = tmp_path / "fused.jsonl"
    r = _run("fuse", "--config", str(cfg), "--in", str(obs), "--out", str(out))
    assert r.returncode == 0, r.stderr
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    schema = json.loads((ROOT / "docs" / "schemas" / "zones.json").read_text())
    for row in rows:
        jsonschema.validate(row["zones"], schema)
    assert [r["zones"]["seq"] for r in rows] == list(range(len(rows)))
    fused = [r for r in rows if not r.get("heartbeat")]
    assert len(fused) == len(gapped)  # one line per observation, plus heartbeats
    assert any(r["zones"]["state"] == "stop" for r in fused)  # the person is at the table
    beats = [r for r in rows if r.get("heartbeat")]
    assert len(beats) >= 10  # about 0.6 s / 50 ms
    times = [r["t"] for r in rows]
    assert max(b - a for a, b in itertools.pairwise(times)) <= 0.05 + 1e-6
    late = [b for b in beats if b["t"] > t0 + 0.2]  # cameras stale (100 ms) by then
    assert late
    assert all(b["zones"]["state"] == "unknown" for b in late)
    assert all(z["state"] == "unknown" for b in late for z in b["zones"]["zones"])
