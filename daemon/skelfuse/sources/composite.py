"""One source for a cell whose cameras come from several kinds (``sim``, ``replay``,
``oak``, ``zenoh``): one source per kind, their queues side by side."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from skelfuse.config import CellConfig
from skelfuse.monitoring import CameraState
from skelfuse.observation import FusedFrame
from skelfuse.sources import CameraSource, FrameQueue


@dataclass(frozen=True, slots=True)
class Playback:
    """How simulated and replayed cameras play; live cameras ignore it."""

    speed: float = 1.0
    """``--speed``: times real time."""
    faults: dict[str, float] | None = None
    """``--sim-stall`` / ``--sim-fault``: ``CAMERA`` or ``CAMERA@KIND`` -> seconds from start."""
    exit_at_end: bool = False
    """``--exit-at-end``: the loop stops once a replay has ended and its frames are fused."""


AS_RECORDED = Playback()
"""Real time, no faults, no exit at the end."""


class CompositeSource:
    """Several sources as one; finished when every one is, failed when any one is."""

    def __init__(self, parts: dict[str, CameraSource]) -> None:
        self.parts = parts
        self.queues: dict[str, FrameQueue] = {}
        for p in parts.values():
            self.queues |= p.queues
        self.finished = threading.Event()
        self._stopped = threading.Event()
        self._watch = threading.Thread(target=self._wait_all, name="sources", daemon=True)

    @property
    def error(self) -> BaseException | None:
        return next((p.error for p in self.parts.values() if p.error is not None), None)

    def _wait_all(self) -> None:
        # Waits on the stop flag, not on a part: a reload's stop() joins this thread on the
        # daemon's loop, and a wait on a part held the loop (and its telegrams) up to 0.2 s.
        while not all(p.finished.is_set() for p in self.parts.values()):
            if self._stopped.wait(0.05):
                return  # stopped (a reload, shutdown): this thread must not linger
        self.finished.set()

    def start(self) -> None:
        for p in self.parts.values():
            p.start()
        self._watch.start()

    def stop(self) -> None:
        self._stopped.set()
        for p in self.parts.values():
            p.stop()
        if self._watch.is_alive():
            self._watch.join(1.0)

    def note(self, frame: FusedFrame | None) -> str:
        return "  ".join(n for p in self.parts.values() if (n := p.note(frame)))

    def link_states(self) -> dict[str, CameraState]:
        out: dict[str, CameraState] = {}
        for p in self.parts.values():
            out |= p.link_states()
        return out

    def doubts(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for p in self.parts.values():
            out |= p.doubts()
        return out

    def describe(self) -> dict[str, Any]:
        return {kind: d for kind, p in self.parts.items() if (d := p.describe())}


def open_sources(
    cfg: CellConfig,
    wakeup: threading.Event,
    playback: Playback = AS_RECORDED,
    wall: Callable[[], float] = time.time,
    session: Any = None,
) -> CompositeSource:
    """The cameras' sources, one per kind in the config (``session``: for ``zenoh`` cameras);
    ``playback`` applies to the simulated and replayed cameras only."""
    speed, stall = playback.speed, playback.faults
    parts: dict[str, CameraSource] = {}
    group = {"video": "rgb", "frames": "rgb"}  # one source runs both (one detector turn)
    for kind in dict.fromkeys(group.get(c.source, c.source) for c in cfg.cameras):
        sub = replace(
            cfg, cameras=tuple(c for c in cfg.cameras if group.get(c.source, c.source) == kind)
        )
        if kind == "sim":
            from skelfuse.sources.sim import SimSource

            parts[kind] = SimSource(sub, wakeup, speed, wall, stall)
        elif kind == "replay":
            from skelfuse.sources.replay import ReplaySource

            parts[kind] = ReplaySource(sub, wakeup, speed, wall)
        elif kind == "oak":
            from skelfuse.sources.oak import OakSource

            parts[kind] = OakSource(sub, wakeup, wall=wall)
        elif kind == "zenoh":
            from skelfuse.sources.zenoh_source import ZenohSource

            parts[kind] = ZenohSource(sub, session, wakeup, wall)
        elif kind == "rgb":
            from skelfuse.sources.rgb import RgbSource

            parts[kind] = RgbSource(sub, wakeup, speed, wall=wall)
    return CompositeSource(parts)
