"""Talking to systemd: sd_notify(3) (READY, WATCHDOG, STATUS, STOPPING), for the daemon and
the camera node alike."""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger("skelfuse")


class Notifier:
    """sd_notify(3), non-blocking: one datagram per message to ``NOTIFY_SOCKET``.

    Written here rather than through systemd-python's ``notify``, which blocks when the
    socket's reader is slow (seen in a test whose reader paused): the fusion loop must never
    wait on it. A message that does not fit is dropped and counted (``dropped``); a socket
    that fails is logged once per change, never raised into the loop. Without
    ``NOTIFY_SOCKET`` (not under systemd) every call is a no-op returning False.
    """

    def __init__(self, env: dict[str, str] | None = None) -> None:
        env = dict(os.environ) if env is None else env
        path = env.get("NOTIFY_SOCKET", "")
        self.enabled = bool(path)
        self._addr = "\0" + path[1:] if path.startswith("@") else path
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        mine = pid is None or pid == str(os.getpid())
        self.watchdog_interval_s = int(usec) / 2e6 if usec and usec.isdigit() and mine else 1.0
        """Half of ``WatchdogSec=`` (1 s without a watchdog)."""
        self._failed = False
        self.dropped = 0
        self._sock: socket.socket | None = None

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def notify(self, message: str) -> bool:
        if not self.enabled:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.sendto(message.encode(), socket.MSG_DONTWAIT, self._addr)
            self._failed = False
            return True
        except BlockingIOError:
            self.dropped += 1  # the reader is behind: never wait for it
            return False
        except OSError as e:
            if not self._failed:  # logged once per change
                log.warning("NOTIFY_SOCKET: %s", e)
            self._failed = True
            return False
