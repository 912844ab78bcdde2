"""The OAK source's host side with depthai's own classes (ImgFrame, NNData, MessageGroup,
MessageQueue, CalibrationHandler) carrying what a device sends; only the device is absent."""

from __future__ import annotations

import datetime
import threading
import time
from pathlib import Path

import depthai as dai
import numpy as np
import pytest

from skelfuse.config import parse_config
from skelfuse.lifting import JOINT_SURFACE_DEPTH_M, Intrinsics, LiftingParams
from skelfuse.skeleton import BLAZEPOSE_INDEX, Joint
from skelfuse.sources.oak import (
    DeviceStreams,
    OakSource,
    decode_landmark_tensor,
    intrinsics_from_calibration,
    observation_from_group,
)

W, H = 640, 400
INTR = Intrinsics(W, H, 450.0, 450.0, 319.5, 199.5)
WRIST_PX = (400.0, 220.0)


def _landmarks(presence_logit: float = 5.0, visible: float = 6.0) -> dai.NNData:
    """A landmark tensor as the on-camera BlazePose network gives it (256 x 256 input)."""
    lm = np.zeros((39, 5), np.float32)
    rng = np.random.default_rng(0)
    lm[:, 0] = rng.uniform(60, 200, 39)
    lm[:, 1] = rng.uniform(60, 200, 39)
    lm[:, 3] = visible
    lm[BLAZEPOSE_INDEX[Joint.LEFT_WRIST], :2] = (WRIST_PX[0] * 256 / W, WRIST_PX[1] * 256 / H)
    lm[BLAZEPOSE_INDEX[Joint.RIGHT_ELBOW], 3] = -6.0  # not visible
    nn = dai.NNData()
    nn.addTensor("Identity", lm.reshape(1, 195))
    nn.addTensor("Identity_1", np.array([[presence_logit]], np.float32))
    return nn


def _group(
    age_s: float = 0.03,
    depth_shape: tuple[int, int] = (H, W),
    now: float | None = None,
    **nn_args: float,
):
    ts = datetime.timedelta(seconds=(time.monotonic() if now is None else now) - age_s)
    rgb = dai.ImgFrame()
    rgb.setCvFrame(np.zeros((H, W, 3), np.uint8), dai.ImgFrame.Type.BGR888i)
    rgb.setTimestamp(ts)
    depth = dai.ImgFrame()
    depth.setType(dai.ImgFrame.Type.RAW16)
    depth.setWidth(depth_shape[1])
    depth.setHeight(depth_shape[0])
    depth.setFrame(np.full(depth_shape, 2000, np.uint16))  # a wall 2 m away
    depth.setTimestamp(ts)
    g = dai.MessageGroup()
    g["rgb"], g["depth"], g["nn"] = rgb, depth, _landmarks(**nn_args)
    return g


def test_a_device_message_group_becomes_an_observation():
    # injected clocks: host monotonic 500 s, wall 1.8e9 s; the frame was taken 30 ms ago
    obs = observation_from_group(
        "left",
        _group(now=500.0),
        INTR,
        LiftingParams(),
        None,
        monotonic=lambda: 500.0,
        wall=lambda: 1.8e9,
    )
    assert obs.camera == "left"
    assert obs.t == pytest.approx(1.8e9 - 0.03, abs=1e-6)  # device time -> Unix time
    u, v = WRIST_PX
    z = 2.0
    expect = np.array([(u - INTR.cx) / INTR.fx * z, (v - INTR.cy) / INTR.fy * z, z])
    expect *= 1 + JOINT_SURFACE_DEPTH_M[Joint.LEFT_WRIST] / np.linalg.norm(expect)
    np.testing.assert_allclose(obs.joints[Joint.LEFT_WRIST], expect, atol=0.01)
    assert np.isnan(obs.joints[Joint.RIGHT_ELBOW]).all()  # below the visibility threshold
    assert obs.confidence is not None
    assert obs.confidence[Joint.RIGHT_ELBOW] < 0.01 < 0.99 < obs.confidence[Joint.LEFT_WRIST]
    assert np.isfinite(obs.joints[Joint.PELVIS]).all()  # derived from the lifted hips
    assert obs.depth_step == pytest.approx(0.0)  # a flat wall: no step
    assert obs.depth_valid == 1.0  # every pixel has a depth
    assert obs.persons == 1


def test_nobody_found_is_an_observation_with_every_joint_unseen():
    obs = observation_from_group("left", _group(presence_logit=-5.0), INTR, LiftingParams(), None)
    assert np.isnan(obs.joints).all()


