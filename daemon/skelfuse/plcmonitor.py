"""``skelfuse plc-monitor PORT``: the PLC's side of the telegram, in Python.

Reads the port, checks every telegram as a PLC must (``docs/plc-telegram.md``), prints
one line per telegram and counts every kind of fault. A missing or unplugged port is
retried with back-off and logged once per change. Exit codes: 0 after ``--count``
telegrams without faults, 1 when faults were seen, 3 when the watchdog expired, 2 on
bad arguments.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

import serial

from skelfuse.outputs.telegram import PERSONS_UNKNOWN, Telegram, TelegramChecker
from skelfuse.safety.states import SafetyState, StatusBit

EXIT_FAULTS, EXIT_WATCHDOG = 1, 3


def describe(t: Telegram) -> str:
    """One human line for a telegram."""
    bits = ",".join(b.name.lower() for b in StatusBit if b in t.status and b.name) or "-"
    zones = "".join("CWSU"[t.zone(i)] for i in range(8))
    age = "none" if t.data_age_ms == 0xFFFF else f"{t.data_age_ms} ms"
    people = ""
    if t.version >= 2:
        people = "  people " + ("?" if t.persons == PERSONS_UNKNOWN else str(t.persons))
    return (
        f"seq {t.sequence:5d}  {SafetyState(t.state).name:7s}  age {age:>7s}  status {bits}  "
        f"zones {zones}  cameras {t.cameras_ok}/{t.cameras_configured}{people}  "
        f"digest {t.config_digest:04x}"
    )


def monitor(
    port: str,
    baudrate: int,
    connection_id: int | None,
    watchdog_ms: int | None,
    max_age_ms: int,
    count: int | None,
    out: TextIO = sys.stdout,
    err: TextIO = sys.stderr,
    zone_set: int | None = None,
    config_digest: int | None = None,
) -> int:
    """Run until ``count`` good telegrams (None: forever) or the watchdog expires.

    ``zone_set`` and ``config_digest``: what the receiver expects (a telegram of another
    zone set or config is a fault of that name, as it must be for a PLC)."""
    checker = TelegramChecker(
        connection_id,
        max_age_ms,
        watchdog_ms or 150,
        zone_set=zone_set,
        config_digest=config_digest,
    )
    started = time.monotonic()
    backoff, state = 0.25, ""
    link: serial.SerialBase | None = None
    printed = 0
    try:
        while count is None or printed < count:
            now = time.monotonic()
            if watchdog_ms is not None:
                last = checker.last_good_at if checker.last_good_at is not None else started
                if (now - last) * 1000.0 > watchdog_ms:
                    err.write(
                        f"plc-monitor: watchdog expired: no good telegram for {watchdog_ms} ms\n"
                    )
                    return EXIT_WATCHDOG
            if link is None:
                try:
                    link = serial.serial_for_url(port, baudrate=baudrate, timeout=0.02)
                    backoff = 0.25
                    if state != "open":
                        err.write(f"plc-monitor: {port}: open\n")
                        state = "open"
                except (serial.SerialException, OSError, ValueError) as e:
                    msg = f"retrying ({e})"
                    if state != msg:
                        err.write(f"plc-monitor: {port}: {msg}\n")
                        state = msg
                    time.sleep(backoff)
                    backoff = min(2 * backoff, 5.0)
                    continue
            try:
                data = link.read(256)
            except (serial.SerialException, OSError) as e:
                err.write(f"plc-monitor: {port}: lost ({e})\n")
                link.close()
                link, state = None, "lost"
                continue
            for t in checker.feed(data, time.monotonic()):
                out.write(describe(t) + "\n")
                printed += 1
                if count is not None and printed >= count:
                    break
            out.flush()
    finally:
        if link is not None:
            link.close()
        faults = ", ".join(f"{k} {v}" for k, v in sorted(checker.faults.items())) or "none"
        err.write(f"plc-monitor: {checker.good} good telegrams; faults: {faults}\n")
    return EXIT_FAULTS if sum(checker.faults.values()) else 0
