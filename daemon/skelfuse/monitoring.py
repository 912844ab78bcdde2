"""Per-camera health for the status message: state, rate, latency (numbers in, state out).

A camera is ``streaming`` while its newest frame is younger than the staleness window,
``stale`` after that, and ``stale`` too while its frames are frozen (the same joints, bit
for bit, for ``frozen_s``: a camera that streams but does not see); a source that knows
more (a device being reopened, a node whose clock is off) says ``lost``, ``reconnecting``
or ``stale``, which wins. Rates and latency percentiles cover the last ``window_s`` s.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np


class CameraState(StrEnum):
    """A camera's state in the status and the logs (its value is what they print)."""

    STREAMING = "streaming"
    """Its newest frame is younger than the staleness window, and it sees."""
    STALE = "stale"
    """No fresh frame, or frozen, blind, from a node whose clock is off, from two writers."""
    LOST = "lost"
    """The device is gone (the source says so)."""
    RECONNECTING = "reconnecting"
    """The source is reopening the device."""


def percentiles_ms(samples: deque[float] | list[float]) -> dict[str, float] | None:
    """``{"p50": .., "p99": ..}`` of seconds, in milliseconds; None with no samples."""
    if not samples:
        return None
    p50, p99 = np.percentile(np.fromiter(samples, float), [50, 99])
    return {"p50": round(float(p50) * 1e3, 3), "p99": round(float(p99) * 1e3, 3)}


@dataclass
class _Camera:
    last_t: float = -np.inf
    """Capture time of the newest frame used (observations' clock, Unix seconds)."""
    arrivals: deque[tuple[float, float]] = field(default_factory=deque)
    """(arrival, capture-to-arrival latency) of the frames in the window."""
    frames: int = 0
    depth_valid: float | None = None
    """Of the newest frame (None: unknown)."""
    persons: int | None = None
    """People the tracker found in the newest frame (None: unknown)."""
    last_joints: bytes = b""
    same_since: float = np.inf
    """Capture time its current seen joints first came (inf: nobody seen)."""


class CameraMonitor:
    """Tracks every configured camera; the fusion loop feeds it, status reads it."""

    def __init__(
        self,
        names: list[str],
        staleness_s: float,
        window_s: float = 2.0,
        frozen_s: float = 0.5,
        min_depth_valid: float = 0.2,
    ) -> None:
        self.staleness_s = staleness_s
        self.min_depth_valid = min_depth_valid
        self.frozen_s = frozen_s
        self.window_s = window_s
        self._cams = {n: _Camera() for n in names}
        self.processing: deque[float] = deque(maxlen=600)
        """Arrival to outputs written, seconds, of the latest frames."""

    @property
    def names(self) -> list[str]:
        return list(self._cams)

    def frozen(self) -> list[str]:
        """Cameras that stream but cannot see: their seen joints have not changed for
        ``frozen_s``, or their newest depth image is mostly empty (covered, blinded)."""
        return [
            n
            for n, c in self._cams.items()
            if c.last_t - c.same_since >= self.frozen_s
            or (c.depth_valid is not None and c.depth_valid < self.min_depth_valid)
        ]

    def crowded(self, now: float) -> list[str]:
        """Fresh cameras whose newest frame shows more than one person."""
        return [
            n
            for n, c in self._cams.items()
            if (c.persons or 0) > 1 and 0.0 <= now - c.last_t < self.staleness_s
        ]

    def last_t(self, unusable: dict[str, CameraState] | None = None) -> dict[str, float]:
        """Newest capture time per camera; -inf (never fresh) for the ``unusable`` ones and
        the frozen ones."""
        bad = set(unusable or {}) | set(self.frozen())
        return {n: -np.inf if n in bad else c.last_t for n, c in self._cams.items()}

    def frame(
        self,
        camera: str,
        t: float,
        arrived_wall: float,
        joints: np.ndarray | None = None,
        depth_valid: float | None = None,
        persons: int | None = None,
    ) -> None:
        """One frame of ``camera`` captured at ``t`` reached the loop at ``arrived_wall``."""
        c = self._cams[camera]
        c.depth_valid, c.persons = depth_valid, persons
        c.last_t = max(c.last_t, t)
        c.frames += 1
        c.arrivals.append((arrived_wall, arrived_wall - t))
        if joints is not None:
            seen = bool(np.isfinite(joints).any())
            raw = joints.tobytes()
            if not seen:  # nobody in view: nothing to be frozen
                c.same_since, c.last_joints = np.inf, b""
            elif raw != c.last_joints:
                c.same_since, c.last_joints = t, raw

    def _trim(self, now: float) -> None:
        for c in self._cams.values():
            while c.arrivals and c.arrivals[0][0] < now - self.window_s:
                c.arrivals.popleft()

    def states(
        self, now: float, reported: dict[str, CameraState] | None = None
    ) -> dict[str, CameraState]:
        """Each camera's state at ``now`` (wall clock); ``reported`` is the source's own view."""
        reported = dict(reported or {})
        reported |= dict.fromkeys(self.frozen(), CameraState.STALE)
        out: dict[str, CameraState] = {}
        for n, c in self._cams.items():
            said = reported.get(n)
            if said is not None and said != CameraState.STREAMING:
                out[n] = said
            else:
                fresh = 0.0 <= now - c.last_t < self.staleness_s
                out[n] = CameraState.STREAMING if fresh else CameraState.STALE
        return out

    def summary(self, now: float) -> dict[str, dict[str, object]]:
        """Per camera: frames so far, age of the newest (ms, None before any), rate (Hz) and
        capture-to-arrival latency percentiles."""
        self._trim(now)
        out: dict[str, dict[str, object]] = {}
        for n, c in self._cams.items():
            span = self.window_s
            out[n] = {
                "frames": c.frames,
                "age_ms": round((now - c.last_t) * 1e3, 1) if np.isfinite(c.last_t) else None,
                "rate_hz": round(len(c.arrivals) / span, 2),
                "latency_ms": percentiles_ms([lat for _, lat in c.arrivals]),
            }
        return out
