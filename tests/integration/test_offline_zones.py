"""`skelfuse fuse` with zones: every line carries the zones object, and a gap in the data
gets heartbeat lines every 50 ms that turn UNKNOWN once the cameras are stale; with
``--mcap`` the same run writes the view's channels, one scene per line, on capture time,
and a run that fails leaves no MCAP behind."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from daemon_process import CONFIG, ROOT, validate_all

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


def test_offline_zones_and_heartbeats_over_a_gap(tmp_path: Path, mocap_dir: Path):
    obs = tmp_path / "obs.jsonl"
    clip = str(mocap_dir / "131_02.bvh")  # a real motion of 10 s at the table
    assert _run("sim", "--task", clip, "--out", str(obs)).returncode == 0
    lines = obs.read_text().splitlines()
    t = [json.loads(x)["t"] for x in lines]
    t0 = t[len(t) // 2]
    gapped = [x for x, ti in zip(lines, t, strict=True) if not t0 <= ti < t0 + 0.6]
    obs.write_text("\n".join(gapped) + "\n")
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + ZONES)
    out = tmp_path / "fused.jsonl"
    mcap = tmp_path / "fused.mcap"
    r = _run("fuse", "--config", str(cfg), "--in", str(obs), "--out", str(out), "--mcap", str(mcap))
    assert r.returncode == 0, r.stderr
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    schema = json.loads((ROOT / "docs" / "schemas" / "zones.json").read_text())
    validate_all((row["zones"] for row in rows), schema)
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
    _check_mcap(mcap, rows)
    # the docs' picture tool draws a moment of it; a file that is not an MCAP is named
    png = tmp_path / "view.png"
    tool = [sys.executable, str(ROOT / "tools" / "render_mcap.py")]
    r = subprocess.run([*tool, str(mcap), str(png)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "person/0" in r.stdout
    assert "table stop" in r.stdout  # the default moment: the first with a zone at STOP
    r = subprocess.run([*tool, str(obs), str(png)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert str(obs) in r.stderr


def _check_mcap(path: Path, rows: list[dict[str, Any]]) -> None:
    """The MCAP of that run: the view's channels, one scene per fused line (heartbeats
    included) stamped with the line's t, log times the running maximum of t, each
    camera's raw joints, and the zones message of each line as it was written."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic for c in summary.channels.values()}
        messages = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
    assert topics == {
        "/skelfuse/scene",
        "/tf",
        "/skelfuse/cameras/left",
        "/skelfuse/cameras/right",
        "/skelfuse/zones",
    }
    log_times = [t for _, t, _ in messages]
    assert log_times == sorted(log_times)
    scenes = [(t, d) for topic, t, d in messages if topic == "/skelfuse/scene"]
    assert len(scenes) == len(rows)
    running = 0
    for (log_time, data), row in zip(scenes, rows, strict=True):
        u = SceneUpdate()
        u.ParseFromString(data)
        stamp = u.entities[0].timestamp
        assert abs(stamp.seconds + stamp.nanos * 1e-9 - row["t"]) < 1e-6
        running = max(running, round(row["t"] * 1e9))
        assert abs(log_time - running) <= 1000  # the lines' t are rounded to 1 us
        zones = {e.id for e in u.entities if e.id.startswith("zone/")}
        assert zones == {"zone/table", "zone/far"}
        people = {e.id for e in u.entities if e.id.startswith("person/")}
        if not row.get("heartbeat"):  # a heartbeat line keeps the people drawn before it
            assert people == ({"person/0", "person/0/radius"} if row["valid"] else set())
    zones = [json.loads(d) for topic, _, d in messages if topic == "/skelfuse/zones"]
    assert zones == [r["zones"] for r in rows]
    cams = sum(1 for topic, _, _ in messages if topic.startswith("/skelfuse/cameras/"))
    assert cams == sum(1 for r in rows if not r.get("heartbeat"))


def test_a_failed_fuse_leaves_no_mcap_behind(tmp_path: Path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + ZONES)
    obs = tmp_path / "obs.jsonl"
    good = '{"t": 1.0, "camera": "left", "joints": {"pelvis": [0.0, 0.0, 2.0]}}'
    obs.write_text(good + "\n" + '{"t": 1.1, "camera": "left", "joints": {"pelvis": [0, 0]}}\n')
    mcap, out = tmp_path / "x.mcap", tmp_path / "x.jsonl"
    r = _run("fuse", "--config", str(cfg), "--in", str(obs), "--out", str(out), "--mcap", str(mcap))
    assert r.returncode == 2
    assert f"{obs}:2" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.toml", "obs.jsonl"]
