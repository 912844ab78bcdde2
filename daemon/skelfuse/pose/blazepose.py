"""BlazePose on the host: detector -> rotated region -> landmark network, with tracking.

The detector (224 x 224, letterboxed) finds a person and two keypoints: the hip centre and
a point that sets the body's size and rotation. The landmark network runs on a square
crop centred on the hip centre, 2.5 times their distance wide, turned so the body stands
upright (90 deg - atan2(-dy, dx)), and gives 33 landmarks (+ 6 helpers) in crop pixels,
their visibility and presence, a pose presence and 39 metric "world" landmarks. As in
MediaPipe, the next frame's crop comes from the current landmarks (helpers 33 and 34
play the detector's two keypoints), and the detector runs again only when the pose
presence drops under 0.5.

Several people (``max_people`` > 1): every detection over the score threshold, after
non-maximum suppression (boxes overlapping by IoU > 0.3 are one person), up to
``max_people``, gets its own region and landmark run; each region is tracked as above (a
tracked region is not detected again), and the detector runs when a region was lost or
every ``detect_every`` frames, to find newcomers; a detection over a tracked region is
that person, not a new one.

onnxruntime sessions use explicit thread counts and no spinning: two sessions spinning
against each other on 2 cores cost 4x (``../shared/ENVIRONMENT.md``).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

DETECTOR_SIZE = 224
LANDMARK_SIZE = 256
MIN_DETECTION_SCORE = 0.5
MIN_PRESENCE = 0.5
SAME_PERSON_IOU = 0.3
"""Two detector boxes overlapping more are one person (non-maximum suppression)."""
SAME_PERSON_HIPS = 0.2
"""A region whose hip centre lies within this share of the larger region's side of
another's is the same person (people side by side have crops that overlap a lot, hips
that do not)."""
ROI_SCALE = 1.25
"""The crop's half side is this times the keypoints' distance (side 2.5 x distance)."""

BLAZEPOSE_NAMES = (
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
)
"""The 33 landmarks in MediaPipe's order and spelling."""


def _sigmoid(x: F64) -> F64:
    out: F64 = 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))
    return out


def anchors() -> F64:
    """The detector's 2254 anchor centres ``(N, 2)`` in [0, 1]: strides 8, 16, 32 with 2, 2
    and 6 anchors per cell (fixed size 1)."""
    out = []
    for stride, per_cell in ((8, 2), (16, 2), (32, 6)):
        n = DETECTOR_SIZE // stride
        ys, xs = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        centres = np.stack([(xs + 0.5) / n, (ys + 0.5) / n], axis=-1).reshape(-1, 1, 2)
        out.append(np.repeat(centres, per_cell, axis=1).reshape(-1, 2))
    return np.concatenate(out)


@dataclass(frozen=True, slots=True)
class Region:
    """A rotated square of the image: centre (px), side (px), rotation (rad)."""

    cx: float
    cy: float
    side: float
    rotation: float

    @staticmethod
    def from_keypoints(hip: F64, scale_point: F64) -> Region:
        dx, dy = scale_point[0] - hip[0], scale_point[1] - hip[1]
        rotation = math.pi / 2 - math.atan2(-dy, dx)
        side = 2.0 * ROI_SCALE * math.hypot(dx, dy)
        return Region(float(hip[0]), float(hip[1]), side, rotation)

    def same_person(self, other: Region) -> bool:
        """Whether two regions hold one person (:data:`SAME_PERSON_HIPS`)."""
        gap = math.hypot(self.cx - other.cx, self.cy - other.cy)
        return gap < SAME_PERSON_HIPS * max(self.side, other.side)

    def to_image(self, uv: F64, size: int) -> F64:
        """Crop pixels ``(N, 2)`` of a ``size`` square -> image pixels."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        local = (uv / size - 0.5) * self.side
        x = self.cx + c * local[:, 0] - s * local[:, 1]
        y = self.cy + s * local[:, 0] + c * local[:, 1]
        out: F64 = np.stack([x, y], axis=1)
        return out


def warp(image: NDArray[np.uint8], region: Region, size: int) -> F32:
    """The region of an RGB image as a ``size`` square, RGB in [0, 1] (bilinear, zeros
    outside the image). Pixel centres at +0.5, as :meth:`Region.to_image` has them."""
    import cv2

    c, s = math.cos(region.rotation), math.sin(region.rotation)
    k = region.side / size
    A = np.array([[k * c, -k * s], [k * s, k * c]])
    b = np.array([region.cx, region.cy]) - 0.5 + A @ np.full(2, 0.5 - size / 2.0)
    M = np.hstack([A, b[:, None]])
    out = cv2.warpAffine(
        image,
        M,
        (size, size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0),
    )
    result: F32 = out.astype(np.float32) * np.float32(1.0 / 255.0)
    return result


def letterbox(image: NDArray[np.uint8], size: int) -> tuple[F32, float, float, float]:
    """The whole image scaled into a ``size`` square (padded), RGB in [0, 1], and the
    scale and offsets that map square pixels back to the image."""
    h, w = image.shape[:2]
    side = max(h, w)
    square = warp(image, Region(w / 2.0, h / 2.0, float(side), 0.0), size)
    return square, side / size, w / 2.0 - side / 2.0, h / 2.0 - side / 2.0


@dataclass(frozen=True, slots=True)
class Pose:
    """One person in one image."""

    presence: float
    keypoints: F64
    """``(33, 3)``: x, y in image pixels, visibility 0..1."""
    world: F64
    """``(33, 3)``: metres, hip-centred, x right, y down, z towards the camera's far side."""
    region: Region
    from_detector: bool


