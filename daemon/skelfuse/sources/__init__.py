"""Camera sources, all behind one interface: each camera delivers observations into its
own bounded queue; the fusion loop drains the queues and owns all state.

Kinds: ``sim`` (the simulated cell in real time), ``replay`` (a recording), ``oak``
(Luxonis depth cameras), ``zenoh`` (cameras another box publishes). A cell may mix them;
:mod:`skelfuse.sources.composite` puts one source per kind behind the same interface.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Protocol

from skelfuse.monitoring import CameraState
from skelfuse.observation import FusedFrame, Observation


class FrameQueue:
    """A bounded queue of one camera's observations that drops the oldest when full.

    Camera frames lose their worth with age: when the fusion loop falls behind, the newest
    frame is what it needs, so a full queue drops its oldest entry (counted in
    ``dropped``) instead of blocking the camera thread.
    """

    def __init__(self, camera: str, maxsize: int = 4, wakeup: threading.Event | None = None):
        self.camera = camera
        self._items: deque[tuple[float, Observation]] = deque(maxlen=maxsize)
        self._lock = threading.Lock()
        self._wakeup = wakeup
        self.dropped = 0
        self.put_count = 0

    def put(self, obs: Observation) -> None:
        with self._lock:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append((time.monotonic(), obs))
            self.put_count += 1
        if self._wakeup is not None:
            self._wakeup.set()

    @property
    def maxsize(self) -> int:
        return self._items.maxlen or 0

    def size(self) -> int:
        with self._lock:
            return len(self._items)

    def drain(self) -> list[tuple[float, Observation]]:
        """Everything queued, oldest first, each with its arrival time (monotonic seconds)."""
        with self._lock:
            out = list(self._items)
            self._items.clear()
        return out


class SourceDefaults:
    """What a source says when it has nothing to say: no ground truth, no camera state
    of its own (cameras judged by their frames' age), no status details."""

    def note(self, frame: FusedFrame | None) -> str:
        return ""

    def link_states(self) -> dict[str, CameraState]:
        return {}

    def doubts(self) -> dict[str, str]:
        return {}

    def describe(self) -> dict[str, Any]:
        return {}


class ThreadPerCamera(SourceDefaults):
    """Threads for sources that run one thread per camera (``_run(camera)``)."""

    _stop: threading.Event
    _threads: list[threading.Thread]

    def _spawn(self, cameras: list[Any], prefix: str) -> None:
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._run, args=(c,), name=f"{prefix}-{c.name}", daemon=True)
            for c in cameras
        ]

    def _run(self, camera: Any) -> None:
        raise NotImplementedError

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():  # a source stopped before it started has nothing to join
                t.join(2.0)


class CameraSource(Protocol):
    """What the daemon needs of a source: its queues, start, stop, and how it is doing."""

    queues: dict[str, FrameQueue]
    """One bounded queue per configured camera."""
    finished: threading.Event
    """Set when the source has nothing more to deliver (a replay's end; never for live)."""
    error: BaseException | None
    """An exception that stopped the source's thread (the daemon then says UNKNOWN)."""

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def note(self, frame: FusedFrame | None) -> str:
        """What the status line should add about the source for the newest fused frame
        (the simulator: its wrist error against ground truth); empty if nothing."""
        ...

    def link_states(self) -> dict[str, CameraState]:
        """The source's own view of cameras that are ``lost`` or ``reconnecting`` (a device
        being reopened); cameras not named are judged by their frames' age."""
        ...

    def doubts(self) -> dict[str, str]:
        """Cameras whose frames the source has reason to distrust (two writers of one camera):
        camera -> why; while any is named, the cell cannot vouch (UNKNOWN)."""
        ...

    def describe(self) -> dict[str, Any]:
        """What the status message should say about the source (clock offsets, reopen counts)."""
        ...
