"""The ``oak`` source: Luxonis OAK cameras over depthai 3.x, one pipeline per device.

Each device, chosen by its serial number (MXID), streams RGB, stereo depth aligned to RGB
and (with an NN archive configured) the on-camera pose network's output, synchronised on
the device into one message group. On the host: keypoints (the on-camera network's
tensor, or host inference on the RGB frame), lifted with the aligned depth
(:mod:`skelfuse.lifting`), capture time mapped from the host-synchronised device clock to
Unix time. Intrinsics come from the device's own calibration at the RGB size.

Every device runs in its own thread. A lost device (``X_LINK_ERROR``, unplug, a closed
queue) is closed and reopened with exponential back-off (0.5 s doubling to 10 s), its
state ``lost`` then ``reconnecting``; the other cameras and the daemon go on.
``DEPTHAI_TELEMETRY=0`` is set before depthai is imported.

The device pipeline (:func:`open_device`) cannot be built without a device; the host side
(:func:`observation_from_group`, the reconnect loop) is tested with depthai's own
message and queue classes carrying what a device sends.
"""

from __future__ import annotations

import datetime
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from skelfuse.config import CameraConfig, CellConfig
from skelfuse.errors import FatalError
from skelfuse.lifting import Intrinsics, LiftingParams, lift_landmarks
from skelfuse.logs import fields, worth_logging
from skelfuse.monitoring import CameraState
from skelfuse.observation import Observation, PersonView, people_observation
from skelfuse.pose.blazepose import DetectorTurn
from skelfuse.sources import FrameQueue, ThreadPerCamera

os.environ.setdefault("DEPTHAI_TELEMETRY", "0")
os.environ.setdefault("DEPTHAI_LEVEL", "error")
import depthai as dai

log = logging.getLogger("skelfuse.source.oak")

RGB_SIZE = (640, 400)
"""RGB (and aligned depth) size asked of the device: the stereo pair's aspect ratio."""
NN_INPUT = 256
"""The BlazePose landmark network's square input (the on-camera network)."""
BACKOFF_INITIAL_S, BACKOFF_MAX_S = 0.5, 10.0
GROUP_TIMEOUT = datetime.timedelta(milliseconds=500)


class HostPose(Protocol):
    """Host inference: BGR image -> per person found, BlazePose's 33 landmarks ``(33, 2)``
    px and ``(33,)`` visibility (empty when nobody is found)."""

    def __call__(
        self, bgr: NDArray[np.uint8]
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]: ...


class TurnTakenError(Exception):
    """This frame was not inferred (another camera holds the detector turn)."""


def host_blazepose(turn: DetectorTurn | None = None, max_people: int = 1) -> HostPose:
    """BlazePose on the host for an OAK camera without an on-camera network (BGR frames),
    up to ``max_people`` people; with ``turn``, one detector at a time across cameras (a
    skipped frame raises :class:`TurnTakenError`: it is not "nobody seen")."""
    from skelfuse.pose.blazepose import BlazePose
    from skelfuse.pose.build import models_dir

    model = BlazePose(models_dir(), max_people=max_people)
    turn = turn or DetectorTurn()

    def run(bgr: NDArray[np.uint8]) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        ran, poses = turn.run_people(model, np.ascontiguousarray(bgr[:, :, ::-1]))
        if not ran:
            raise TurnTakenError
        return [(pose.keypoints[:, :2], pose.keypoints[:, 2]) for pose in poses]

    return run


@dataclass
class DeviceStreams:
    """What an opened device gives the host."""

    groups: Any
    """A ``dai.MessageQueue`` of ``dai.MessageGroup`` with ``rgb``, ``depth`` and, with an
    on-camera network, ``nn``."""
    intrinsics: Intrinsics
    close: Callable[[], None]


def _sigmoid(x: NDArray[np.float64]) -> NDArray[np.float64]:
    out: NDArray[np.float64] = 1.0 / (1.0 + np.exp(-x))
    return out


