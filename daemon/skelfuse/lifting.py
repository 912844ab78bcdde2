"""Lifting per camera: 2D keypoints + a depth image -> 3D joints in the camera frame.

Camera frame as in OpenCV and depthai: x right, y down, z forward; depth is z (metres),
0 where the stereo matcher found nothing. Three ways in:

- :func:`lift_keypoints`: each joint's depth from a small patch around its pixel, robust
  to holes, edges and outliers (the patch's largest depth cluster; the body is the
  cluster the keypoint sits on, the background or an occluder edge are the others).
- :func:`place_model_landmarks`: a model's own metric, hip-centred landmarks (the paper's
  "MediaPipe 3D") placed by the measured depth of the hip midpoint.
- :func:`lift_landmarks`: a live camera's BlazePose landmarks and depth frame -> the
  joints, confidences and depth-step score of one observation (the three above together).
- :func:`depth_step_score`: Sec. 2.6, the largest depth step between neighbouring pixels
  along the hip-hip and hip-shoulder lines; an occluder on the torso shows as a step.

Depth reads the near surface of a limb, not its centre (the wrist is about 6 cm thick);
:func:`surface_to_centre` moves each joint back along its viewing ray by the limb's radius.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from skelfuse.skeleton import N_JOINTS, TRACKED_JOINTS, Joint, derive_joints, from_blazepose

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics of the (depth-aligned) colour camera, pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def project(self, points: F64) -> F64:
        """``(..., 3)`` camera-frame points -> ``(..., 2)`` pixel coordinates (u, v)."""
        z = points[..., 2]
        return np.stack(
            [self.fx * points[..., 0] / z + self.cx, self.fy * points[..., 1] / z + self.cy],
            axis=-1,
        )

    def deproject(self, pixels: F64, depth: F64) -> F64:
        """Pixels ``(..., 2)`` and z-depth ``(...)`` metres -> camera-frame points ``(..., 3)``."""
        u, v = pixels[..., 0], pixels[..., 1]
        return np.stack(
            [(u - self.cx) * depth / self.fx, (v - self.cy) * depth / self.fy, depth], axis=-1
        )

    def rays(self, u: F64, v: F64) -> F64:
        """Camera-frame ray directions with z = 1 through pixel centres ``(..., 3)``."""
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], -1)


class DepthImage(Protocol):
    """Where lifting reads depth: a real image or the simulator's on-demand ray caster."""

    def sample(self, u: I64, v: I64) -> F64:
        """z-depth in metres at integer pixels (0 = hole); pixels must be inside the image."""
        ...


@dataclass(frozen=True, slots=True)
class ArrayDepth:
    """A depth image held as an array (depthai RAW16 is uint16 millimetres)."""

    image: NDArray[np.generic]
    """``(H, W)`` depth, in units of ``scale`` metres."""
    scale: float = 0.001

    def sample(self, u: I64, v: I64) -> F64:
        out: F64 = self.image[v, u].astype(np.float64) * self.scale
        return out


@dataclass(frozen=True, slots=True)
class LiftingParams:
    """How depth is read around a keypoint."""

    patch_radius: int = 3
    """Half-size of the sampled patch in samples (7 x 7 with the default)."""
    patch_stride: int = 2
    """Pixels between patch samples (the patch covers 13 x 13 pixels)."""
    cluster_gap_m: float = 0.05
    """Depths farther apart than this belong to different surfaces."""
    min_valid: int = 3
    """Fewer valid samples than this and the joint is not seen."""
    line_step_px: int = 1
    """Pixel spacing of the depth-step lines (1 = every neighbouring pixel)."""


_JOINT_RADIUS_M = {
    Joint.LEFT_SHOULDER: 0.05,
    Joint.RIGHT_SHOULDER: 0.05,
    Joint.LEFT_ELBOW: 0.04,
    Joint.RIGHT_ELBOW: 0.04,
    Joint.LEFT_WRIST: 0.031,
    Joint.RIGHT_WRIST: 0.031,
    Joint.LEFT_HIP: 0.09,
    Joint.RIGHT_HIP: 0.09,
}
JOINT_SURFACE_DEPTH_M: F64 = np.array([_JOINT_RADIUS_M.get(Joint(j), 0.0) for j in range(N_JOINTS)])
"""Per joint: how far behind the visible surface its centre lies (anthropometric radii;
the wrist is 6.2 cm thick, Sec. 3). Hips sit inside the pelvis, behind the belly."""


