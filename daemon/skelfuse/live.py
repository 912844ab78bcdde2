"""``skelfuse live`` (``make run`` until the daemon exists): the simulated cell played
through the fusion core in real time, with a live status line."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from skelfuse.config import load_config
from skelfuse.fusion.fuser import EXTRAPOLATED, Fuser
from skelfuse.sim.cell import SimCamera, SimCell, simulate
from skelfuse.sim.tasks import dynamic_task
from skelfuse.skeleton import Joint, Link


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
    start = time.monotonic()
    played = 0.0
    cycle = 0
    tty = sys.stdout.isatty()
    while seconds <= 0 or played < seconds:
        motion = dynamic_task(1, 1, seed=cycle)
        run = simulate(motion, cell, [tracker], ["improved"], seed=cycle)[(tracker, "improved")]
        t0 = run.observations[0].t
        frames = 0
        last_line = 0.0
        wall0 = time.monotonic()
        for obs, truth, arrival in zip(run.observations, run.truth, run.arrival, strict=True):
            due = wall0 + (arrival - t0) / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            frame = fuser.push(obs)
            frames += 1
            now = time.monotonic()
            if now - last_line >= 0.5:
                rate = frames / max(now - wall0, 1e-9)
                if frame.valid:
                    err = np.linalg.norm(frame.joints[[Joint.LEFT_WRIST, Joint.RIGHT_WRIST]]
                                         - truth[[Joint.LEFT_WRIST, Joint.RIGHT_WRIST]], axis=1)  # fmt: skip
                    used = {lk.key: frame.sources[lk] for lk in (Link.LEFT_FOREARM, Link.RIGHT_FOREARM, Link.SPINE)}
                    extrap = sum(s == EXTRAPOLATED for s in frame.sources)
                    status = (f"valid  wrist err L {100 * err[0]:5.1f} cm R {100 * err[1]:5.1f} cm  "
                              f"links from {used}  extrapolated {extrap}/8")  # fmt: skip
                else:
                    prog = fuser.capture_progress()
                    status = "NOT VALID (capturing link lengths: " + ", ".join(
                        f"{k} {n} frames" for k, (n, _) in prog.items()) + ")"  # fmt: skip
                line = f"t={obs.t - t0:6.1f} s  {rate:5.1f} obs/s  {status}"
                print(("\r" + line[:150].ljust(150)) if tty else line, end="" if tty else "\n", flush=True)
                last_line = now
            played = (time.monotonic() - start) * speed
            if 0 < seconds <= played:
                break
        cycle += 1
    if tty:
        print()
