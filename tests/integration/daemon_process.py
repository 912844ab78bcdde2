"""The daemon as a real process for end-to-end tests: its pty, its NOTIFY_SOCKET, SIGTERM."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import jsonschema
import serial
import zenoh

from skelfuse.outputs.telegram import Telegram, TelegramChecker

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "skelfuse.toml"

MAX_GAP_MS = 600
"""The longest the line may go quiet: the serial thread's own stall bound (``stall_s``,
500 ms, after which it sends UNKNOWN itself every 50 ms) plus a period and some
scheduling. On a slower 2-core machine the loop's start-up (every telegram UNKNOWN) and a
storm of reloads stalled it 272-432 ms (session 12), the soak's in-process reloads 358 ms
in CI (the new source's first render contending for the GIL); 250 ms held on a faster one."""


def validate_all(messages: Iterable[Any], schema: dict[str, Any]) -> None:
    """Every message against one JSON schema, the validator built once
    (``jsonschema.validate`` checks the schema and builds one at each call: 10 ms a
    message, 25 s of one test's 2,400 lines)."""
    validator = jsonschema.validators.validator_for(schema)
    validator.check_schema(schema)
    check = validator(schema)
    for m in messages:
        check.validate(m)


def processes_matching(pattern: str) -> list[int]:
    """The pids whose command line matches the regular expression ``pattern`` (``pgrep
    -f``, read from /proc: procps is not on every Debian)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if re.search(pattern, cmdline):
            found.append(int(entry.name))
    return found


def one_person_config() -> str:
    """The built-in cell's config with the worker alone (``[sim] people`` left out): for
    tests of timing that a passer-by's views would blur."""
    lines = CONFIG.read_text().splitlines(keepends=True)
    return "".join(x for x in lines if not x.startswith("people ="))


def zenoh_peer(port: int, listen: bool = False) -> zenoh.Session:
    """A real Zenoh peer on loopback that connects to ``port`` (``listen``: listens on it),
    no scouting."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    side = "listen" if listen else "connect"
    conf.insert_json5(f"{side}/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(conf)


def camera_node(config: Path, *args: str) -> subprocess.Popen[str]:
    """``skelfuse camera-node --config CONFIG [ARGS]`` as a child process (stderr kept)."""
    return subprocess.Popen(
        [sys.executable, "-m", "skelfuse", "camera-node", "--config", str(config), *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


class Daemon:
    """``skelfuse run`` as a child process, read through a real pty and a real notify socket."""

    def __init__(
        self,
        tmp: Path,
        *args: str,
        config: Path = CONFIG,
        env: dict[str, str] | None = None,
        stderr_path: Path | None = None,
        read_pty: bool = True,
    ) -> None:
        """``read_pty=False``: the telegram's pty is left to another reader (``self.pty``)."""
        self.notify_path = tmp / "notify.sock"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.notify_path))
        self.sock.settimeout(0.05)
        env = dict(
            os.environ if env is None else env,
            NOTIFY_SOCKET=str(self.notify_path),
            WATCHDOG_USEC="400000",
        )
        self._err_file = stderr_path.open("a") if stderr_path is not None else None
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "skelfuse", "run", "--config", str(config), *args],
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            stderr=subprocess.PIPE if self._err_file is None else self._err_file,
        )
        self.stderr_path = stderr_path
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline()
        assert first.startswith("telegram on pseudo-terminal: "), first
        self.pty = first.split(": ", 1)[1].strip()
        self.port = serial.Serial(self.pty, timeout=0.02) if read_pty else None
        self.checker = TelegramChecker(connection_id=1, max_data_age_ms=1000)
        self.telegrams: list[Telegram] = []
        self.messages: list[str] = []

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.port.read(1024) if self.port is not None else b""
            except serial.SerialException:
                data = b""
            if self.port is None:
                time.sleep(0.02)
            self.telegrams += self.checker.feed(data, time.monotonic())
            try:
                while True:
                    self.messages.append(self.sock.recv(4096).decode())
            except (TimeoutError, BlockingIOError):
                pass

    def pump_until(self, done: Callable[[], bool], timeout: float = 30.0) -> bool:
        """Pump until ``done()`` holds (a state, not a wall-clock guess); False on timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.1)
            if done():
                return True
        return False

    def stop(self) -> tuple[int, float]:
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        while self.proc.poll() is None and time.monotonic() - t0 < 5.0:
            self.pump(0.05)
        self.pump(0.1)
        deaf = False
        try:
            out, err = self.proc.communicate(timeout=5)
        except subprocess.TimeoutExpired:  # deaf to SIGTERM: killed, so no later test inherits it
            self.proc.kill()
            out, err = self.proc.communicate(timeout=5)
            deaf = True
        if self.stderr_path is not None and self._err_file is not None:
            self._err_file.close()
            err = self.stderr_path.read_text()
        self.stdout, self.stderr = out, err
        code = self.proc.returncode
        if self.port is not None:
            self.port.close()
        self.sock.close()
        if deaf:
            raise AssertionError(
                f"the daemon did not end on SIGTERM within 10 s; its stderr ends: {err[-2000:]}"
            )
        return code, time.monotonic() - t0
