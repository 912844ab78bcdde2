"""The CPU's wake-up latency while the daemon runs (Linux PM QoS).

Between two frames (16 ms apart with two 30 Hz cameras) the loop's core goes idle; from a
deep idle state it wakes slowly and with cold caches, and the next frame's fusion takes
about 3x longer than back to back (measured: ``docs/results.md``). Writing a limit in
microseconds to ``/dev/cpu_dma_latency`` and keeping the file open asks the kernel to use
no idle state slower than that to leave, for as long as the file stays open (the kernel's
PM QoS interface, as real-time Linux tools use it). The price is power: an idle core polls
instead of sleeping. The file is root's; the udev rule in ``deploy/`` lets the skelfuse
group write it. Without the permission the daemon runs on, slower, and says so.
"""

from __future__ import annotations

import logging
import os
import struct
from pathlib import Path

log = logging.getLogger("skelfuse")

PM_QOS = Path("/dev/cpu_dma_latency")


class WakeupLatency:
    """One PM QoS request, held from :meth:`hold` to :meth:`release`."""

    def __init__(self, path: Path = PM_QOS) -> None:
        self.path = path
        self._fd: int | None = None
        self.limit_us: int | None = None
        self.state = "off"
        """The status's ``cpu_wakeup_latency``: ``off``, ``held (N us)`` or ``not held (why)``."""

    def hold(self, limit_us: int | None) -> None:
        """Ask for ``limit_us`` (None: ask nothing); a request already held is replaced."""
        if self._fd is not None and limit_us == self.limit_us:
            return
        self.release()
        self.limit_us = limit_us
        if limit_us is None:
            return
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as e:
            self.state = f"not held ({e.strerror or e})"
            log.warning(
                "cpu wake-up latency: %s: %s; running without it (slower frames; see "
                "docs/deployment.md)",
                self.path,
                e.strerror or e,
            )
            return
        try:
            os.write(fd, struct.pack("=i", limit_us))
        except OSError as e:
            os.close(fd)
            self.state = f"not held ({e.strerror or e})"
            log.warning("cpu wake-up latency: writing %s: %s", self.path, e.strerror or e)
            return
        self._fd = fd
        self.state = f"held ({limit_us} us)"
        log.info("cpu wake-up latency held at %d us (%s)", limit_us, self.path)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the file ends the request
            self._fd = None
        self.state = "off"
