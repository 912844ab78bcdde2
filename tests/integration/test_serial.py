"""The telegram over real pseudo-terminals: SerialLink writing, pyserial and plc-monitor reading."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import serial

from skelfuse.outputs.serial_link import PTY, SerialLink, line_time_s
from skelfuse.outputs.telegram import Telegram, TelegramChecker
from skelfuse.safety.states import SafetyState, StatusBit


def telegram(mark: int, state: SafetyState = SafetyState.CLEAR) -> Telegram:
    """A telegram told apart by its timestamp (the link stamps the sequence)."""
    return Telegram(7, 0, mark, 30, state, StatusBit.CALIBRATED, 0xFFFF)


def read_for(path: str, seconds: float, checker: TelegramChecker) -> list[Telegram]:
    got: list[Telegram] = []
    with serial.Serial(path, timeout=0.05) as port:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = port.read(512)
            except serial.SerialException:
                break  # the writer closed the pty
            got += checker.feed(data, time.monotonic())
    return got


def wait_for(predicate, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def test_a_reader_on_the_pty_decodes_every_telegram_in_order():
    link = SerialLink(PTY, 115200, first_sequence=65530, stall_s=3600.0)
    assert link.reader_path
    assert link.reader_path.startswith("/dev/pts/")
    link.start()
    checker = TelegramChecker(connection_id=7)
    stop = threading.Event()

    def send() -> None:
        seq = 65530  # crosses the wrap to 0
        while not stop.is_set():
            link.offer(telegram(seq))
            seq += 1
            time.sleep(0.01)

    sender = threading.Thread(target=send)
    reader_started = threading.Event()
    result: list[Telegram] = []

    def read() -> None:
        reader_started.set()
        result.extend(read_for(link.reader_path or "", 0.8, checker))

    reader = threading.Thread(target=read)
    reader.start()
    reader_started.wait()
    time.sleep(0.1)
    sender.start()
    reader.join()
    stop.set()
    sender.join()
    link.stop(last=telegram(0, SafetyState.UNKNOWN))
    assert len(result) > 30
    assert sum(checker.faults.values()) == 0, checker.faults
    seqs = [t.sequence for t in result]
    assert 65535 in seqs
    assert 0 in seqs


def test_never_queued_the_newest_replaces_the_waiting_one():
    link = SerialLink(PTY, 9600, stall_s=3600.0)  # 32 bytes take 33 ms; no stall telegrams
    link.start()
    checker = TelegramChecker()
    received: list[Telegram] = []
    t = threading.Thread(
        target=lambda: received.extend(read_for(link.reader_path or "", 1.0, checker))
    )
    t.start()
    time.sleep(0.1)
    start = time.monotonic()
    for seq in range(200):
        link.offer(telegram(seq))
        time.sleep(0.001)
    elapsed = time.monotonic() - start
    t.join()
    link.stop()
    assert link.replaced > 100
    # what arrived decoded, its sequence advancing by one although most were replaced
    assert sum(checker.faults.values()) == 0, checker.faults
    assert 2 <= len(received) <= elapsed / line_time_s(32, 9600) + 3
    assert received[-1].timestamp_ms == 199  # the newest made it, not a backlog
    assert line_time_s(32, 115200) == 32 * 10 / 115200


def test_sigterm_style_stop_sends_unknown_last():
    link = SerialLink(PTY, 115200, stall_s=3600.0)
    link.start()
    checker = TelegramChecker()
    got: list[Telegram] = []
    t = threading.Thread(target=lambda: got.extend(read_for(link.reader_path or "", 0.5, checker)))
    t.start()
    time.sleep(0.1)
    link.offer(telegram(1))
    time.sleep(0.05)
    link.stop(last=telegram(2, SafetyState.UNKNOWN))
    t.join()
    assert [x.state for x in got][-1] is SafetyState.UNKNOWN


def make_pty_at(link_path: Path) -> int:
    master, slave = os.openpty()
    tty.setraw(slave)
    if link_path.is_symlink():
        link_path.unlink()
    link_path.symlink_to(os.ttyname(slave))
    os.close(slave)
    return master


def test_an_unplugged_port_is_retried_and_reopened(tmp_path: Path):
    dev = tmp_path / "ttyPLC"
    master = make_pty_at(dev)
    link = SerialLink(str(dev), 115200, retry_initial_s=0.05, retry_max_s=0.1, stall_s=3600.0)
    link.start()
    link.offer(telegram(1))
    assert wait_for(lambda: link.state == "open")
    os.set_blocking(master, False)
    assert wait_for(lambda: _read(master) != b"")
    os.close(master)  # unplug: the device goes away
    dev.unlink()
    for seq in range(2, 30):  # the caller never blocks while the port is gone
        t0 = time.monotonic()
        link.offer(telegram(seq))
        assert time.monotonic() - t0 < 0.01
        time.sleep(0.01)
    assert wait_for(lambda: link.state.startswith("retrying"))
    master = make_pty_at(dev)  # plugged back in
    os.set_blocking(master, False)
    link.offer(telegram(31))
    assert wait_for(lambda: link.state == "open")
    checker = TelegramChecker()
    end = time.monotonic() + 2.0
    got: list[Telegram] = []
    while not got and time.monotonic() < end:
        link.offer(telegram(32))
        got = checker.feed(_read(master), time.monotonic())
        time.sleep(0.02)
    link.stop()
    os.close(master)
    assert got, "no telegram after the port came back"


def _read(fd: int) -> bytes:
    try:
        return os.read(fd, 4096)
    except (BlockingIOError, OSError):
        return b""


def plc_monitor(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skelfuse", "plc-monitor", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_plc_monitor_prints_telegrams_checks_set_and_digest_and_its_watchdog_expires():
    link = SerialLink(PTY, 115200, stall_s=3600.0)  # a dead sender: no stall telegrams
    link.start()
    stop = threading.Event()

    def send() -> None:
        seq = 0
        while not stop.is_set():
            link.offer(telegram(seq))
            seq += 1
            time.sleep(0.02)

    sender = threading.Thread(target=send)
    sender.start()
    try:
        r = plc_monitor(link.reader_path or "", "--count", "10", "--connection-id", "7")
        wrong = plc_monitor(
            link.reader_path or "",
            "--count",
            "3",
            "--zone-set",
            "2",
            "--config-digest",
            "0xbeef",
            "--watchdog-ms",
            "1500",
        )
    finally:
        stop.set()
        sender.join()
    assert wrong.returncode in (1, 3), wrong.stderr  # none good: faults, then the watchdog
    assert "zone_set" in wrong.stderr
    assert "config_digest" in wrong.stderr
    assert r.returncode in (0, 1), r.stderr  # 1 only if it opened mid-telegram (garbage)
    lines = [x for x in r.stdout.splitlines() if x.startswith("seq")]
    assert len(lines) == 10
    assert "CLEAR" in lines[0]
    assert "calibrated" in lines[0]
    assert "10 good telegrams" in r.stderr
    r = plc_monitor(link.reader_path or "", "--watchdog-ms", "300")  # nothing is sent now
    link.stop()
    assert r.returncode == 3
    assert "watchdog expired" in r.stderr


def test_plc_monitor_counts_what_it_shows_and_says_what_one_read_held_beyond_count():
    import io

    from skelfuse.plcmonitor import monitor

    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()

    def send() -> None:
        # Three telegrams in one write every 100 ms: a 20 ms read holds all three.
        seq = 0
        while not stop.is_set():
            batch = [
                Telegram(7, s, s, 30, SafetyState.CLEAR, StatusBit.CALIBRATED, 0xFFFF).pack()
                for s in range(seq, seq + 3)
            ]
            os.write(master, b"".join(batch))
            seq += 3
            time.sleep(0.1)

    sender = threading.Thread(target=send)
    sender.start()
    out, err = io.StringIO(), io.StringIO()
    try:
        rc = monitor(os.ttyname(slave), 115200, 7, 5000, 200, 2, out, err)
    finally:
        stop.set()
        sender.join()
        os.close(master)
        os.close(slave)
    assert rc == 0, err.getvalue()
    assert len([x for x in out.getvalue().splitlines() if x.startswith("seq")]) == 2
    assert "2 good telegrams (1 more checked in the last read, not shown)" in err.getvalue()


def test_plc_monitor_retries_a_missing_port(tmp_path: Path):
    r = plc_monitor(str(tmp_path / "nope"), "--watchdog-ms", "700")
    assert r.returncode == 3
    assert r.stderr.count("retrying") == 1  # logged once per change, not once per try
