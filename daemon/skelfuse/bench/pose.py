"""The pose benchmark: BlazePose latency on this CPU, tracking, one and two cameras.

On the real video ``../shared/data/video/person.avi`` (1280 x 720): per-frame latency of
detector + landmark (tracking reset every frame) and of tracked frames (median, p99), the
share of frames that needed the detector, frames per second for one camera and for two
cameras (one thread each, each camera its own copy of the video, in step), and resident
memory. Two cameras that lose the person at the same moment would both run the detector
at once: with ``stagger`` the detector runs for one camera at a time (a shared token),
the other keeps tracking its last region meanwhile; the per-camera worst frame time with
and without staggering is reported against the 100 ms staleness window.
"""

from __future__ import annotations

import itertools
import resource
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.bench._report import table, write_json
from skelfuse.errors import FatalError
from skelfuse.pose.blazepose import BlazePose
from skelfuse.pose.build import ROOT, models_dir
from skelfuse.pose.images import video_frames

VIDEO = ROOT.parent / "shared" / "data" / "video" / "person.avi"


def read_video(path: Path, limit: int | None = None) -> list[NDArray[np.uint8]]:
    """The first ``limit`` (all) frames of a video file as RGB uint8, held in memory."""
    frames = list(itertools.islice(video_frames(str(path), "pose benchmark"), limit))
    if not frames:
        raise FatalError(f"{path}: no frames could be read")
    return frames


def _stats(seconds: list[float]) -> dict[str, float]:
    a = np.asarray(seconds) * 1e3
    return {
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "n": int(a.size),
    }


def _two_cameras(
    frames: list[NDArray[np.uint8]], models: Path, stagger: bool, reacquire_every: int
) -> dict[str, Any]:
    """Two cameras in two threads, in step; both lose the person every ``reacquire_every``
    frames (tracking reset at the same moment)."""
    token = threading.Lock()
    cams = [BlazePose(models, threads=1) for _ in range(2)]
    times: list[list[float]] = [[], []]
    barrier = threading.Barrier(2)

    def run(i: int) -> None:
        bp = cams[i]
        for k, frame in enumerate(frames):
            barrier.wait()  # the two cameras' frames arrive together
            if k % reacquire_every == 0:
                bp.reset()
            t = time.perf_counter()
            if stagger and bp.region is None:
                if not token.acquire(blocking=False):
                    # the other camera is re-acquiring: skip this frame's detector and
                    # take the token on the next frame (one detector at a time)
                    times[i].append(time.perf_counter() - t)
                    continue
                try:
                    bp(frame)
                finally:
                    token.release()
            else:
                bp(frame)
            times[i].append(time.perf_counter() - t)

    start = time.perf_counter()
    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    wall = time.perf_counter() - start
    return {
        "per_camera": [_stats(t) for t in times],
        "frames_per_s_per_camera": len(frames) / wall,
        "detector_runs": [c.detector_runs for c in cams],
    }


def run(out_dir: Path, quick: bool = False, models: Path | None = None) -> dict[str, Any]:
    models = models or models_dir()
    if not VIDEO.is_file():
        raise FatalError(f"{VIDEO}: the real video is not there (../shared/data/video/)")
    frames = read_video(VIDEO, 60 if quick else None)
    sys.stderr.write(
        f"[pose] {len(frames)} frames of {VIDEO.name}, {frames[0].shape[1]}x{frames[0].shape[0]}\n"
    )
    one = BlazePose(models, threads=2)
    one(frames[0])  # warm-up
    full: list[float] = []
    for f in frames[: 30 if quick else 100]:
        one.reset()
        t = time.perf_counter()
        one(f)
        full.append(time.perf_counter() - t)
    sys.stderr.write("[pose] 1/4 detector + landmark timed\n")
    one.reset()
    one.detector_runs = 0
    tracked: list[float] = []
    runs = 2 if quick else 5
    start = time.perf_counter()
    for _ in range(runs):
        for f in frames:
            t = time.perf_counter()
            one(f)
            tracked.append(time.perf_counter() - t)
    wall = time.perf_counter() - start
    sys.stderr.write("[pose] 2/4 tracked frames timed\n")
    every = 30 if quick else 50
    naive = _two_cameras(frames * (1 if quick else 2), models, stagger=False, reacquire_every=every)
    sys.stderr.write("[pose] 3/4 two cameras, detector at once\n")
    staggered = _two_cameras(
        frames * (1 if quick else 2), models, stagger=True, reacquire_every=every
    )
    sys.stderr.write("[pose] 4/4 two cameras, detector staggered\n")
    data: dict[str, Any] = {
        "video": VIDEO.name,
        "frames": len(frames),
        "detector_plus_landmark": _stats(full),
        "tracked": _stats(tracked),
        "detector_share_when_tracking": one.detector_runs / max(len(tracked), 1),
        "one_camera_frames_per_s": len(tracked) / wall,
        "two_cameras_detector_at_once": naive,
        "two_cameras_staggered": staggered,
        "reacquire_every_frames": every,
        "peak_resident_memory_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "staleness_window_ms": 100.0,
    }
    rows = [
        ["detector + landmark (2 threads)", *_cells(data["detector_plus_landmark"])],
        ["tracked frame (2 threads)", *_cells(data["tracked"])],
    ]
    for label, key in (
        ("2 cameras, detector at once", "two_cameras_detector_at_once"),
        ("2 cameras, staggered", "two_cameras_staggered"),
    ):
        for i, st in enumerate(data[key]["per_camera"]):
            rows.append([f"{label}: camera {i + 1} (1 thread)", *_cells(st)])
    print(table(["per frame", "median ms", "p99 ms", "max ms", "n"], rows))
    print(
        f"\ndetector on {100 * data['detector_share_when_tracking']:.1f} % of tracked frames; "
        f"one camera {data['one_camera_frames_per_s']:.1f} frames/s; two cameras "
        f"{naive['frames_per_s_per_camera']:.1f} (at once) / "
        f"{staggered['frames_per_s_per_camera']:.1f} (staggered) frames/s each; "
        f"peak memory {data['peak_resident_memory_mb']:.0f} MB"
    )
    write_json(out_dir / "pose.json", data)
    print(f"wrote {out_dir / 'pose.json'}")
    return data


def _cells(st: dict[str, float]) -> list[str]:
    return [f"{st['median_ms']:.1f}", f"{st['p99_ms']:.1f}", f"{st['max_ms']:.1f}", str(st["n"])]
