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
from collections.abc import Mapping
from typing import Any, TextIO

import serial

from skelfuse.outputs.telegram import PERSONS_UNKNOWN, Telegram, TelegramChecker
from skelfuse.safety.states import NO_VALUE_U16, SafetyState, StatusBit

EXIT_FAULTS, EXIT_WATCHDOG = 1, 3


ZONE_STATES = ("clear", "warn", "stop", "unknown")
"""A zone slot's 2 bits, as the zones message names them."""


def status_bits(t: Telegram) -> list[str]:
    """The names of the status bits set in a telegram (``person``, ``degraded``, ...)."""
    return [b.name.lower() for b in StatusBit if b in t.status and b.name]


def describe(t: Telegram) -> str:
    """One human line for a telegram."""
    bits = ",".join(status_bits(t)) or "-"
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


def telegram_to_dict(t: Telegram, faults: Mapping[str, int]) -> dict[str, Any]:
    """A checked telegram decoded for ``skelfuse view`` (``schemas/telegram.json``)."""
    return {
        "sequence": t.sequence,
        "version": t.version,
        "state": SafetyState(t.state).name.lower(),
        "status": status_bits(t),
        "zones": [ZONE_STATES[t.zone(i)] for i in range(8)],
        "data_age_ms": None if t.data_age_ms == NO_VALUE_U16 else t.data_age_ms,
        "min_separation_mm": None if t.min_separation_mm == NO_VALUE_U16 else t.min_separation_mm,
        "required_separation_mm": (
            None if t.required_separation_mm == NO_VALUE_U16 else t.required_separation_mm
        ),
        "cameras_ok": t.cameras_ok,
        "cameras_configured": t.cameras_configured,
        "zone_set": t.zone_set,
        "config_digest": f"{t.config_digest:04x}",
        "persons": None if t.version < 2 or t.persons == PERSONS_UNKNOWN else t.persons,
        "faults": dict(sorted(faults.items())),
    }


class SerialTelegrams:
    """A serial port read as a PLC reads it: opened (and reopened after it is lost, with
    back-off, each change of state written once to ``err``), its bytes fed to a
    :class:`TelegramChecker`."""

    def __init__(self, port: str, baudrate: int, checker: TelegramChecker, err: TextIO) -> None:
        self.port, self.baudrate, self.checker, self.err = port, baudrate, checker, err
        self.link: serial.SerialBase | None = None
        self._backoff, self._state = 0.25, ""

    def _note(self, state: str) -> None:
        if state != self._state:
            self.err.write(f"plc-monitor: {self.port}: {state}\n")
            self._state = state

    def poll(self) -> list[Telegram]:
        """The telegrams that passed the checks in the next read (at most 20 ms)."""
        if self.link is None:
            try:
                self.link = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0.02)
            except (serial.SerialException, OSError, ValueError) as e:
                self._note(f"retrying ({e})")
                time.sleep(self._backoff)
                self._backoff = min(2 * self._backoff, 5.0)
                return []
            self._backoff = 0.25
            self._note("open")
        try:
            data = self.link.read(256)
        except (serial.SerialException, OSError) as e:
            self._note(f"lost ({e})")
            self.close()
            return []
        return self.checker.feed(data, time.monotonic())

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None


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
    line = SerialTelegrams(port, baudrate, checker, err)
    printed = 0
    try:
        while count is None or printed < count:
            if watchdog_ms is not None:
                last = checker.last_good_at if checker.last_good_at is not None else started
                if (time.monotonic() - last) * 1000.0 > watchdog_ms:
                    err.write(
                        f"plc-monitor: watchdog expired: no good telegram for {watchdog_ms} ms\n"
                    )
                    return EXIT_WATCHDOG
            for t in line.poll():
                out.write(describe(t) + "\n")
                printed += 1
                if count is not None and printed >= count:
                    break
            out.flush()
    finally:
        line.close()
        faults = ", ".join(f"{k} {v}" for k, v in sorted(checker.faults.items())) or "none"
        # A read can hold more good telegrams than ``count`` still wanted: they were
        # checked (their faults count) but not shown, and the summary says so.
        unshown = checker.good - printed
        more = f" ({unshown} more checked in the last read, not shown)" if unshown > 0 else ""
        err.write(f"plc-monitor: {printed} good telegrams{more}; faults: {faults}\n")
    return EXIT_FAULTS if sum(checker.faults.values()) else 0
