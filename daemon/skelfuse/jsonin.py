"""Untrusted JSON in: every payload from the network or a file goes through :func:`load_json`.

Python's ``json`` has three ways to fail that are not ``JSONDecodeError``: an integer of
over 4300 digits (``ValueError``), an integer too large for a float later on
(``OverflowError`` in ``math.isfinite``), and deep nesting (``RecursionError``). Here
integers of more than 15 digits are read as floats (so 10**400 becomes ``inf`` and fails
the finiteness checks of every parser, as ``NaN`` and ``Infinity`` do, naming the field),
nesting is capped, and the payload's size is checked before any parsing. Every failure is one
:class:`PayloadError` whose message names the source and quotes at most
:data:`QUOTE_CHARS` characters of the payload.
"""

from __future__ import annotations

import json
import re
from typing import Any

CONTROL_LIMIT = 64 * 1024
"""Zone-set, reset and robot-state messages: bytes."""
OBSERVATION_LIMIT = 256 * 1024
"""One observation (a camera frame's joints): bytes."""
MAX_DEPTH = 16
"""Nesting deeper than any of our formats (an observation is 4 deep)."""
QUOTE_CHARS = 200
"""A log line or error never quotes more of a payload than this."""


class PayloadError(ValueError):
    """A payload refused before or while parsing; ``kind`` is the refusal's class."""

    def __init__(self, message: str, kind: str = "malformed") -> None:
        super().__init__(message)
        self.kind = kind


def quote(value: Any) -> str:
    """``repr(value)`` cut to :data:`QUOTE_CHARS` characters (marked when cut)."""
    try:
        text = repr(value)
    except ValueError:  # an integer of over 4300 digits cannot even be written
        return f"<an {type(value).__name__} too large to show>"
    if len(text) <= QUOTE_CHARS:
        return text
    return f"{text[:QUOTE_CHARS]}... ({len(text)} chars)"


def _int(text: str) -> int | float:
    return int(text) if len(text) <= 15 else float(text)


_STRUCTURE = re.compile(r'"(?:[^"\\]+|\\.)*"?|[\[\]{}]')
"""A string (skipped whole, escapes and all) or one bracket."""


def _too_deep(text: str) -> bool:
    """Whether ``[`` and ``{`` nest deeper than :data:`MAX_DEPTH` outside strings. Nesting
    cannot be deeper than the number of openers, which settles most payloads without a
    scan; the others are scanned bracket by bracket (no recursion)."""
    if text.count("[") + text.count("{") <= MAX_DEPTH:
        return False
    depth = 0
    for m in _STRUCTURE.finditer(text):
        token = m.group()
        if token in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                return True
        elif token in "]}":
            depth -= 1
    return False


def load_json(payload: str | bytes, source: str, limit: int = CONTROL_LIMIT) -> Any:
    """Parse one untrusted JSON document; raises :class:`PayloadError` naming ``source``."""
    size = len(payload)
    if size > limit:
        raise PayloadError(f"{source}: {size} bytes, over the limit of {limit}", "too-large")
    if isinstance(payload, bytes):
        try:
            payload = payload.decode("utf-8")
        except UnicodeDecodeError as e:
            raise PayloadError(f"{source}: not UTF-8 (byte {e.start})") from None
    if _too_deep(payload):
        raise PayloadError(f"{source}: nested deeper than {MAX_DEPTH} levels")
    try:
        return json.loads(payload, parse_int=_int)
    except json.JSONDecodeError as e:
        raise PayloadError(f"{source}: not JSON ({e.msg} at column {e.colno})") from None
    except (ValueError, RecursionError) as e:
        raise PayloadError(f"{source}: not JSON ({quote(str(e))})") from None
