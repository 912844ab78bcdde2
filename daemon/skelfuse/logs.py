"""Logging: journald with structured fields under systemd, plain standard error otherwise.

A log call names what it is about with ``extra=fields(camera=..., zone=...)``; under
journald each becomes a field (``SKELFUSE_CAMERA=left``), so ``journalctl
SKELFUSE_CAMERA=left`` shows one camera's story. On standard error the same fields follow
the message in brackets.
"""

from __future__ import annotations

import faulthandler
import logging
import os
import sys
from typing import Any

FIELD_PREFIX = "SKELFUSE_"


def fields(**values: object) -> dict[str, str]:
    """``extra=`` for a log call: ``fields(camera="left")`` -> ``{"SKELFUSE_CAMERA": "left"}``."""
    return {FIELD_PREFIX + k.upper(): str(v) for k, v in values.items()}


def worth_logging(count: int) -> bool:
    """For a repeating fault: log its 1st, 10th and every 100th occurrence (with the count)."""
    return count in (1, 10) or count % 100 == 0


class _FieldFormatter(logging.Formatter):
    """``LEVEL logger: message [camera=left]`` for standard error."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        extra = [
            f"{k[len(FIELD_PREFIX) :].lower()}={v}"
            for k, v in record.__dict__.items()
            if k.startswith(FIELD_PREFIX)
        ]
        return f"{text} [{' '.join(extra)}]" if extra else text


def under_journald(env: dict[str, str] | None = None, stream: Any = None) -> bool:
    """True when standard error is systemd's journal stream (``$JOURNAL_STREAM`` names it)."""
    env = dict(os.environ) if env is None else env
    want = env.get("JOURNAL_STREAM", "")
    if not want:
        return False
    try:
        st = os.fstat((stream or sys.stderr).fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return want == f"{st.st_dev}:{st.st_ino}"


def setup_logging(level: int = logging.INFO) -> str:
    """Route the ``skelfuse`` loggers; returns ``"journald"`` or ``"stderr"``.

    faulthandler is enabled on standard error too, so a watchdog abort (SIGABRT) leaves
    every thread's stack in the journal.
    """
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    where = "stderr"
    handler: logging.Handler
    if under_journald():
        from systemd import journal

        handler = journal.JournalHandler(SYSLOG_IDENTIFIER="skelfuse")
        handler.setFormatter(logging.Formatter("%(message)s"))
        where = "journald"
    else:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(_FieldFormatter("%(levelname)s %(name)s: %(message)s"))
    root.addHandler(handler)
    root.setLevel(level)
    faulthandler.enable()
    return where