def patch_offsets(params: LiftingParams) -> tuple[I64, I64]:
    """The patch's pixel offsets (du, dv), flattened."""
    r = np.arange(-params.patch_radius, params.patch_radius + 1) * params.patch_stride
    du, dv = np.meshgrid(r, r)
    return du.ravel().astype(np.int64), dv.ravel().astype(np.int64)


def robust_depth(samples: F64, centre: F64, params: LiftingParams) -> F64:
    """One depth per patch from ``(N, S)`` samples: the median of the keypoint's surface.

    Holes (0) are dropped; each row's sorted depths split into clusters at gaps over
    ``cluster_gap_m``; the cluster holding the centre sample ``(N,)`` wins, else the
    largest (ties to the nearer). NaN where too few samples are valid.
    """
    n, s = samples.shape
    d = np.sort(np.where(samples > 0.0, samples, np.inf), axis=1)
    valid = np.isfinite(d)
    with np.errstate(invalid="ignore"):
        gaps = np.diff(d, axis=1) > params.cluster_gap_m
    label = np.concatenate([np.zeros((n, 1), dtype=np.int64), np.cumsum(gaps, axis=1)], axis=1)
    label = np.where(valid, label, s)  # holes in a cluster of their own, never chosen
    rows = np.arange(n)[:, None]
    counts = np.zeros((n, s + 1), dtype=np.int64)
    np.add.at(counts, (np.broadcast_to(rows, label.shape), label), 1)
    counts[:, s] = -1
    largest = np.argmax(counts, axis=1)  # first maximum = the nearest of equal clusters
    at_centre = valid & (np.abs(d - centre[:, None]) < 1e-12) & (centre[:, None] > 0.0)
    has_centre = at_centre.any(axis=1)
    centre_label = label[np.arange(n), np.argmax(at_centre, axis=1)]
    chosen = np.where(has_centre, centre_label, largest)
    chosen = np.where(counts[np.arange(n), chosen] >= params.min_valid, chosen, largest)
    member = label == chosen[:, None]
    size = member.sum(axis=1)
    with np.errstate(invalid="ignore"):
        out: F64 = np.where(size >= params.min_valid, _masked_median(d, member), np.nan)
    return out


def _masked_median(values: F64, mask: NDArray[np.bool_]) -> F64:
    """Row-wise median of the entries where ``mask`` holds (rows sorted ascending)."""
    k = mask.sum(axis=1)
    first = np.argmax(mask, axis=1)  # members of a cluster are contiguous in sorted rows
    lo = first + np.maximum(k - 1, 0) // 2
    hi = first + k // 2
    rows = np.arange(values.shape[0])
    out: F64 = 0.5 * (values[rows, lo] + values[rows, np.minimum(hi, values.shape[1] - 1)])
    return out


def lift_keypoints(
    pixels: F64, depth: DepthImage, intrinsics: Intrinsics, params: LiftingParams
) -> F64:
    """``(J, 2)`` pixels (NaN = not seen) -> ``(J, 3)`` camera-frame points (NaN = not seen)."""
    out = np.full((pixels.shape[0], 3), np.nan)
    seen = np.flatnonzero(np.all(np.isfinite(pixels), axis=1))
    if seen.size == 0:
        return out
    du, dv = patch_offsets(params)
    centre_pixels = np.rint(pixels[seen]).astype(np.int64)
    u = centre_pixels[:, :1] + du[None, :]
    v = centre_pixels[:, 1:] + dv[None, :]
    inside = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
    values = np.zeros(u.shape)
    values[inside] = depth.sample(u[inside], v[inside])
    z = robust_depth(values, values[:, du.size // 2], params)
    ok = np.isfinite(z)
    out[seen[ok]] = intrinsics.deproject(pixels[seen[ok]], z[ok])
    return out


def surface_to_centre(points: F64, surface_depth: F64 = JOINT_SURFACE_DEPTH_M) -> F64:
    """Move each camera-frame point away from the camera by its joint's surface depth."""
    n = np.linalg.norm(points, axis=-1, keepdims=True)
    out: F64 = points * (1.0 + surface_depth[:, None] / np.maximum(n, 1e-9))
    return out


def line_pixels(a: F64, b: F64, step: int = 1) -> tuple[I64, I64]:
    """Integer pixels along the segment a -> b, about ``step`` pixels apart."""
    n = max(int(np.ceil(np.max(np.abs(b - a)) / step)), 1)
    s = np.linspace(0.0, 1.0, n + 1)
    p = np.rint(a[None, :] + s[:, None] * (b - a)[None, :]).astype(np.int64)
    return p[:, 0], p[:, 1]


DEPTH_STEP_LINES = (
    (Joint.LEFT_HIP, Joint.RIGHT_HIP),
    (Joint.LEFT_HIP, Joint.LEFT_SHOULDER),
    (Joint.RIGHT_HIP, Joint.RIGHT_SHOULDER),
)
"""The three image lines of Sec. 2.6."""


def depth_step_score(
    pixels: F64, depth: DepthImage, intrinsics: Intrinsics, params: LiftingParams
) -> float | None:
    """Sec. 2.6: the largest |depth step| (m) between neighbouring valid pixels on the lines.

    None when a line's end is not seen or no line has two valid pixels (unknown).
    """
    worst = -1.0
    for a, b in DEPTH_STEP_LINES:
        pa, pb = pixels[a], pixels[b]
        if not (np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))):
            return None
        u, v = line_pixels(pa, pb, params.line_step_px)
        inside = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
        if inside.sum() < 2:
            return None
        d = depth.sample(u[inside], v[inside])
        d = d[d > 0.0]  # holes carry no step
        if d.size >= 2:
            worst = max(worst, float(np.max(np.abs(np.diff(d)))))
    return worst if worst >= 0.0 else None


