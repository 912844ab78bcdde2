"""Operator resets of a latched zone, signed: ``{"zone": name, "t": Unix seconds, "mac": hex}``.

``mac`` is HMAC-SHA256, keyed by the secret in ``[safety] reset_secret_file`` (its bytes,
surrounding white space stripped), over the UTF-8 bytes of ``zone + "\\n" + t`` with ``t``
written with exactly three decimals (``f"{t:.3f}"``). A reset is refused when the mac is
wrong, ``t`` is more than 5 s from the daemon's clock, or the same (zone, t) was used
before. This releases the daemon's latch only: the cell's safety reset is the PLC's own
reset device, in view of the zone.
"""

from __future__ import annotations

import hashlib
import hmac
from collections import deque
from pathlib import Path

from skelfuse.configcheck import is_number
from skelfuse.jsonin import CONTROL_LIMIT, PayloadError, load_json, quote

MAX_SKEW_S = 5.0


def reset_mac(secret: bytes, zone: str, t: float) -> str:
    """The hex mac of a reset of ``zone`` at ``t``."""
    return hmac.new(secret, f"{zone}\n{t:.3f}".encode(), hashlib.sha256).hexdigest()


def read_secret(path: Path) -> bytes:
    secret = path.read_bytes().strip()
    if len(secret) < 16:
        raise ValueError(f"{path}: the reset secret must be at least 16 bytes, got {len(secret)}")
    return secret


class ResetVerifier:
    """Checks reset requests; remembers the ones used (replays are refused)."""

    def __init__(self, secret: bytes | None) -> None:
        self._secret = secret
        self._used: deque[tuple[str, str]] = deque(maxlen=10_000)

    def check(self, payload: str | bytes, now: float) -> tuple[str, str | None]:
        """(zone, None) for a good request, else (zone or '', why it is refused)."""
        try:
            msg = load_json(payload, "reset", CONTROL_LIMIT)
        except PayloadError as e:
            return "", str(e).removeprefix("reset: ")
        if not isinstance(msg, dict):
            return "", "expected a JSON object with zone, t and mac"
        zone, t, mac = msg.get("zone"), msg.get("t"), msg.get("mac")
        if not isinstance(zone, str) or not zone or len(zone) > 64:
            return "", f"field 'zone': expected a zone name, got {quote(zone)}"
        if not is_number(t):
            return zone, f"field 't': expected Unix seconds, got {quote(t)}"
        if not isinstance(mac, str) or len(mac) != 64:
            return zone, f"field 'mac': expected a hex HMAC-SHA256 (64 digits), got {quote(mac)}"
        if self._secret is None:
            return zone, "no [safety] reset_secret_file is configured: resets are off"
        if not hmac.compare_digest(mac.lower(), reset_mac(self._secret, zone, float(t))):
            return zone, "wrong mac"
        if abs(float(t) - now) > MAX_SKEW_S:
            return zone, f"t is {float(t) - now:+.1f} s from the daemon's clock (limit 5 s)"
        key = (zone, f"{float(t):.3f}")
        if key in self._used:
            return zone, "this reset was used before (a replay)"
        self._used.append(key)
        return zone, None
