"""Operator commands, signed: zone-set switches and resets of a latched zone.

Payloads: ``{"zone_set": NAME, "t": UNIX_S, "mac": HEX}`` on ``skelfuse/<cell>/zone-set``
and ``{"zone": NAME, "t": UNIX_S, "mac": HEX}`` on ``skelfuse/<cell>/reset`` (an optional
``"cell"`` names the cell the sender meant). ``mac`` is HMAC-SHA256 keyed by the secret in
``[safety] command_secret_file`` (its bytes, surrounding white space stripped, at least
16) over the UTF-8 of ``KIND + "\\n" + CELL + "\\n" + NAME + "\\n" + f"{t:.3f}"`` with KIND
``zone-set`` or ``reset``. A command is refused when the mac is wrong, ``t`` is more than
5 s from the daemon's clock, the same (kind, name, t) was used before, or it names
another cell. The reset mac of earlier versions (over ``zone\\nt``) is recognised and
refused as ``old mac format``. A reset releases the daemon's latch only: the cell's safety
reset is the PLC's own reset device, in view of the zone.
"""

from __future__ import annotations

import hashlib
import hmac
from collections import deque
from dataclasses import dataclass

from skelfuse.configcheck import is_number
from skelfuse.jsonin import CONTROL_LIMIT, PayloadError, load_json, quote

MAX_SKEW_S = 5.0
KINDS = ("zone-set", "reset")
NAME_FIELD = {"zone-set": "zone_set", "reset": "zone"}
REASONS = (
    "ok",
    "wrong-mac",
    "stale",
    "replay",
    "other-cell",
    "old mac format",
    "unsigned",
    "off",
    "latched",
    "lost-person",
    "unknown-set",
    "unknown-zone",
    "not-clear",
    "not-held",
    "malformed",
)
"""Every reason a command's outcome may carry (``last_command.reason`` in the status)."""


def command_mac(secret: bytes, kind: str, cell: str, name: str, t: float) -> str:
    """The hex mac of command ``kind`` for ``name`` in ``cell`` at ``t``."""
    text = f"{kind}\n{cell}\n{name}\n{t:.3f}"
    return hmac.new(secret, text.encode(), hashlib.sha256).hexdigest()


def signed_command(secret: bytes, kind: str, cell: str, name: str, t: float) -> dict[str, object]:
    """The payload of a signed command (what ``skelfuse command`` puts)."""
    return {
        NAME_FIELD[kind]: name,
        "t": round(t, 3),
        "cell": cell,
        "mac": command_mac(secret, kind, cell, name, round(t, 3)),
    }


def _old_reset_mac(secret: bytes, zone: str, t: float) -> str:
    return hmac.new(secret, f"{zone}\n{t:.3f}".encode(), hashlib.sha256).hexdigest()


@dataclass(frozen=True, slots=True)
class Checked:
    """A command's signature check: ``reason`` ``ok`` or why it is refused."""

    kind: str
    name: str
    t: float | None
    reason: str
    detail: str = ""


class CommandVerifier:
    """Checks signed commands of one cell; remembers the ones used (replays refused)."""

    def __init__(self, secret: bytes | None, cell: str) -> None:
        self._secret = secret
        self.cell = cell
        self._used: deque[tuple[str, str, str]] = deque(maxlen=10_000)

    @property
    def enabled(self) -> bool:
        return self._secret is not None

    def check(self, kind: str, payload: str | bytes, now: float) -> Checked:
        try:
            msg = load_json(payload, kind, CONTROL_LIMIT)
        except PayloadError as e:
            return Checked(kind, "", None, "malformed", str(e).removeprefix(f"{kind}: "))
        field = NAME_FIELD[kind]
        if not isinstance(msg, dict):
            return Checked(
                kind, "", None, "malformed", f"expected a JSON object with {field}, t and mac"
            )
        name, t, mac, cell = msg.get(field), msg.get("t"), msg.get("mac"), msg.get("cell")
        if not isinstance(name, str) or not name or len(name) > 64:
            return Checked(
                kind, "", None, "malformed", f"field {field!r}: expected a name, got {quote(name)}"
            )
        if not is_number(t):
            return Checked(
                kind, name, None, "malformed", f"field 't': expected Unix seconds, got {quote(t)}"
            )
        t = float(t)
        if not isinstance(mac, str) or len(mac) != 64:
            return Checked(
                kind,
                name,
                t,
                "malformed",
                f"field 'mac': expected a hex HMAC-SHA256 (64 digits), got {quote(mac)}",
            )
        if cell is not None and cell != self.cell:
            return Checked(
                kind, name, t, "other-cell", f"for cell {quote(cell)}, this is {self.cell!r}"
            )
        if self._secret is None:
            return Checked(
                kind, name, t, "off", "no [safety] command_secret_file: commands are off"
            )
        mac = mac.lower()
        if not hmac.compare_digest(mac, command_mac(self._secret, kind, self.cell, name, t)):
            if kind == "reset" and hmac.compare_digest(mac, _old_reset_mac(self._secret, name, t)):
                return Checked(
                    kind,
                    name,
                    t,
                    "old mac format",
                    "the mac is over zone and t "
                    "only (before version 2): sign kind, cell, name and t",
                )
            return Checked(kind, name, t, "wrong-mac", "wrong mac")
        if abs(t - now) > MAX_SKEW_S:
            return Checked(
                kind, name, t, "stale", f"t is {t - now:+.1f} s from the daemon's clock (limit 5 s)"
            )
        key = (kind, name, f"{t:.3f}")
        if key in self._used:
            return Checked(kind, name, t, "replay", "this command was used before (a replay)")
        self._used.append(key)
        return Checked(kind, name, t, "ok")
