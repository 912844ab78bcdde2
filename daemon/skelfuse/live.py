"""``skelfuse live`` (``make run`` until the daemon exists): the simulated cell played
through the fusion core in real time, with a live status line."""

from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from skelfuse.config import load_config
from skelfuse.fusion.fuser import Fuser
from skelfuse.observation import FusedFrame
from skelfuse.sim.cell import SimCamera, SimCell, SimRun, simulate
from skelfuse.sim.tasks import RATE_HZ, dynamic_task
from skelfuse.skeleton import Joint, Link

CHUNK_S = 4.0
"""Seconds of motion simulated at a time, ahead of the playback."""


def play(config_path: Path, seconds: float, speed: float) -> None:
    """Simulate the configured cell (dynamic task) and fuse it at ``speed`` x real time."""
    cfg = load_config(config_path)
    cams = tuple(
        SimCamera(c.name, c.to_world, phase_s=0.007 * i) if c.intrinsics is None
        else SimCamera(c.name, c.to_world, c.intrinsics, phase_s=0.007 * i)
        for i, c in enumerate(cfg.cameras)
    )  # fmt: skip
    cell = SimCell(cameras=cams)
    tracker = str(cfg.sim.get("trackers", ["mediapipe_2d"])[0])
    fuser = Fuser(cfg.camera_models(), cfg.fusion)
    print(f"skelfuse live: cell {cfg.name!r}, cameras {', '.join(c.name for c in cams)}, "
          f"tracker {tracker}, mode {cfg.fusion.mode}; Ctrl-C stops", file=sys.stderr)  # fmt: skip
    chunks: queue.Queue[SimRun | None] = queue.Queue(maxsize=2)
    stop = threading.Event()

    def produce() -> None:
        """Simulate the dynamic task chunk by chunk, ahead of the playback."""
        cycle = 0
        clock = 0.0
        while not stop.is_set():
            motion = dynamic_task(1, 1, seed=cycle)
            step = int(CHUNK_S * RATE_HZ)
            for i in range(0, motion.times.size - step, step):
                part = motion.window(i, i + step)
                run = simulate(part, cell, [tracker], ["improved"], seed=cycle * 1000 + i)
                shifted = _shift(run[(tracker, "improved")], clock)
                clock += CHUNK_S
                while not stop.is_set():
                    try:
                        chunks.put(shifted, timeout=0.2)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            cycle += 1

    producer = threading.Thread(target=produce, name="sim", daemon=True)
    producer.start()
    tty = sys.stdout.isatty()
    frames = 0
    last_line = 0.0
    wall0: float | None = None
    t0 = 0.0
    try:
        while True:
            run = chunks.get()
            if run is None:
                break
            for obs, truth, arrival in zip(run.observations, run.truth, run.arrival, strict=True):
                if wall0 is None:
                    wall0, t0 = time.monotonic(), arrival
                delay = wall0 + (arrival - t0) / speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                frame = fuser.push(obs)
                frames += 1
                now = time.monotonic()
                if now - last_line >= 0.5:
                    line = _status(fuser, frame, truth, obs.t - t0, frames / max(now - wall0, 1e-9))
                    print(("\r" + line[:150].ljust(150)) if tty else line,
                          end="" if tty else "\n", flush=True)  # fmt: skip
                    last_line = now
                if seconds > 0 and (now - wall0) * speed >= seconds:
                    return
    finally:
        stop.set()
        if tty:
            print()


def _shift(run: SimRun, offset: float) -> SimRun:
    """The run with every time moved by ``offset`` (chunks follow each other on one clock)."""
    out = SimRun(run.tracker, run.lifting)
    out.observations = [replace(o, t=o.t + offset) for o in run.observations]
    out.arrival = [a + offset for a in run.arrival]
    out.truth, out.sample = run.truth, run.sample
    return out


def _status(
    fuser: Fuser, frame: FusedFrame, truth: NDArray[np.float64], t: float, rate: float
) -> str:
    """One status line: rate, validity, wrist error against truth, cameras in use per link."""
    if frame.valid:
        wrists = [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
        err = np.linalg.norm(frame.joints[wrists] - truth[wrists], axis=1)
        used = " ".join(f"{lk.key}={frame.sources[lk]}" for lk in Link)
        status = (
            f"valid  wrist err L {100 * err[0]:5.1f} cm R {100 * err[1]:5.1f} cm  links: {used}"
        )
    else:
        prog = fuser.capture_progress()
        status = "NOT VALID (capturing link lengths: " + ", ".join(
            f"{k} {n} frames" for k, (n, _) in prog.items()) + ")"  # fmt: skip
    return f"t={t:6.1f} s  {rate:5.1f} obs/s  {status}"
