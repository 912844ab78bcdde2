"""The serial line to the PLC: latest telegram only, paced to the baud rate, reconnecting.

Never queued: a telegram offered while the line is still busy replaces the one waiting,
so the PLC always gets the newest state and never a backlog. The sequence number is
stamped when a telegram goes on the line, so the receiver sees it advance by exactly
one per telegram received, replaced ones included. A pseudo-terminal ignores
the baud rate, so the line time (10 bits per byte, 8N1) is kept here: 32 bytes take
2.78 ms at 115200 baud. The fusion loop's thread writes an offered telegram at once when
the line is free (32 bytes, non-blocking); otherwise the writer thread, the line's one
owner, sends the newest when it frees up. When the loop offers nothing for ``stall_s``
(0.5 s: it stalled), or while it rebuilds parts (``busy()``, a reload), the writer sends
UNKNOWN telegrams itself every ``stall_period_s`` (50 ms: every zone UNKNOWN, data age
65535, the fail-safe bit, the one sequence counter), so the PLC sees doubt, not silence.
A port that is missing, unplugged or failing is reopened with back-off in the writer
thread; the caller never blocks and fusion never stops for it.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import struct
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Protocol

import serial

from skelfuse.outputs.telegram import LENGTH, PERSONS_UNKNOWN, Telegram
from skelfuse.safety.states import NO_VALUE_U16, SafetyState, StatusBit

log = logging.getLogger("skelfuse.serial")

PTY = "pty"
"""Port name that makes a pseudo-terminal pair; a reader opens :attr:`SerialLink.reader_path`."""


class _Port(Protocol):
    def write(self, data: bytes) -> int | None: ...
    def close(self) -> None: ...


class _PtyPort:
    """The master side of a pseudo-terminal pair, non-blocking."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.reader_path = os.ttyname(self._slave)

    def write(self, data: bytes) -> int:
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            return 0  # nobody reads and the buffer is full: this telegram is dropped

    def close(self, drain_s: float = 0.5) -> None:
        """Close both ends once the reader has taken what was written (at most ``drain_s``):
        closing the master hangs the slave up and drops what it had not read yet, the last
        UNKNOWN telegram on SIGTERM among it."""
        deadline = time.monotonic() + drain_s
        with contextlib.suppress(OSError):
            while _unread(self._slave) > 0 and time.monotonic() < deadline:
                time.sleep(0.005)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def _unread(fd: int) -> int:
    """Bytes waiting in a terminal's input queue (FIONREAD)."""
    n: int = struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
    return n


def fail_safe(telegram: Telegram, now_s: float) -> Telegram:
    """``telegram`` turned into a fail-safe one: UNKNOWN, every zone UNKNOWN, no data age,
    the fail-safe bit, people unknown (version 2), stamped ``now_s`` (the sender's
    monotonic seconds)."""
    return replace(
        telegram,
        state=SafetyState.UNKNOWN,
        zone_states=0xFFFF,
        data_age_ms=NO_VALUE_U16,
        status=telegram.status | StatusBit.FAIL_SAFE,
        timestamp_ms=int(now_s * 1000.0) & 0xFFFFFFFF,
        persons=PERSONS_UNKNOWN if telegram.version >= 2 else 0,
    )


def line_time_s(n_bytes: int, baudrate: int) -> float:
    """Seconds ``n_bytes`` occupy the line at ``baudrate`` with 8N1 framing (10 bits a byte)."""
    return n_bytes * 10.0 / baudrate