def place_model_landmarks(
    landmarks: F64,
    hip_mid_pixel: F64,
    depth: DepthImage,
    intrinsics: Intrinsics,
    params: LiftingParams,
    surface_offset_m: float = 0.0,
) -> F64:
    """Model-3D mode: hip-centred metric landmarks ``(J, 3)`` (camera axes) -> camera frame.

    The hip midpoint is lifted from its pixel and depth patch (moved back by
    ``surface_offset_m``, the depth of the belly in front of the hip centre) and the
    landmarks are translated there. All NaN when the hip midpoint has no depth.
    """
    hip = lift_keypoints(hip_mid_pixel[None, :], depth, intrinsics, params)[0]
    if not np.all(np.isfinite(hip)):
        return np.full_like(landmarks, np.nan)
    hip = hip * (1.0 + surface_offset_m / max(float(np.linalg.norm(hip)), 1e-9))
    out: F64 = landmarks + hip
    return out


def anchor_model_landmarks(
    landmarks: F64,
    pixels: F64,
    confidence: F64,
    depth: DepthImage,
    intrinsics: Intrinsics,
    params: LiftingParams,
    min_confidence: float = 0.5,
) -> F64 | None:
    """Model-3D mode, improved: place the hip-centred landmarks ``(J, 3)`` where their
    surely seen joints' own depths put them (the median over those joints of lifted centre
    minus landmark), so that one hip pixel reading the background or an occluder does not
    move the whole skeleton. None when no surely seen joint has depth."""
    sure = np.isfinite(confidence) & (confidence >= min_confidence)
    seen = np.where(sure[:, None], pixels, np.nan)
    implied = surface_to_centre(lift_keypoints(seen, depth, intrinsics, params)) - landmarks
    ok = np.isfinite(implied).all(axis=1)
    if not ok.any():
        return None
    out: F64 = landmarks + np.median(implied[ok], axis=0)
    return out


def lift_landmarks(
    pixels: F64 | None,
    visibility: F64 | None,
    depth_mm: NDArray[np.generic],
    intrinsics: Intrinsics,
    params: LiftingParams,
    min_visibility: float = 0.5,
) -> tuple[F64, F64, float | None]:
    """BlazePose ``(33, 2)`` pixels and ``(33,)`` visibility + a depth image aligned to them
    (uint16 millimetres) -> (``(J, 3)`` joints in the camera frame, ``(J,)`` confidence,
    the Sec. 2.6 depth step). Landmarks below ``min_visibility`` are not seen; derived
    joints (pelvis, spine, shoulder midpoint) come from the lifted joints, each joint's
    centre behind its visible surface. ``pixels`` None: nobody found (all unseen).
    """
    confidence = np.full(N_JOINTS, np.nan)
    if pixels is None or visibility is None:
        return np.full((N_JOINTS, 3), np.nan), confidence, None
    joints_px = from_blazepose(np.asarray(pixels, dtype=np.float64))
    joint_vis = from_blazepose(np.asarray(visibility, dtype=np.float64)[:, None])[:, 0]
    tracked = list(TRACKED_JOINTS)
    confidence[tracked] = joint_vis[tracked]
    seen_px = np.full_like(joints_px, np.nan)
    ok = [j for j in tracked if joint_vis[j] >= min_visibility]
    seen_px[ok] = joints_px[ok]
    depth = ArrayDepth(depth_mm)
    step = depth_step_score(seen_px, depth, intrinsics, params)
    joints = surface_to_centre(lift_keypoints(seen_px, depth, intrinsics, params))
    return derive_joints(joints, copy=False), confidence, step
