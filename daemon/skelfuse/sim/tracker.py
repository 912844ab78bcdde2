"""Error models of the paper's three tracker modes (Sec. 2.1), seeded.

Every mode sees the true joints through the camera: 2D jitter, joints the robot hides
are reported just beside the occluder or on it (the failure the paper describes, Fig.
8c), occasional drop-outs and (bottom-up) left/right swaps. ``mediapipe_3d`` also gives
the model's own hip-centred metric landmarks, with their own error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.lifting import Intrinsics
from skelfuse.sim.raycast import RayCastDepth
from skelfuse.skeleton import MIRROR_JOINT, N_JOINTS, TRACKED_JOINTS, Joint

F64 = NDArray[np.float64]

_TRACKED = np.array(TRACKED_JOINTS, dtype=np.intp)
_SWAP = np.array([MIRROR_JOINT.get(Joint(j), Joint(j)) for j in range(N_JOINTS)], dtype=np.intp)


@dataclass(frozen=True, slots=True)
class TrackerModel:
    """How one tracker mode errs."""

    name: str
    frame_divisor: int
    """Runs on every n-th camera frame (1 = 30 Hz, 2 = 15 Hz for a 30 Hz camera)."""
    latency_s: float
    """Capture to observation delivered."""
    pixel_sigma: float
    """2D keypoint jitter, pixels (per axis)."""
    dropout: float
    """Chance a visible joint is not reported."""
    occluded_dropout: float
    """Chance a hidden joint is not reported."""
    beside_fraction: float
    """Chance a reported hidden joint is put just beside the occluder (else on it)."""
    swap: float = 0.0
    """Chance per frame that left and right are exchanged."""
    frame_loss: float = 0.0
    """Chance per frame that no person is detected at all (top-down trackers such as
    MediaPipe report every landmark of a detected person, hidden ones included)."""
    model3d: bool = False
    """Also report the model's metric hip-centred landmarks (MediaPipe 3D)."""
    landmark_sigma_m: float = 0.0
    occluded_landmark_sigma_m: float = 0.0


TRACKERS: dict[str, TrackerModel] = {
    "mediapipe_2d": TrackerModel("mediapipe_2d", 1, 0.035, 2.5, 0.0, 0.0, 0.6, frame_loss=0.02),
    "mediapipe_3d": TrackerModel(
        "mediapipe_3d",
        1,
        0.035,
        2.5,
        0.0,
        0.0,
        0.6,
        frame_loss=0.02,
        model3d=True,
        landmark_sigma_m=0.025,
        occluded_landmark_sigma_m=0.07,
    ),
    "openpose": TrackerModel("openpose", 2, 0.070, 3.5, 0.03, 0.2, 0.7, swap=0.02),
}
"""The paper's modes: MediaPipe 2D + depth, MediaPipe 3D, OpenPose (bottom-up, ~15-18 Hz)."""


@dataclass(frozen=True, slots=True)
class TrackerOutput:
    """What a tracker reports for one frame."""

    pixels: F64
    """``(J, 2)`` keypoints, NaN where not reported (only the tracked joints are ever set)."""
    confidence: F64
    """``(J,)`` 0..1, NaN where not reported."""
    landmarks: F64 | None
    """``(J, 3)`` hip-centred metric landmarks in camera axes (model-3D modes), NaN = none."""
    hip_mid_pixel: F64 | None
    """Pixel where the model-3D skeleton is anchored (midpoint of the hip keypoints)."""


def hidden_joints(
    joints_cam: F64, view: RayCastDepth, intrinsics: Intrinsics, radius: F64
) -> tuple[F64, NDArray[np.bool_], NDArray[np.bool_]]:
    """True pixels, in-image mask and occluded mask of the tracked joints."""
    px = intrinsics.project(joints_cam[_TRACKED])
    inside = (
        (joints_cam[_TRACKED, 2] > 0.1)
        & (px[:, 0] >= 0)
        & (px[:, 0] < intrinsics.width)
        & (px[:, 1] >= 0)
        & (px[:, 1] < intrinsics.height)
    )
    z_hit, _ = view.true_depth(px[:, 0], px[:, 1])
    # Hidden: the first surface on the ray lies well in front of this limb's own surface.
    occluded = z_hit < joints_cam[_TRACKED, 2] - radius[_TRACKED] - 0.04
    return px, inside, occluded


def observe(
    model: TrackerModel,
    joints_world: F64,
    to_world: F64,
    view: RayCastDepth,
    intrinsics: Intrinsics,
    radius: F64,
    rng: np.random.Generator,
) -> TrackerOutput:
    """One frame of a tracker mode from the true joints and the depth view."""
    R, p = to_world[:3, :3], to_world[:3, 3]
    cam = (joints_world - p) @ R
    px_true, inside, occluded = hidden_joints(cam, view, intrinsics, radius)
    n = _TRACKED.size
    px = px_true + rng.normal(0.0, model.pixel_sigma, (n, 2))
    drop = np.where(occluded, rng.random(n) < model.occluded_dropout, rng.random(n) < model.dropout)
    beside = occluded & (rng.random(n) < model.beside_fraction)
    for i in np.flatnonzero(beside):
        px[i] = _beside_occluder(px_true[i], view, rng)
    conf = np.where(occluded, rng.uniform(0.2, 0.5, n), rng.uniform(0.75, 0.98, n))
    keep = inside & ~drop
    if model.frame_loss > 0.0 and rng.random() < model.frame_loss:
        keep[:] = False
    pixels = np.full((N_JOINTS, 2), np.nan)
    confidence = np.full(N_JOINTS, np.nan)
    pixels[_TRACKED[keep]] = px[keep]
    confidence[_TRACKED[keep]] = conf[keep]
    landmarks = None
    hip_mid = None
    if model.model3d:
        hip_true = 0.5 * (cam[Joint.LEFT_HIP] + cam[Joint.RIGHT_HIP])
        sigma = np.where(occluded, model.occluded_landmark_sigma_m, model.landmark_sigma_m)
        lm = np.full((N_JOINTS, 3), np.nan)
        lm[_TRACKED] = cam[_TRACKED] - hip_true + rng.normal(0.0, 1.0, (n, 3)) * sigma[:, None]
        lm[_TRACKED[~keep]] = np.nan
        landmarks = lm
        hips = pixels[[Joint.LEFT_HIP, Joint.RIGHT_HIP]]
        if np.all(np.isfinite(hips)):
            hip_mid = hips.mean(axis=0)
    if model.swap > 0.0 and rng.random() < model.swap:
        pixels, confidence = pixels[_SWAP], confidence[_SWAP]
        if landmarks is not None:
            landmarks = landmarks[_SWAP]
    return TrackerOutput(pixels, confidence, landmarks, hip_mid)


def _beside_occluder(px: F64, view: RayCastDepth, rng: np.random.Generator) -> F64:
    """A pixel just outside the occluder's silhouette near ``px`` (searched along rays)."""
    z0, _ = view.true_depth(px[:1], px[1:2])
    angle = rng.uniform(0.0, 2.0 * np.pi)
    direction = np.array([np.cos(angle), np.sin(angle)])
    steps = np.arange(4.0, 80.0, 4.0)
    cand = px[None, :] + steps[:, None] * direction[None, :]
    z, _ = view.true_depth(cand[:, 0], cand[:, 1])
    out = np.flatnonzero(~(np.abs(z - z0[0]) < 0.05))
    if out.size == 0:
        return px
    out_px: F64 = cand[out[0]] + rng.normal(0.0, 1.5, 2)
    return out_px
