"""The ``sim`` source: the simulated cell in real time.

A driver thread simulates the dynamic task a few seconds ahead, chunk by chunk, and hands
each observation to its camera's queue at its arrival time (capture time + the tracker's
latency), with capture times on the wall clock (Unix seconds), as a real camera would.
Ground truth stays available for the status line (``note``: the wrist error).

``[sim] people = N`` (1-4): person 0 works at the table (the dynamic task), the others walk
across the cell behind them and back, passing and hiding each other (:func:`passer_by`);
every camera frame is then a people-form observation.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from skelfuse.config import CellConfig
from skelfuse.observation import FusedFrame, Observation
from skelfuse.sim.cell import SimCamera, SimCell, SimRun, simulate
from skelfuse.sim.tasks import RATE_HZ, dynamic_task, passer_by
from skelfuse.skeleton import Joint
from skelfuse.sources import FrameQueue, SourceDefaults

CHUNK_S = 4.0


def sim_cell(cfg: CellConfig) -> SimCell:
    """The simulated cell of a config: its cameras, with their intrinsics where given."""
    cams = tuple(
        SimCamera(c.name, c.to_world, phase_s=0.007 * i)
        if c.intrinsics is None
        else SimCamera(c.name, c.to_world, c.intrinsics, phase_s=0.007 * i)
        for i, c in enumerate(cfg.cameras)
    )
    return SimCell(cameras=cams)


class SimSource(SourceDefaults):
    """Delivers the simulated cameras' observations in real time (or ``speed`` x)."""

    def __init__(
        self,
        cfg: CellConfig,
        wakeup: threading.Event | None = None,
        speed: float = 1.0,
        wall: Callable[[], float] = time.time,
        stall: dict[str, float] | None = None,
    ) -> None:
        self.cell = sim_cell(cfg)
        self.tracker = str(cfg.sim.get("trackers", ["mediapipe_2d"])[0])
        self.seed = int(cfg.sim.get("seed", 0))
        self.people = int(cfg.sim.get("people", 1))
        self.speed = speed
        self._wall = wall
        self.stall = dict(stall or {})
        """Fault drills: ``CAMERA`` -> seconds after start at which it stops delivering;
        ``CAMERA@freeze`` -> from then on it repeats one frame's joints bit for bit (streams
        but does not see); ``CAMERA@blind`` -> from then on its depth is mostly empty."""
        self.queues = {c.name: FrameQueue(c.name, wakeup=wakeup) for c in self.cell.cameras}
        self._truth: deque[tuple[float, tuple[NDArray[np.float64], ...]]] = deque(maxlen=300)
        """(capture time, every person's true joints) of the latest frames."""
        self._stop = threading.Event()
        self._chunks: queue.Queue[SimRun | None] = queue.Queue(maxsize=2)
        """Rendered chunks for the delivery; ``None`` (put by :meth:`stop`) wakes it to end."""
        self.finished = threading.Event()
        """Never set: the simulated cell plays on until stopped."""
        self._thread = threading.Thread(target=self._run, name="sim-source", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        # A delivery waiting for the next chunk ends now, not at its wait's timeout (a
        # full queue does not keep it waiting).
        with contextlib.suppress(queue.Full):
            self._chunks.put_nowait(None)
        if self._thread.is_alive():
            self._thread.join(2.0)

    def note(self, frame: FusedFrame | None) -> str:
        """The fused wrists' error against the truth nearest the frame (cm): of the person
        whose true pelvis is nearest the fused one."""
        people = None if frame is None or not frame.valid else self.truth_near(frame.t)
        if frame is None or people is None:
            return ""
        pelvis = frame.joints[Joint.PELVIS]
        truth = min(people, key=lambda p: float(np.linalg.norm(p[Joint.PELVIS] - pelvis)))
        w = [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
        e = np.linalg.norm(frame.joints[w] - truth[w], axis=1) * 100
        vouched = frame.vouched()[w]
        side = [f"{e[k]:.1f}" if vouched[k] else "bounded" for k in range(2)]
        return f"wrist err (sim) L {side[0]} R {side[1]} cm"

    def truth_near(self, t: float) -> tuple[NDArray[np.float64], ...] | None:
        """Every person's true joints at the frame captured nearest ``t`` (None before any)."""
        best = None
        for tt, joints in reversed(self._truth):
            if best is None or abs(tt - t) < abs(best[0] - t):
                best = (tt, joints)
            if tt < t - 0.1:
                break
        return None if best is None else best[1]

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as e:  # reported by the daemon, which goes fail-safe
            self.error = e

    def _produce(self, chunks: queue.Queue[SimRun | None]) -> None:
        """Simulate chunk after chunk, ahead of the delivery (a full queue waits)."""
        try:
            cycle = 0
            while not self._stop.is_set():
                motion = dynamic_task(1, 1, seed=self.seed + cycle)
                n = motion.times.size
                others = [passer_by(k, n, self.seed + cycle) for k in range(1, self.people)]
                step = int(CHUNK_S * RATE_HZ)
                for i in range(0, n - step, step):
                    seed = self.seed * 1000 + cycle * 100 + i
                    part = motion.window(i, i + step)
                    run = simulate(
                        part,
                        self.cell,
                        [self.tracker],
                        ["improved"],
                        seed=seed,
                        others=[o.window(i, i + step) for o in others],
                        stop=self._stop.is_set,
                    )
                    while not self._stop.is_set():
                        try:
                            chunks.put(run[(self.tracker, "improved")], timeout=0.1)
                            break
                        except queue.Full:
                            continue
                    if self._stop.is_set():
                        return
                cycle += 1
        except BaseException as e:
            self.error = e

    def _loop(self) -> None:
        producer = threading.Thread(
            target=self._produce, args=(self._chunks,), name="sim-render", daemon=True
        )
        producer.start()
        # Not joined: the render thread (a daemon thread) ends at its next look at the stop
        # flag, one camera frame away; waiting here for it held a reload's source restart,
        # and with it the daemon's loop and its telegrams, for up to a second.
        self._deliver(self._chunks)

    def _deliver(self, chunks: queue.Queue[SimRun | None]) -> None:
        frozen: dict[str, Observation] = {}
        start: float | None = None
        sim_clock = 0.0
        while not self._stop.is_set():
            try:
                run = chunks.get(timeout=0.1)
            except queue.Empty:
                continue
            if run is None:
                return
            if start is None:
                start = self._wall()
            people = run.people_truth or [(t,) for t in run.truth]
            frames = zip(run.observations, people, run.arrival, strict=True)
            for obs, truth, arrival in frames:
                due = start + (sim_clock + arrival) / self.speed
                while not self._stop.is_set():
                    delay = due - self._wall()
                    if delay <= 0:
                        break
                    self._stop.wait(min(delay, 0.05))
                if self._stop.is_set():
                    return
                since = self._wall() - start
                stalled_at = self.stall.get(obs.camera)
                if stalled_at is not None and since >= stalled_at:
                    continue
                if since >= self.stall.get(f"{obs.camera}@freeze", np.inf):
                    obs = replace(frozen.setdefault(obs.camera, obs), t=obs.t)
                if since >= self.stall.get(f"{obs.camera}@blind", np.inf):
                    obs = replace(obs, depth_valid=0.05)
                t_wall = start + (sim_clock + obs.t) / self.speed
                self._truth.append((t_wall, truth))
                self.queues[obs.camera].put(replace(obs, t=t_wall))
            sim_clock += CHUNK_S