class SerialLink:
    """Writes the newest offered telegram whenever the line is free; reconnects by itself."""

    def __init__(
        self,
        port: str,
        baudrate: int = 115200,
        clock: Callable[[], float] = time.monotonic,
        retry_initial_s: float = 0.25,
        retry_max_s: float = 5.0,
        first_sequence: int = 0,
        stall_s: float = 0.5,
        stall_period_s: float = 0.05,
    ) -> None:
        if baudrate <= 0:
            raise ValueError(f"Not a valid baudrate: {baudrate!r}")
        self.port_name = port
        self.baudrate = baudrate
        self._clock = clock
        self._retry_initial, self._retry_max = retry_initial_s, retry_max_s
        self._cond = threading.Condition()
        self._waiting: Telegram | None = None
        self._waiting_tag: float | None = None
        self.on_written: Callable[[float, float, bool], None] | None = None
        """Called with (tag, monotonic time write() returned, whether it waited for the line
        to free up) for telegrams offered with a tag (the latency benchmark)."""
        self._sequence = first_sequence & 0xFFFF
        self._free_at = 0.0
        """Monotonic time the last telegram has left the line (8N1 at the baud rate)."""
        self._stop = False
        self._port: _Port | None = None
        self.reader_path: str | None = None
        """For ``port = "pty"``: the path a reader opens."""
        self.state = "closed"
        """``open``, ``retrying (reason)`` or ``closed``."""
        self.sent = 0
        self.replaced = 0
        self.write_errors = 0
        self.stall_s, self._stall_period = stall_s, stall_period_s
        self._last_offer_at = clock()
        self._last_offered: Telegram | None = None
        self.stall_telegrams = 0
        """UNKNOWN telegrams this thread sent itself because the loop stopped offering."""
        self._stalled = False
        self._busy = False
        self._thread = threading.Thread(target=self._run, name="serial", daemon=True)
        if port == PTY:
            self._open()  # the path is known at once, so it can be printed before start

    def start(self) -> None:
        self._thread.start()

    def offer(self, telegram: Telegram, tag: float | None = None) -> None:
        """Hand over the newest telegram; a waiting, unsent one is replaced (never queued).

        When the line is free the telegram is written at once, in the caller's thread (a
        non-blocking write of 32 bytes: no thread hand-over between fusion and the line);
        otherwise it waits for the writer thread, which sends it when the line frees up.
        """
        with self._cond:
            if self._waiting is not None:
                self.replaced += 1
            self._waiting, self._waiting_tag = telegram, tag
            self._last_offered, self._last_offer_at = telegram, self._clock()
            if self._stalled:
                self._stalled = False
                log.warning("serial %s: the fusion loop offers telegrams again", self.port_name)
            if self._port is not None and not self._stop and self._clock() >= self._free_at:
                self._write_waiting(waited=False)
            else:
                self._cond.notify()

    @contextlib.contextmanager
    def busy(self) -> Iterator[None]:
        """While the loop does something long on purpose (a reload that restarts the
        sources), this thread sends the fail-safe telegram every ``stall_period_s``: the
        PLC sees UNKNOWN, never a gap."""
        with self._cond:
            self._busy = True
            self._cond.notify()
        try:
            yield
        finally:
            with self._cond:
                self._busy = False

    def stop(self, last: Telegram | None = None, timeout_s: float = 1.0) -> None:
        """Send ``last`` (if given) as the final telegram, then close the port."""
        with self._cond:
            if last is not None:
                self._waiting = last
            self._stop = True
            self._cond.notify()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._port is not None:
            if last is not None:
                # Let the last telegram leave the line (and a reader take it) before closing.
                time.sleep(line_time_s(LENGTH, self.baudrate) + 0.05)
            self._port.close()
            self._port = None
        self._set_state("closed")

    # --- the writer thread -------------------------------------------------------------
    def _set_state(self, state: str) -> None:
        if state != self.state:  # logged once per change, not once per retry
            level = logging.WARNING if state.startswith("retrying") else logging.INFO
            log.log(level, "serial %s: %s", self.port_name, state)
            self.state = state

    def _open(self) -> bool:
        try:
            if self.port_name == PTY:
                pty = _PtyPort()
                self.reader_path = pty.reader_path
                self._port = pty
            else:
                self._port = serial.serial_for_url(
                    self.port_name, baudrate=self.baudrate, write_timeout=0.5
                )
        except (serial.SerialException, OSError, ValueError) as e:
            self._set_state(f"retrying ({e})")
            return False
        self._set_state("open")
        return True

    def _write_waiting(self, waited: bool = True) -> None:
        """Write the waiting telegram (caller holds the lock and has checked the line);
        ``waited``: by the writer thread, after the line was busy or the port reopened."""
        waiting, self._waiting = self._waiting, None
        tag, self._waiting_tag = self._waiting_tag, None
        if waiting is None or self._port is None:
            return
        data = replace(waiting, sequence=self._sequence).pack()
        try:
            self._port.write(data)
            if tag is not None and self.on_written is not None:
                self.on_written(tag, time.monotonic(), waited)
            self.sent += 1
            self._sequence = (self._sequence + 1) & 0xFFFF
            self._free_at = self._clock() + line_time_s(len(data), self.baudrate)
        except (serial.SerialException, OSError) as e:
            self.write_errors += 1
            self._port.close()
            self._port = None
            self._set_state(f"retrying ({e})")
            self._cond.notify()  # the writer thread reopens it

    def _stall_telegram(self) -> None:
        """The loop has offered nothing for ``stall_s`` (it is stuck): this thread, the
        line's one owner, sends UNKNOWN itself (every zone UNKNOWN, no data age, the
        fail-safe bit; the one sequence counter), once per ``stall_period_s``. The caller
        holds the lock."""
        last = self._last_offered
        if last is None or (not self._busy and self._clock() - self._last_offer_at < self.stall_s):
            return
        if not self._stalled and not self._busy:
            self._stalled = True
            log.error(
                "serial %s: no telegram from the fusion loop for %.0f ms: sending "
                "UNKNOWN from the serial thread",
                self.port_name,
                (self._clock() - self._last_offer_at) * 1e3,
            )
        self._waiting = fail_safe(last, self._clock())
        self.stall_telegrams += 1

    def _run(self) -> None:
        backoff = self._retry_initial
        while True:
            with self._cond:
                while self._waiting is None and not self._stop:
                    self._cond.wait(self._stall_period)
                    self._stall_telegram()
                stopping = self._stop
            if self._port is None:
                if not self._open():
                    if stopping:
                        return
                    with self._cond:
                        self._cond.wait(backoff)  # an offer or stop() wakes it early
                    backoff = min(2.0 * backoff, self._retry_max)
                    continue
                backoff = self._retry_initial
            delay = self._free_at - self._clock()
            if delay > 0:  # the previous telegram is still on the line
                time.sleep(delay)
            with self._cond:
                if self._clock() >= self._free_at:
                    self._write_waiting()
            if stopping:
                return