def decode_landmark_tensor(
    nn: Any, width: int, height: int, input_size: int = NN_INPUT
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """The on-camera BlazePose landmark output -> (``(33, 2)`` px, ``(33,)`` visibility, presence).

    The network sees the whole RGB frame resized to ``input_size`` square; its first tensor
    holds 39 x (x, y, z, visibility logit, presence logit) in input pixels (33 body points
    and 6 helpers). A second tensor, if there, is the pose presence (a logit or a
    probability). Raises ValueError naming the layer when the tensor has the wrong size.
    """
    names = list(nn.getAllLayerNames())
    if not names:
        raise ValueError("NNData: no tensor (expected 39 x 5 landmark values)")
    raw = np.asarray(nn.getTensor(names[0]), dtype=np.float64).ravel()
    if raw.size < 39 * 5:
        raise ValueError(f"NNData layer {names[0]!r}: expected 195 values, got {raw.size}")
    lm = raw[: 39 * 5].reshape(39, 5)[:33]
    px = np.stack([lm[:, 0] * width / input_size, lm[:, 1] * height / input_size], axis=1)
    visibility = _sigmoid(lm[:, 3])
    presence = 1.0
    if len(names) > 1:
        p = float(np.asarray(nn.getTensor(names[1]), dtype=np.float64).ravel()[0])
        presence = p if 0.0 <= p <= 1.0 else float(_sigmoid(np.array([p]))[0])
    return px, visibility, presence


def device_time_to_unix(
    ts: datetime.timedelta,
    monotonic: Callable[[], float] = time.monotonic,
    wall: Callable[[], float] = time.time,
) -> float:
    """A frame's host-synchronised timestamp (depthai: the host's steady clock) -> Unix time."""
    return wall() - (monotonic() - ts.total_seconds())


def observation_from_group(
    camera: str,
    group: Any,
    intrinsics: Intrinsics,
    params: LiftingParams,
    pose: HostPose | None,
    min_visibility: float = 0.5,
    min_presence: float = 0.5,
    monotonic: Callable[[], float] = time.monotonic,
    wall: Callable[[], float] = time.time,
) -> Observation:
    """One synchronised device message group -> one observation (camera frame, metres).

    Keypoints from the group's ``nn`` tensor when present (one person: the single form;
    nobody found, every joint unseen: the camera streams, it sees no one), else from
    ``pose`` on the RGB image: every person it finds, in the people form.
    """
    rgb, depth = group["rgb"], group["depth"]
    depth_mm = np.asarray(depth.getFrame())
    if depth_mm.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"camera {camera}: depth frame {depth_mm.shape[1]}x{depth_mm.shape[0]}, expected "
            f"{intrinsics.width}x{intrinsics.height} (depth aligned to RGB)"
        )
    t = device_time_to_unix(rgb.getTimestamp(), monotonic, wall)
    depth_valid = float(np.count_nonzero(depth_mm)) / depth_mm.size  # 0 = no depth there
    nn = _group_get(group, "nn")
    if nn is None and pose is None:
        raise ValueError(f"camera {camera}: no on-camera network output and no host pose model")
    if nn is None:
        assert pose is not None
        people = [
            PersonView(*lift_landmarks(px, vis, depth_mm, intrinsics, params, min_visibility))
            for px, vis in pose(rgb.getCvFrame())
        ]
        return people_observation(t, camera, people, depth_valid)
    px, vis, presence = decode_landmark_tensor(nn, intrinsics.width, intrinsics.height)
    found = presence >= min_presence
    joints, confidence, step = lift_landmarks(
        px if found else None, vis if found else None, depth_mm, intrinsics, params, min_visibility
    )
    persons = int(found)  # the on-camera network is single-person
    return Observation(t, camera, joints, step, confidence, depth_valid, persons)


def _group_get(group: Any, name: str) -> Any:
    try:
        return group[name]
    except (KeyError, IndexError, RuntimeError):
        return None


def intrinsics_from_calibration(calib: Any, width: int, height: int) -> Intrinsics:
    """The RGB camera's pinhole intrinsics at ``width`` x ``height`` from the device EEPROM."""
    K = calib.getCameraIntrinsics(dai.CameraBoardSocket.CAM_A, width, height)
    return Intrinsics(width, height, K[0][0], K[1][1], K[0][2], K[1][2])


def open_device(cam: CameraConfig) -> DeviceStreams:  # pragma: no cover - needs a device
    """Build and start the device pipeline of one camera (depthai 3.x device API)."""
    info = next(
        (d for d in dai.Device.getAllAvailableDevices() if d.getDeviceId() == cam.serial), None
    )
    if info is None:
        raise RuntimeError(f"no OAK device with serial {cam.serial} is connected")
    device = dai.Device(info)
    p = dai.Pipeline(device)
    rgb_cam = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
    left = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
    right = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
    stereo = p.create(dai.node.StereoDepth).build(
        left.requestOutput(RGB_SIZE, fps=cam.rate_hz),
        right.requestOutput(RGB_SIZE, fps=cam.rate_hz),
        dai.node.StereoDepth.PresetMode.DEFAULT,
    )
    stereo.setDepthAlign(dai.CameraBoardSocket.CAM_A)
    rgb = rgb_cam.requestOutput(RGB_SIZE, dai.ImgFrame.Type.BGR888i, fps=cam.rate_hz)
    sync = p.create(dai.node.Sync)
    rgb.link(sync.inputs["rgb"])
    stereo.depth.link(sync.inputs["depth"])
    if cam.nn_archive is not None:
        # The whole frame stretched to the network input (decode_landmark_tensor assumes it).
        # (depthai's stubs lack the build(Camera, archive, fps, resizeMode) overload)
        archive = dai.NNArchive(cam.nn_archive)
        build: Any = p.create(dai.node.NeuralNetwork).build
        nn = build(rgb_cam, archive, fps=cam.rate_hz, resizeMode=dai.ImgResizeMode.STRETCH)
        nn.out.link(sync.inputs["nn"])
    groups = sync.out.createOutputQueue(maxSize=4, blocking=False)
    intr = intrinsics_from_calibration(device.readCalibration(), *RGB_SIZE)
    p.start()

    def close() -> None:
        p.stop()
        device.close()

    return DeviceStreams(groups, intr, close)


