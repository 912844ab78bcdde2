"""``skelfuse run --record FILE``: every observation the loop takes, one JSON line each
(the format ``skelfuse replay`` reads). A failed write (disk full) stops the recording, not
the fusion; the status says so."""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path
from typing import IO

from skelfuse.observation import Observation, observation_to_json

log = logging.getLogger("skelfuse")


class Recorder:
    """The ``--record`` file, or nothing (``path`` None)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self.state = "off" if path is None else "on"
        """The status's ``record``: ``off``, ``on`` or ``stopped (why)``."""
        self._file: IO[str] | None = path.open("w") if path is not None else None

    def write(self, obs: Observation) -> None:
        if self._file is None:
            return
        try:
            self._file.write(observation_to_json(obs) + "\n")
            # each line on disk at once: a crash loses none, a full disk shows at its frame
            self._file.flush()
        except OSError as e:
            log.error("--record %s: %s; recording stopped, fusion goes on", self.path, e)
            self.state = f"stopped ({e.strerror or e})"
            self.close()

    def close(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None