def test_bad_device_frames_are_named():
    with pytest.raises(ValueError, match=r"camera left: depth frame 320x200, expected 640x400"):
        observation_from_group("left", _group(depth_shape=(200, 320)), INTR, LiftingParams(), None)
    nn = dai.NNData()
    nn.addTensor("out", np.zeros((1, 12), np.float32))
    with pytest.raises(ValueError, match=r"layer 'out': expected 195 values, got 12"):
        decode_landmark_tensor(nn, W, H)


def test_intrinsics_come_from_the_device_calibration():
    calib = dai.CalibrationHandler()
    K = [[900.0, 0.0, 640.0], [0.0, 900.0, 400.0], [0.0, 0.0, 1.0]]
    calib.setCameraIntrinsics(dai.CameraBoardSocket.CAM_A, K, 1280, 800)
    intr = intrinsics_from_calibration(calib, W, H)
    assert (intr.width, intr.height) == (W, H)
    assert intr.fx == pytest.approx(450.0, rel=1e-3)
    assert intr.cx == pytest.approx(320.0, abs=1.0)


def _cfg(tmp_path: Path, nn_archive: bool = True):
    archive = tmp_path / "pose.tar.xz"
    archive.write_bytes(b"archive")
    cam = {
        "name": "left",
        "source": "oak",
        "serial": "14442C10D13EABCE00",
        "to_world": np.eye(4).tolist(),
    }
    if nn_archive:
        cam["nn_archive"] = str(archive)
    return parse_config({"cameras": [cam]}, "test")


def test_a_lost_device_is_reopened_with_backoff_while_frames_go_on(tmp_path: Path):
    queues: list[dai.MessageQueue] = []
    calls = []

    def opener(cam):
        calls.append(time.monotonic())
        if len(calls) <= 2:
            raise RuntimeError("X_LINK_DEVICE_NOT_FOUND")
        q = dai.MessageQueue("groups", 4, False)
        queues.append(q)
        return DeviceStreams(q, INTR, q.close)

    wake = threading.Event()
    src = OakSource(_cfg(tmp_path), wake, opener=opener, backoff_s=(0.02, 0.1))
    src.start()
    try:
        deadline = time.monotonic() + 5
        while (not queues or src.link_states()) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert src.link_states() == {}  # open: judged by its frames from now on
        queues[0].send(_group())
        while not src.queues["left"].size() and time.monotonic() < deadline:
            time.sleep(0.01)
        ((_, obs),) = src.queues["left"].drain()
        assert np.isfinite(obs.joints[Joint.LEFT_WRIST]).all()
        queues[0].close()  # the device is gone (depthai raises QueueException)
        while len(queues) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(queues) == 2, "reopened"
        assert src.reopened["left"] == 1
        queues[1].send(_group())
        while not src.queues["left"].size() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert src.queues["left"].size() == 1
    finally:
        src.stop()
    assert calls[1] - calls[0] >= 0.015  # back-off between tries
    assert calls[2] - calls[1] >= 2 * 0.015


def test_an_oak_camera_without_a_network_runs_blazepose_on_the_host(tmp_path: Path):
    from skelfuse.pose.images import read_rgb

    photo = (
        Path(__file__).resolve().parents[3]
        / "shared/data/photos/coco/COCO_val2014_000000000474.jpg"
    )
    if not photo.is_file():
        pytest.skip(f"real photos not present at {photo}")
    src = OakSource(_cfg(tmp_path, nn_archive=False), threading.Event())
    rgb = np.zeros((H, W, 3), np.uint8)
    img = read_rgb(photo)[50:450, :333]  # 400 rows: the boy, on the left of a 640 x 400 frame
    rgb[:, : img.shape[1]] = img
    g = _group()
    frame = dai.ImgFrame()
    frame.setCvFrame(np.ascontiguousarray(rgb[:, :, ::-1]), dai.ImgFrame.Type.BGR888i)  # BGR
    frame.setTimestamp(g["depth"].getTimestamp())
    g2 = dai.MessageGroup()
    g2["rgb"], g2["depth"] = frame, g["depth"]
    obs = observation_from_group("left", g2, INTR, LiftingParams(), src._poses["left"])
    assert obs.persons == 1
    assert np.isfinite(obs.joints[Joint.LEFT_SHOULDER]).all()  # seen and lifted with depth
    assert obs.joints[Joint.LEFT_SHOULDER][2] == pytest.approx(2.0, abs=0.1)
