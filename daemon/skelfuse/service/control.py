"""Control messages from the network: zone-set switches, resets and robot states.

Zenoh calls :meth:`ControlInbox.receiver` on its own threads; they only hand the bytes
over (at most ``INBOX_LIMIT`` of one kind wait; more are a flood, counted, never queued,
and never crowd out another kind). The loop takes them in arrival order and the safety
chain parses and checks each, on the loop's thread, which owns all state.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from skelfuse.jsonin import CONTROL_LIMIT
from skelfuse.logs import fields
from skelfuse.safety.chain import SafetyChain
from skelfuse.wire import reset_key, robot_state_key, zone_set_key

log = logging.getLogger("skelfuse")

INBOX_LIMIT = 256
"""Control messages of one kind waiting for the loop at most."""
CONTROL_SOURCES = {"zone-set": "zone set", "reset": "reset", "robot": "robot state"}
"""Kind -> the name the chain counts its refusals under."""


def control_keys(cell: str) -> list[tuple[str, str]]:
    """(kind, Zenoh key) of every control message the daemon subscribes to."""
    return [
        ("zone-set", zone_set_key(cell)),
        ("reset", reset_key(cell)),
        ("robot", robot_state_key(cell)),
    ]


class ControlInbox:
    """The hand-over between Zenoh's threads and the loop."""

    def __init__(self, wakeup: threading.Event, limit: int = INBOX_LIMIT) -> None:
        self._wakeup = wakeup
        self.limit = limit
        self._lock = threading.Lock()
        self._items: deque[tuple[str, bytes]] = deque()
        self._waiting: Counter[str] = Counter()
        self._flooded: Counter[str] = Counter()

    def put(self, kind: str, payload: bytes) -> None:
        """Any thread: queue one message (cut to one byte over the control limit, so the
        parser still says it is too long) and wake the loop."""
        with self._lock:
            if self._waiting[kind] >= self.limit:
                self._flooded[kind] += 1
                return
            self._waiting[kind] += 1
            self._items.append((kind, payload[: CONTROL_LIMIT + 1]))
        self._wakeup.set()

    def receiver(self, kind: str) -> Callable[[Any], None]:
        """A Zenoh subscriber callback for ``kind``."""
        return lambda sample: self.put(kind, sample.payload.to_bytes())

    def take(self) -> tuple[list[tuple[str, bytes]], dict[str, int]]:
        """The loop: every waiting message in arrival order, and the floods refused since."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
            self._waiting.clear()
            flooded, self._flooded = dict(self._flooded), Counter()
        return items, flooded


def apply(chain: SafetyChain, kind: str, payload: bytes, wall: float) -> bool:
    """Hand one control message to the chain (which parses, checks and counts it); logs an
    accepted switch or reset. True for a command (the status goes out at once)."""
    if kind == "zone-set":
        before = chain.judge.zone_set
        out = chain.zone_set_message(payload, wall)
        if out.accepted and out.name != before:
            log.warning(
                "zone set is now %r (switched over Zenoh)",
                out.name,
                extra=fields(zone_set=out.name),
            )
        return True
    if kind == "reset":
        out = chain.reset_message(payload, wall)
        if out.accepted:
            log.warning(
                "zone %s: operator reset accepted (the daemon's latch only)",
                out.name,
                extra=fields(zone=out.name),
            )
        return True
    chain.robot_message(payload, wall)
    return False


def flood_refused(chain: SafetyChain, flooded: dict[str, int]) -> None:
    """Count and log the messages the inbox refused as a flood."""
    for kind, n in flooded.items():
        chain.refused[(CONTROL_SOURCES[kind], "flood")] += n
        log.warning(
            "%s: %d messages refused (more than %d waiting)", CONTROL_SOURCES[kind], n, INBOX_LIMIT
        )
