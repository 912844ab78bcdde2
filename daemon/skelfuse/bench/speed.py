"""The speed benchmark: time per fused frame (2 and 8 cameras) and ``skelfuse fuse`` rate.

Observations come from the simulated cell, so every gate and filter does real work.
Figures are medians and percentiles over many frames; the JSON keeps the raw summary.
"""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Any

import numpy as np

from skelfuse.bench._report import Progress, table, write_json
from skelfuse.config import CameraConfig, CellConfig
from skelfuse.fusion.fuser import CameraModel, Fuser
from skelfuse.fusion.params import MODES, preset
from skelfuse.observation import Observation, observation_to_json
from skelfuse.offline import fuse_stream
from skelfuse.sim import tasks
from skelfuse.sim.cell import SimCell, default_cameras, simulate


def _observations(cameras: int, seconds: float) -> tuple[list[CameraModel], list[Observation]]:
    cell = SimCell(cameras=tuple(default_cameras(cameras)))
    motion = tasks.dynamic_task(1, 1)
    motion = motion.window(0, int(seconds * tasks.RATE_HZ))
    run = simulate(motion, cell, ["mediapipe_2d"], ["improved"])[("mediapipe_2d", "improved")]
    return [CameraModel(c.name, c.to_world) for c in cell.cameras], run.observations


def time_push(
    cams: list[CameraModel], obs: list[Observation], mode: str, repeats: int
) -> dict[str, float]:
    """Per-observation fusion time (one fused frame each), microseconds."""
    samples = []
    for _ in range(repeats):
        fuser = Fuser(cams, preset("paper" if mode == "paper" else "improved"))
        clock = time.perf_counter_ns
        for o in obs:
            t0 = clock()
            fuser.push(o)
            samples.append(clock() - t0)
    a = np.array(samples[len(samples) // 10 :]) / 1000.0  # skip start-up (length capture)
    return {
        "median_us": float(np.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "mean_us": float(a.mean()),
        "frames": int(a.size),
    }


def run(out_dir: Path, quick: bool = False) -> dict[str, Any]:
    seconds = 8.0 if quick else 30.0
    progress = Progress("speed", 3)
    results: dict[str, Any] = {}
    cams2, obs2 = _observations(2, seconds)
    for mode in MODES:
        results[f"push_2cam_{mode}"] = time_push(cams2, obs2, mode, 1 if quick else 3)
    progress.step("2 cameras")
    cams8, obs8 = _observations(8, seconds / 2)
    for mode in MODES:
        results[f"push_8cam_{mode}"] = time_push(cams8, obs8, mode, 1)
    progress.step("8 cameras")
    text = "".join(observation_to_json(o) + "\n" for o in obs2)
    cfg = CellConfig(
        "bench", tuple(CameraConfig(c.name, c.to_world) for c in cams2), preset("improved")
    )
    rates = []
    for mode in MODES:
        for _ in range(1 if quick else 3):
            sink = io.StringIO()
            stats = fuse_stream(cfg, io.StringIO(text), sink, "bench", mode)
            rates.append((mode, stats.frames_per_second))
    for mode in MODES:
        results[f"fuse_file_{mode}"] = {
            "frames_per_s_median": float(np.median([r for m, r in rates if m == mode])),
            "lines": len(obs2),
        }
    progress.step("skelfuse fuse")
    rows = [
        [k, f"{v['median_us']:.0f}", f"{v['p99_us']:.0f}", v["frames"]]
        for k, v in results.items()
        if "median_us" in v
    ]
    print(table(["fused frame", "median (us)", "p99 (us)", "frames"], rows))
    fuse_rows = [
        [k, f"{v['frames_per_s_median']:.0f}"]
        for k, v in results.items()
        if "frames_per_s_median" in v
    ]
    print(table(["skelfuse fuse", "frames/s (median)"], fuse_rows))
    write_json(out_dir / "speed.json", results)
    print(f"\nwrote {out_dir / 'speed.json'}")
    return results
