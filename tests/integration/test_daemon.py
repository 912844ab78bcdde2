"""The daemon as a real process on the sim source: telegrams on a real pty, a real
NOTIFY_SOCKET listener, SIGTERM, a recording that `skelfuse fuse` accepts, fault drills."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from skelfuse.outputs.telegram import SafetyState, StatusBit, Telegram, TelegramChecker

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "skelfuse.toml"


class Daemon:
    def __init__(self, tmp: Path, *args: str) -> None:
        self.notify_path = tmp / "notify.sock"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.notify_path))
        self.sock.settimeout(0.05)
        env = dict(os.environ, NOTIFY_SOCKET=str(self.notify_path), WATCHDOG_USEC="400000")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "skelfuse", "run", "--config", str(CONFIG), *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline()
        assert first.startswith("telegram on pseudo-terminal: "), first
        self.pty = first.split(": ", 1)[1].strip()
        self.port = serial.Serial(self.pty, timeout=0.02)
        self.checker = TelegramChecker(connection_id=1, max_data_age_ms=1000)
        self.telegrams: list[Telegram] = []
        self.messages: list[str] = []

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.port.read(1024)
            except serial.SerialException:
                data = b""
            self.telegrams += self.checker.feed(data, time.monotonic())
            try:
                while True:
                    self.messages.append(self.sock.recv(4096).decode())
            except (TimeoutError, BlockingIOError):
                pass

    def stop(self) -> tuple[int, float]:
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        while self.proc.poll() is None and time.monotonic() - t0 < 5.0:
            self.pump(0.05)
        self.pump(0.1)
        out, err = self.proc.communicate(timeout=5)
        self.stdout, self.stderr = out, err
        code = self.proc.returncode
        self.port.close()
        self.sock.close()
        return code, time.monotonic() - t0


def test_daemon_sends_checked_telegrams_and_talks_to_systemd(tmp_path: Path):
    record = tmp_path / "rec.jsonl"
    d = Daemon(tmp_path, "--record", str(record))
    d.pump(7.0)
    code, took = d.stop()
    assert code == 0
    assert took < 2.5  # a clean exit within about 2 s of SIGTERM
    # telegrams with a good CRC and a sequence that advances by one
    assert len(d.telegrams) > 60
    assert set(d.checker.faults) <= {"garbage"}, d.checker.faults
    assert d.telegrams[0].state is SafetyState.UNKNOWN  # start-up: it cannot vouch yet
    assert StatusBit.FAIL_SAFE in d.telegrams[0].status
    assert any(t.state is SafetyState.CLEAR for t in d.telegrams)  # no zones: CLEAR when valid
    assert d.telegrams[-1].state is SafetyState.UNKNOWN  # the last word on SIGTERM
    assert d.telegrams[-1].cameras_configured == 2
    joined = "\n".join(d.messages)
    assert "READY=1" in joined
    assert sum(m == "WATCHDOG=1" for m in d.messages) >= 10
    assert "STATUS=" in joined
    assert d.messages[-1] == "STOPPING=1" or "STOPPING=1" in joined
    # the recording is a valid observation file that skelfuse fuse replays
    lines = record.read_text().splitlines()
    assert len(lines) > 200
    out = tmp_path / "fused.jsonl"
    cmd = ["fuse", "--config", str(CONFIG), "--in", str(record), "--out", str(out)]
    r = subprocess.run([sys.executable, "-m", "skelfuse", *cmd], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    fused = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(fused) == len(lines)
    assert any(f["valid"] for f in fused)


def test_a_stalled_camera_degrades_and_all_stalled_is_unknown(tmp_path: Path):
    d = Daemon(tmp_path, "--sim-stall", "right:4", "--sim-stall", "left:6")
    d.pump(5.5)
    degraded = [t for t in d.telegrams if StatusBit.DEGRADED in t.status and t.cameras_ok == 1]
    assert degraded, "one stalled camera of two must set the degraded bit"
    d.pump(2.0)
    code, _ = d.stop()
    assert code == 0
    late = d.telegrams[-10:-1]
    assert late
    for t in late:
        assert t.state is SafetyState.UNKNOWN
        assert StatusBit.FAIL_SAFE in t.status
        assert t.cameras_ok == 0
        assert t.data_age_ms == 0xFFFF


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[serial]\nbaudrate = 12\n", "serial.baudrate: expected an integer baud rate"),
        ("[serial]\nconnection_id = 70000\n", "serial.connection_id: expected an integer 0..65535"),
        ("[serial]\nprot = 'pty'\n", "serial.prot: unknown key (did you mean 'port'?)"),
        ("[daemon]\nheartbeat_ms = 0\n", "daemon.heartbeat_ms: expected an integer 5..1000"),
    ],
)
def test_run_with_a_bad_config_exits_2(tmp_path: Path, text: str, message: str):
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + "\n" + text)
    r = subprocess.run([sys.executable, "-m", "skelfuse", "run", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2
    assert message in r.stderr
