"""Cameras on another box: a real `skelfuse camera-node` process publishes over Zenoh on
loopback, a real daemon process fuses them (source "zenoh"), measures the node's clock
offset, rejects bad messages, and goes UNKNOWN when the node goes away."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from daemon_process import CONFIG, Daemon, camera_node, zenoh_peer

from skelfuse.bench.latency import free_port
from skelfuse.safety.states import SafetyState, StatusBit


def test_fusion_from_a_camera_node_over_zenoh(tmp_path: Path):
    node_port, fusion_port = free_port(), free_port()
    base = CONFIG.read_text()
    node_cfg = tmp_path / "node.toml"
    node_cfg.write_text(
        base + f'\n[daemon]\nnode = "box1"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{node_port}"]\n'
    )
    fusion_cfg = tmp_path / "fusion.toml"
    fusion_cfg.write_text(
        base.replace('source = "sim"', 'source = "zenoh"')
        + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{fusion_port}"]\n'
        f'connect = ["tcp/127.0.0.1:{node_port}"]\n'
    )
    node = camera_node(node_cfg)
    statuses: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_status(sample: Any) -> None:
        with lock:
            statuses.append(json.loads(sample.payload.to_string()))

    d = Daemon(tmp_path, config=fusion_cfg)
    watcher = zenoh_peer(fusion_port)
    sub = watcher.declare_subscriber("skelfuse/sim/status", on_status)
    try:
        d.pump_until(lambda: any(t.state is SafetyState.CLEAR for t in d.telegrams))
        # a bad message from the network: rejected, counted and logged, never used
        watcher.put("skelfuse/sim/camera/left/observation", '{"t": "soon", "camera": "left"}')
        d.pump(2.0)
        assert any(t.state is SafetyState.CLEAR for t in d.telegrams), "fused remote cameras"
        clear_before = len(d.telegrams)
        node.terminate()
        _, node_err = node.communicate(timeout=10)
        d.pump(2.0)
    finally:
        code, _ = d.stop()
        sub.undeclare()
        watcher.close()
        if node.poll() is None:
            node.kill()
            node.communicate()
    assert code == 0
    assert node.returncode == 0, node_err
    with lock:
        final = [s for s in statuses if s.get("source", {}).get("zenoh")]
    assert final, "the status reports the zenoh source"
    zs = final[-1]["source"]["zenoh"]
    box = zs["nodes"]["box1"]
    assert box["cameras"] == ["left", "right"]
    assert abs(box["clock_offset_ms"]) < 50.0  # same machine: the same clock
    assert box["clock_ok"] is True
    assert zs["rejected"]["left"] >= 1
    assert "skelfuse/sim/camera/left/observation: message rejected" in d.stderr
    # the node gone: every camera stale, UNKNOWN with fail-safe
    after = d.telegrams[clear_before:]
    dark = [t for t in after if t.cameras_ok == 0]
    assert dark, "cameras go stale when the node stops"
    assert all(t.state is SafetyState.UNKNOWN and StatusBit.FAIL_SAFE in t.status for t in dark)
    assert "camera left: streaming -> stale" in d.stderr


def test_camera_node_refuses_zenoh_cameras(tmp_path: Path):
    cfg = tmp_path / "node.toml"
    cfg.write_text(CONFIG.read_text().replace('source = "sim"', 'source = "zenoh"'))
    r = subprocess.run(
        [sys.executable, "-m", "skelfuse", "camera-node", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "a camera node runs its own cameras" in r.stderr
