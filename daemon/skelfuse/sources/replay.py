"""The ``replay`` source: a recording (observation format) played back as cameras would.

At ``speed`` 1 each observation arrives at its recorded pace (relative to the first),
its capture time moved to the wall clock (at ``speed`` x, x times faster). When the file
ends the cameras fall silent (and go stale), as unplugged cameras would.

A replay never drops: where the fusion loop falls behind (a busy machine, a high
``speed``), playback waits for room in the camera's queue, so every recorded observation
is used exactly once and ``--record`` of a replay reproduces the file.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from skelfuse.config import CellConfig
from skelfuse.errors import FatalError
from skelfuse.observation import Observation, read_observations
from skelfuse.sources import FrameQueue, SourceDefaults


def load_recordings(cfg: CellConfig) -> list[Observation]:
    """Every configured replay camera's observations: one file in its own (arrival) order,
    several merged by capture time."""
    files: dict[Path, set[str]] = {}
    for c in cfg.cameras:
        if c.source == "replay" and c.replay is not None:
            files.setdefault(c.replay, set()).add(c.name)
    names = [c.name for c in cfg.cameras]
    out: list[Observation] = []
    for path, cams in files.items():
        with path.open() as f:
            out += [o for o in read_observations(f, str(path), names) if o.camera in cams]
    if not out:
        raise FatalError(
            f"replay: no observations of the replay cameras in {', '.join(map(str, files))}"
        )
    if len(files) > 1:
        out.sort(key=lambda o: o.t)  # several files: merged by capture time (stable)
    return out


class ReplaySource(SourceDefaults):
    """Plays recordings into the cameras' queues."""

    def __init__(
        self,
        cfg: CellConfig,
        wakeup: threading.Event | None = None,
        speed: float = 1.0,
        wall: Callable[[], float] = time.time,
    ) -> None:
        if speed <= 0:
            raise FatalError(f"--speed: expected a positive playback speed, got {speed}")
        self.observations = load_recordings(cfg)
        self.speed = speed
        self._wall = wall
        self.queues = {c.name: FrameQueue(c.name, wakeup=wakeup) for c in cfg.cameras}
        self._stop = threading.Event()
        self.finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
        self.error: BaseException | None = None
        self.arrivals: list[float] = []
        """Wall time each observation was handed over (for the latency benchmark)."""

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def _run(self) -> None:
        try:
            start = self._wall()
            t0 = self.observations[0].t
            for obs in self.observations:
                t = start + (obs.t - t0) / self.speed
                while not self._stop.is_set() and (delay := t - self._wall()) > 0:
                    self._stop.wait(min(delay, 0.05))
                queue = self.queues[obs.camera]
                while not self._stop.is_set() and queue.size() >= queue.maxsize:
                    self._stop.wait(0.001)  # back-pressure instead of drop-oldest
                if self._stop.is_set():
                    return
                self.arrivals.append(self._wall())
                queue.put(replace(obs, t=t))
        except BaseException as e:
            self.error = e
        finally:
            self.finished.set()
