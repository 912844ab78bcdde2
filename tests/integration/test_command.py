"""Signed commands end to end: ``skelfuse command`` against the daemon as a real process,
the status's ``last_command``, replays and plain names refused, a readable secret refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import zenoh
from daemon_process import CONFIG, Daemon, zenoh_peer
from test_daemon_ops import ZONES

from skelfuse.bench.latency import free_port
from skelfuse.safety.commands import signed_command

SECRET = "0123456789abcdef0123456789abcdef"


def _cell(tmp_path: Path, port: int) -> Path:
    key = tmp_path / "command.key"
    key.write_text(SECRET + "\n")
    os.chmod(key, 0o600)
    zones = ZONES.replace('reset_secret_file = "reset.key"', 'command_secret_file = "command.key"')
    zones = zones.replace("restart_interlock = true", "")
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + zones + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    return cfg


def _command(cfg: Path, *args: str, d: Daemon | None = None) -> subprocess.CompletedProcess[str]:
    """``skelfuse command``; with ``d``, its pty and notify socket are read meanwhile (a
    notify socket nobody reads would block the daemon's sd_notify)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "skelfuse", "command", *args, "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    while d is not None and proc.poll() is None:
        d.pump(0.05)
    out, err = proc.communicate(timeout=30)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_the_operator_tool_switches_and_learns_why_a_command_is_refused(tmp_path: Path):
    port = free_port()
    cfg = _cell(tmp_path, port)
    d = Daemon(tmp_path, config=cfg)
    session = zenoh_peer(port)
    sub = session.declare_subscriber("skelfuse/sim/status", zenoh.handlers.FifoChannel(1000))
    try:
        d.pump(3.0)
        ok = _command(cfg, "zone-set", "idle", d=d)
        unknown = _command(cfg, "zone-set", "nope", d=d)
        reset = _command(cfg, "reset", "far", d=d)  # neither latched nor lost: refused
        d.pump(0.5)
        replay = json.dumps(signed_command(SECRET.encode(), "zone-set", "sim", "run", time.time()))
        session.put("skelfuse/sim/zone-set", replay)
        d.pump(0.5)
        session.put("skelfuse/sim/zone-set", replay)  # the same again: a replay
        d.pump(0.5)
        session.put("skelfuse/sim/zone-set", "idle")  # a plain name: unsigned
        d.pump(1.5)
        last = []
        while (s := sub.try_recv()) is not None:
            last.append(json.loads(s.payload.to_string())["last_command"])
    finally:
        code, _ = d.stop()
        session.close()
    assert code == 0
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "zone-set idle: taken" in ok.stdout
    assert unknown.returncode == 1
    assert "refused (unknown-set)" in unknown.stdout
    assert reset.returncode == 1
    assert "refused (not-held)" in reset.stdout
    assert "switch to 'run': replay: this command was used before" in d.stderr
    assert "switch to 'idle': unsigned: a plain name" in d.stderr
    reasons = [c["reason"] for c in last if c is not None]
    assert reasons[-1] == "unsigned"  # the status says the latest outcome
    assert any(t.zone_set == 1 for t in d.telegrams)  # the tool's switch took effect
    assert d.telegrams[-2].zone_set == 0  # the signed switch back to run, before the replay


def test_no_daemon_is_exit_3_and_a_readable_secret_is_refused_at_start(tmp_path: Path):
    port = free_port()
    cfg = _cell(tmp_path, port)
    r = _command(cfg, "zone-set", "idle")
    assert r.returncode == 3
    assert "no answer" in r.stdout
    os.chmod(tmp_path / "command.key", 0o644)
    run = subprocess.run(
        [sys.executable, "-m", "skelfuse", "run", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert run.returncode == 2
    assert "readable by others (mode 0644)" in run.stderr
