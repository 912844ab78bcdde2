"""The loop's clocks and timers: a wall clock that never steps, retry back-off, and the
periodic timers of the loop, all on an injected monotonic clock (tests step it)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable


class SteadyWall:
    """Unix seconds that never step: the wall time at start plus monotonic time since.

    Local sources stamp their frames with it and the loop judges ages by it, so a step of
    the box's wall clock (an NTP correction, an operator's ``date``) neither reorders
    frames nor shortens a hold. Remote nodes' frames keep their own clocks and are judged
    by the clock-offset rule (after a step here they count as stale until the offsets are
    back within ``[daemon] max_clock_offset_ms``, i.e. until a restart; the unit starts
    after ``time-sync.target`` so that boot-time corrections come first).
    """

    def __init__(
        self, wall: Callable[[], float] = time.time, mono: Callable[[], float] = time.monotonic
    ) -> None:
        self._mono = mono
        self._wall0, self._mono0 = wall(), mono()

    def __call__(self) -> float:
        return self._wall0 + (self._mono() - self._mono0)


class Backoff:
    """Retry times of a part that failed: 0.5 s, doubling to 10 s; reset once it works."""

    def __init__(self, first_s: float = 0.5, most_s: float = 10.0) -> None:
        self.first_s, self.most_s = first_s, most_s
        self.delay_s = first_s
        self.next_at = -math.inf

    def due(self, now: float) -> bool:
        return now >= self.next_at

    def failed(self, now: float) -> None:
        self.next_at = now + self.delay_s
        self.delay_s = min(2.0 * self.delay_s, self.most_s)

    def succeeded(self) -> None:
        self.delay_s, self.next_at = self.first_s, -math.inf


class Every:
    """A periodic timer on the loop's monotonic clock: ``due(now)`` is True once per
    ``period_s`` (first at once), ``reset()`` makes it due again at once."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.last = -math.inf

    def due(self, now: float) -> bool:
        if now - self.last < self.period_s:
            return False
        self.last = now
        return True

    def left(self, now: float) -> float:
        """Seconds until it is due (0 when due)."""
        return max(0.0, self.period_s - (now - self.last))

    def reset(self) -> None:
        self.last = -math.inf
