"""``[zenoh] config`` used as written, never combined with skelfuse's own ``[zenoh]`` keys,
and ``--zenoh-config FILE`` replacing the cell's ``[zenoh]`` for one process (a tool's own
identity). Real Zenoh sessions on loopback, the daemon as a real process."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from daemon_process import CONFIG, Daemon, zenoh_peer

from skelfuse.bench.latency import free_port
from skelfuse.config import load_config, with_zenoh_file
from skelfuse.errors import ConfigError
from skelfuse.wire import session_config


def _json5(
    path: Path, listen: int | None = None, connect: int | None = None, mode: str = "peer"
) -> Path:
    body = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if listen is not None:
        body["listen"] = {"endpoints": [f"tcp/127.0.0.1:{listen}"]}
    if connect is not None:
        body["connect"] = {"endpoints": [f"tcp/127.0.0.1:{connect}"]}
    path.write_text("// a Zenoh config, as an integrator writes it\n" + json.dumps(body))
    return path


def test_the_json5_file_is_used_as_written_and_cannot_be_combined(tmp_path: Path):
    port = free_port()
    _json5(tmp_path / "z.json5", listen=port)
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + "\n[zenoh]\nconfig = 'z.json5'\n")
    conf = session_config(load_config(cfg).zenoh)
    assert json.loads(conf.get_json("listen/endpoints")) == [f"tcp/127.0.0.1:{port}"]
    assert json.loads(conf.get_json("mode")) == "peer"
    # skelfuse's own keys beside the file: refused, naming both
    cfg.write_text(
        CONFIG.read_text() + "\n[zenoh]\nconfig = 'z.json5'\nlisten = ['tcp/127.0.0.1:1']\n"
    )
    with pytest.raises(ConfigError) as e:
        load_config(cfg)
    assert "zenoh.config: expected no zenoh.listen beside it" in str(e.value)
    # a file Zenoh does not accept is a config error, not a session retried forever
    (tmp_path / "bad.json5").write_text('{"mode": "peer", "no_such_key": 1}')
    cfg.write_text(CONFIG.read_text() + "\n[zenoh]\nconfig = 'bad.json5'\n")
    with pytest.raises(ConfigError) as e:
        load_config(cfg)
    assert "a Zenoh JSON5 file Zenoh accepts" in str(e.value)
    with pytest.raises(ConfigError):
        with_zenoh_file(load_config(CONFIG), tmp_path / "missing.json5")


def test_zenoh_config_option_gives_the_daemon_and_watch_their_own_session(tmp_path: Path):
    port = free_port()
    mine = _json5(tmp_path / "fusion.json5", listen=port)
    viewer = _json5(tmp_path / "viewer.json5", connect=port)
    cfg = tmp_path / "cell.toml"  # its own [zenoh] listens elsewhere: replaced
    cfg.write_text(CONFIG.read_text() + f"\n[zenoh]\nlisten = ['tcp/127.0.0.1:{free_port()}']\n")
    d = Daemon(tmp_path, "--zenoh-config", str(mine), config=cfg)
    try:
        d.pump(3.0)
        peer = zenoh_peer(port)
        sub = peer.declare_subscriber("skelfuse/sim/status", zenoh.handlers.FifoChannel(10))
        deadline = time.monotonic() + 4.0
        got = None
        while time.monotonic() < deadline and got is None:
            got = sub.try_recv()
            d.pump(0.1)
        peer.close()
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "skelfuse",
                "watch",
                "--config",
                str(cfg),
                "--zenoh-config",
                str(viewer),
                "--seconds",
                "2.5",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        while proc.poll() is None:
            d.pump(0.05)
        out, err = proc.communicate(timeout=30)
        w = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    finally:
        code, _ = d.stop()
    assert code == 0
    assert got is not None, "the daemon's status on the port of its --zenoh-config file"
    assert json.loads(got.payload.to_string())["zenoh"] == "open"
    assert w.returncode == 0, w.stderr
    assert "skelfuse/sim/camera/left/observation" in w.stdout  # through its own session