def _session(path: Path, threads: int):  # type: ignore[no-untyped-def]
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _inside(point: F64, box: tuple[float, float, float, float]) -> bool:
    return bool(box[0] <= point[0] <= box[2] and box[1] <= point[1] <= box[3])


def iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """Intersection over union of two boxes (x0, y0, x1, y1)."""
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0.0 else 0.0


@dataclass
class BlazePose:
    """Detector + landmark network with MediaPipe-style tracking, of up to ``max_people``."""

    models: Path
    threads: int = 1
    max_people: int = 1
    detect_every: int = 10
    """With several people: frames between detector runs that look for newcomers. A person
    in view for this many frames is looked for at least once whatever the phase (at 15, the
    real video's passer-by, detectable in windows of 6 and 11 frames, was missed by every
    run once a lost track had shifted the phase: session 12)."""
    tracked: list[Region] = field(default_factory=list)
    """The tracked regions for the next frame (empty: run the detector)."""
    detector_runs: int = 0
    frames: int = 0
    _since_detect: int = 0
    _anchors: F64 = field(default_factory=anchors)

    def __post_init__(self) -> None:
        for f in ("pose_detection.onnx", "pose_landmark_full.onnx"):
            if not (self.models / f).is_file():
                raise FileNotFoundError(f"{self.models / f}: missing; run `make models`")
        self._det = _session(self.models / "pose_detection.onnx", self.threads)
        self._lm = _session(self.models / "pose_landmark_full.onnx", self.threads)

    @property
    def region(self) -> Region | None:
        """The first tracked region (None: the detector runs next)."""
        return self.tracked[0] if self.tracked else None

    def reset(self) -> None:
        self.tracked = []

    def wants_detector(self) -> bool:
        """Whether the next frame runs the detector: nobody tracked, or (several people)
        time to look for newcomers."""
        if not self.tracked:
            return True
        return self.max_people > 1 and self._since_detect >= self.detect_every

    def detect(self, image: NDArray[np.uint8]) -> Region | None:
        """The detector on the whole image: the best person's region, or None."""
        found = self.detect_all(image, 1)
        return found[0][0] if found else None

    def detect_all(
        self, image: NDArray[np.uint8], limit: int
    ) -> list[tuple[Region, tuple[float, float, float, float]]]:
        """The detector on the whole image: up to ``limit`` people's (region, box), best
        first, after non-maximum suppression; the box (x0, y0, x1, y1, image pixels) is
        the detector's, round the head."""
        square, scale, ox, oy = letterbox(image, DETECTOR_SIZE)
        signed = square * 2.0 - 1.0  # the detector takes RGB in [-1, 1]
        raw, logits = self._det.run(None, {self._det.get_inputs()[0].name: signed[None]})
        self.detector_runs += 1
        self._since_detect = 0
        scores = _sigmoid(logits[0, :, 0].astype(np.float64))
        order = np.argsort(-scores)
        out: list[tuple[Region, tuple[float, float, float, float]]] = []
        boxes: list[tuple[float, float, float, float]] = []
        offset = np.array([ox, oy])
        for i in order.tolist():
            if scores[i] < MIN_DETECTION_SCORE or len(out) >= limit:
                break
            a = self._anchors[i] * DETECTOR_SIZE
            values = raw[0, i].astype(np.float64)
            cx, cy = (values[:2] + a) * scale + offset  # square pixels -> image
            w, h = values[2:4] * scale
            box = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
            if any(iou(box, b) > SAME_PERSON_IOU for b in boxes):
                continue  # the same person, found by another anchor
            boxes.append(box)
            kp = (values[4:8].reshape(2, 2) + a) * scale + offset
            out.append((Region.from_keypoints(kp[0], kp[1]), box))
        return out

    def landmarks(self, image: NDArray[np.uint8], region: Region) -> tuple[float, F64, F64, F64]:
        """The landmark network on a region: presence, ``(39, 5)`` raw in image pixels,
        world ``(39, 3)``, and the helper points 33 and 34 in image pixels."""
        crop = warp(image, region, LANDMARK_SIZE)
        outs = self._lm.run(None, {self._lm.get_inputs()[0].name: crop[None]})
        named = dict(zip([o.name for o in self._lm.get_outputs()], outs, strict=True))
        raw = named["Identity"].reshape(39, 5).astype(np.float64)
        presence = float(np.asarray(named["Identity_1"]).ravel()[0])
        world = named["Identity_4"].reshape(39, 3).astype(np.float64)
        px = raw.copy()
        px[:, :2] = region.to_image(raw[:, :2], LANDMARK_SIZE)
        return presence, px, world, px[33:35, :2]

    def __call__(self, image: NDArray[np.uint8]) -> Pose | None:
        """The (first) person in an RGB ``(H, W, 3)`` uint8 frame, or None."""
        poses = self.people(image)
        return poses[0] if poses else None

    def people(self, image: NDArray[np.uint8], may_detect: bool = True) -> list[Pose]:
        """Everybody (up to ``max_people``) in an RGB ``(H, W, 3)`` uint8 frame; tracks
        across calls. ``may_detect`` False: only the tracked regions (another camera
        holds the detector's turn)."""
        self.frames += 1
        wanted = self.wants_detector()
        poses: list[Pose] = []
        kept: list[Region] = []
        lost = False
        for region in self.tracked:
            pose, follow = self._landmarks_in(image, region, False)
            if pose is None:
                lost = True
                continue
            if any(follow.same_person(r) for r in kept):
                continue  # two regions have come onto one person: keep one
            poses.append(pose)
            kept.append(follow)
        if may_detect and (lost or wanted) and len(kept) < self.max_people:
            for region, box in self.detect_all(image, self.max_people):
                if len(kept) >= self.max_people:
                    break
                if any(_inside(p.keypoints[0, :2], box) for p in poses):
                    continue  # a tracked person: their nose lies in the detector's box
                pose, follow = self._landmarks_in(image, region, True)
                if pose is not None:
                    poses.append(pose)
                    kept.append(follow)
        self.tracked = kept
        self._since_detect += 1  # the frame of a detection counts as the first since
        return poses

    def _landmarks_in(
        self, image: NDArray[np.uint8], region: Region, from_detector: bool
    ) -> tuple[Pose | None, Region]:
        """The landmarks in a region: the pose (None: nobody there) and the region to
        track next."""
        presence, px, world, helpers = self.landmarks(image, region)
        if presence < MIN_PRESENCE:
            return None, region
        keypoints = np.concatenate([px[:33, :2], _sigmoid(px[:33, 3:4])], axis=1)
        pose = Pose(presence, keypoints, world[:33], region, from_detector)
        return pose, Region.from_keypoints(helpers[0], helpers[1])


class DetectorTurn:
    """One detector run at a time across cameras (staggered re-acquisition)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.skipped = 0

    def run(self, model: BlazePose, image: NDArray[np.uint8]) -> tuple[bool, Pose | None]:
        """(ran, pose) of the first person: :meth:`run_people` for one."""
        ran, poses = self.run_people(model, image)
        return ran, poses[0] if poses else None

    def run_people(self, model: BlazePose, image: NDArray[np.uint8]) -> tuple[bool, list[Pose]]:
        """(ran, poses): a camera that needs no detector runs at once; one that does waits
        for no one: when another camera holds the turn, it tracks whom it tracks and looks
        for newcomers on a later frame, and with nobody tracked the frame is skipped."""
        if not model.wants_detector():
            return True, model.people(image)
        if not self._lock.acquire(blocking=False):
            if model.tracked:
                return True, model.people(image, may_detect=False)
            self.skipped += 1
            return False, []
        try:
            return True, model.people(image)
        finally:
            self._lock.release()