class OakSource(ThreadPerCamera):
    """The configured OAK cameras, one thread each, reopening lost devices."""

    def __init__(
        self,
        cfg: CellConfig,
        wakeup: threading.Event | None = None,
        opener: Callable[[CameraConfig], DeviceStreams] = open_device,
        pose_factory: Callable[[], HostPose] | None = None,
        backoff_s: tuple[float, float] = (BACKOFF_INITIAL_S, BACKOFF_MAX_S),
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.cameras = [c for c in cfg.cameras if c.source == "oak"]
        self._wall = wall
        """The daemon's clock (SteadyWall): device times are mapped onto it."""
        host = [c.name for c in self.cameras if c.nn_archive is None]
        self.turn = DetectorTurn()  # shared: one detector run at a time across cameras
        most = cfg.fusion.max_people + 1  # one more than followed: too many can be seen
        factory = pose_factory or (lambda: host_blazepose(self.turn, most))
        try:  # one model per camera: each tracks its own person
            self._poses: dict[str, HostPose | None] = {
                c.name: factory() if c.nn_archive is None else None for c in self.cameras
            }
        except FileNotFoundError as e:
            raise FatalError(f"cameras {', '.join(host)}: the host pose model: {e}") from None
        self.queues = {c.name: FrameQueue(c.name, wakeup=wakeup) for c in self.cameras}
        self._opener, self._backoff = opener, backoff_s
        self.params = LiftingParams()
        self._states = dict.fromkeys(self.queues, CameraState.RECONNECTING)
        self.reopened = dict.fromkeys(self.queues, 0)
        """Times each device was reopened after a loss."""
        self.bad_frames = dict.fromkeys(self.queues, 0)
        self.finished = threading.Event()
        """Never set: a lost camera is reopened."""
        self.error: BaseException | None = None
        self._spawn(self.cameras, "oak")

    def link_states(self) -> dict[str, CameraState]:
        return {n: s for n, s in self._states.items() if s != CameraState.STREAMING}

    def describe(self) -> dict[str, Any]:
        return {"reopened": dict(self.reopened), "bad_frames": dict(self.bad_frames)}

    def _set_state(self, cam: CameraConfig, state: CameraState, why: str = "") -> None:
        if self._states[cam.name] != state:
            self._states[cam.name] = state
            level = logging.INFO if state == CameraState.STREAMING else logging.WARNING
            log.log(
                level,
                "camera %s (OAK %s): %s%s",
                cam.name,
                cam.serial,
                state,
                f": {why}" if why else "",
                extra=fields(camera=cam.name),
            )

    def _run(self, cam: CameraConfig) -> None:
        delay = self._backoff[0]
        first = True
        while not self._stop.is_set():
            try:
                streams = self._opener(cam)
            except Exception as e:  # no device (yet): try again later
                self._set_state(cam, CameraState.RECONNECTING, f"{type(e).__name__}: {e}")
                self._stop.wait(delay)
                delay = min(2.0 * delay, self._backoff[1])
                continue
            if not first:
                self.reopened[cam.name] += 1
            first = False
            self._set_state(cam, CameraState.STREAMING)
            try:
                self._stream(cam, streams)
                delay = self._backoff[0]
            except Exception as e:  # X_LINK_ERROR, unplug, closed queue: reopen
                self._set_state(cam, CameraState.LOST, f"{type(e).__name__}: {e}")
                self._stop.wait(delay)
                delay = min(2.0 * delay, self._backoff[1])
            finally:
                try:
                    streams.close()
                except Exception as e:
                    log.debug("camera %s: close: %s", cam.name, e)

    def _stream(self, cam: CameraConfig, streams: DeviceStreams) -> None:
        queue = self.queues[cam.name]
        while not self._stop.is_set():
            group = streams.groups.get(GROUP_TIMEOUT)
            if group is None:
                continue  # nothing yet: the daemon's staleness check judges the silence
            try:
                obs = observation_from_group(
                    cam.name,
                    group,
                    streams.intrinsics,
                    self.params,
                    self._poses[cam.name],
                    wall=self._wall,
                )
            except TurnTakenError:
                continue  # counted in self.turn.skipped; the next frame takes the turn
            except ValueError as e:  # one bad frame is logged and counted, never used
                self.bad_frames[cam.name] = n = self.bad_frames[cam.name] + 1
                if worth_logging(n):
                    log.warning("%s (%d so far)", e, n, extra=fields(camera=cam.name))
                continue
            queue.put(obs)
