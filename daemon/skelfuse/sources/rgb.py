"""The ``video`` and ``frames`` sources: RGB only, BlazePose on the host, for trying the
model (a video file or a V4L2 webcam) and for tests (image files). **Never a safety
source**: without depth the person is placed by the model's own metric landmarks at a
configured distance (``distance_m``), so the daemon says UNKNOWN while any camera of
this kind is configured (the skeletons still go to Zenoh).

Each camera runs in its own thread: read a frame, run the pose model (tracking across
frames), place its world landmarks, hand the observation over. One detector runs at a
time across cameras (:class:`DetectorTurn`): a camera that must find the person again
while another one is doing so skips that frame rather than delay both past the
staleness window.
"""

from __future__ import annotations

import glob
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.config import CameraConfig, CellConfig
from skelfuse.errors import FatalError
from skelfuse.lifting import Intrinsics
from skelfuse.logs import fields
from skelfuse.observation import PersonView, people_observation
from skelfuse.pose.blazepose import BlazePose, DetectorTurn, Pose
from skelfuse.pose.images import read_rgb, video_frames
from skelfuse.safety.chain import NOT_A_SAFETY_SOURCE
from skelfuse.skeleton import N_JOINTS, TRACKED_JOINTS, derive_joints, from_blazepose
from skelfuse.sources import FrameQueue, ThreadPerCamera

log = logging.getLogger("skelfuse.source.rgb")


def default_intrinsics(width: int, height: int, hfov_deg: float = 60.0) -> Intrinsics:
    """A webcam-like pinhole where the config gives none (60 degrees across)."""
    f = width / (2.0 * math.tan(math.radians(hfov_deg) / 2.0))
    return Intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def place_pose(
    pose: Pose, intr: Intrinsics, distance_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The model's metric landmarks (hip-centred) placed with the hip midpoint at
    ``distance_m`` along its pixel's ray: camera-frame joints ``(J, 3)`` and confidences."""
    kp = pose.keypoints
    hip_px = 0.5 * (kp[23, :2] + kp[24, :2])
    ray = intr.rays(hip_px[:1], hip_px[1:2])[0]
    anchor = ray / ray[2] * distance_m
    joints = from_blazepose(pose.world + anchor)
    conf = np.full(N_JOINTS, np.nan)
    vis = from_blazepose(kp[:, 2:3])[:, 0]
    tracked = list(TRACKED_JOINTS)
    conf[tracked] = vis[tracked]
    return derive_joints(joints, copy=False), conf


def _frames_of(cam: CameraConfig) -> Iterator[NDArray[np.uint8]]:
    """RGB frames of a camera's video (file or device) or image files."""
    if cam.source == "frames":
        return (read_rgb(Path(p)) for p in sorted(glob.glob(cam.frames or "")))
    return video_frames(cam.video or "", f"camera {cam.name}")


class RgbSource(ThreadPerCamera):
    """The configured ``video`` and ``frames`` cameras."""

    def __init__(
        self,
        cfg: CellConfig,
        wakeup: threading.Event | None = None,
        speed: float = 1.0,
        models: Path | None = None,
        model_factory: Callable[[], BlazePose] | None = None,
        wall: Callable[[], float] = time.time,
    ) -> None:
        from skelfuse.pose.build import models_dir

        self.cameras = [c for c in cfg.cameras if c.source in ("video", "frames")]
        self.queues = {c.name: FrameQueue(c.name, wakeup=wakeup) for c in self.cameras}
        folder = models or models_dir()
        try:
            most = cfg.fusion.max_people + 1  # one more than followed: too many can be seen
            self._models = {
                c.name: (model_factory or (lambda: BlazePose(folder, max_people=most)))()
                for c in self.cameras
            }
        except FileNotFoundError as e:
            raise FatalError(f"{e} (the video/frames source runs the host pose model)") from None
        self.turn = DetectorTurn()
        self.speed, self._wall = speed, wall
        self.finished = threading.Event()
        self.error: BaseException | None = None
        self._done = 0
        self._lock = threading.Lock()
        self._spawn(self.cameras, "rgb")

    def describe(self) -> dict[str, Any]:
        return {
            "detector_runs": {n: m.detector_runs for n, m in self._models.items()},
            "frames": {n: m.frames for n, m in self._models.items()},
            "detector_turns_skipped": self.turn.skipped,
            "safety": NOT_A_SAFETY_SOURCE,
        }

    def _run(self, cam: CameraConfig) -> None:
        model = self._models[cam.name]
        period = 1.0 / (cam.rate_hz * self.speed)
        try:
            next_t = self._wall()
            for image in _frames_of(cam):
                if self._stop.is_set():
                    return
                t = self._wall()
                intr = cam.intrinsics or default_intrinsics(image.shape[1], image.shape[0])
                ran, poses = self.turn.run_people(model, image)
                if ran:
                    people = [PersonView(*place_pose(pose, intr, cam.distance_m)) for pose in poses]
                    self.queues[cam.name].put(people_observation(t, cam.name, people))
                next_t += period
                self._stop.wait(max(0.0, next_t - self._wall()))
            log.info("camera %s: end of its frames", cam.name, extra=fields(camera=cam.name))
        except BaseException as e:  # reported by the daemon, which goes fail-safe
            self.error = e
        finally:
            with self._lock:
                self._done += 1
                if self._done == len(self.cameras):
                    self.finished.set()
