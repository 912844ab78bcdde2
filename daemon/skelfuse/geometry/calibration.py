"""Extrinsic calibration from matched points (Sec. 2.2, Eqs. 1-9), pure functions.

Three methods, each returning a :class:`Calibration` with its residual:

- :func:`three_point_camera_to_camera`: the paper's method. Pelvis and both wrists seen by
  two cameras in the same frame build a frame H in each camera (Eqs. 1-5); per frame
  ``A_T_B = A_T_H (B_T_H)^-1`` (Eq. 6), averaged over frames with a proper rotation average
  (the element-wise mean of rotation matrices is not a rotation).
- :func:`robot_three_point`: three robot points with known world coordinates and their
  coordinates in a camera -> camera-to-world (Eqs. 7-9).
- :func:`robust_rigid_fit`: a least-squares rigid fit (Kabsch) over all joints of all
  frames, with RANSAC on triples and residual trimming to reject occluded or swapped joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.geometry import quaternion, transforms

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Calibration:
    """A fitted transform and how well it explains the data."""

    transform: F64
    """``(4, 4)`` rigid transform: source frame -> target frame."""
    method: str
    """``three-point``, ``robot-three-point`` or ``least-squares``."""
    residual_rms_m: float
    """RMS distance, metres, between target points and mapped source points (inliers)."""
    residual_median_m: float
    """Median of the same distances over all points, inliers and outliers."""
    n_points: int
    """Matched points offered."""
    n_inliers: int
    """Points kept by outlier rejection (all of them for the three-point methods)."""


def _residuals(T: F64, src: F64, dst: F64) -> F64:
    d: F64 = np.linalg.norm(transforms.apply(T, src) - dst, axis=-1)
    return d


def _summary(method: str, T: F64, src: F64, dst: F64, inliers: NDArray[np.bool_]) -> Calibration:
    r = _residuals(T, src, dst)
    return Calibration(
        transform=T,
        method=method,
        residual_rms_m=float(np.sqrt(np.mean(r[inliers] ** 2))),
        residual_median_m=float(np.median(r)),
        n_points=int(src.shape[0]),
        n_inliers=int(inliers.sum()),
    )


def average_transforms(Ts: F64) -> F64:
    """Mean of ``(N, 4, 4)`` rigid transforms: quaternion rotation average, mean translation."""
    if Ts.ndim != 3 or Ts.shape[1:] != (4, 4) or Ts.shape[0] == 0:
        raise ValueError(f"transforms must be (N, 4, 4) with N >= 1, got {Ts.shape}")
    qs = np.array([quaternion.from_matrix(T[:3, :3]) for T in Ts])
    q = quaternion.average(qs)
    return transforms.make(quaternion.to_matrix(q), Ts[:, :3, 3].mean(axis=0))


def three_point_camera_to_camera(points_a: F64, points_b: F64) -> Calibration:
    """The paper's camera-to-camera calibration (Eq. 6), averaged over frames.

    ``points_a`` and ``points_b`` are ``(N, 3, 3)``: per frame the pelvis, left wrist and
    right wrist (P1, P2, P3) in camera A's and camera B's frames. Frames with a NaN point
    or collinear points are skipped. Returns camera B -> camera A.
    """
    a = np.asarray(points_a, dtype=np.float64)
    b = np.asarray(points_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 3 or a.shape[1:] != (3, 3):
        raise ValueError(f"points must both be (N, 3, 3), got {a.shape} and {b.shape}")
    per_frame = []
    used = []
    for i in range(a.shape[0]):
        if not (np.all(np.isfinite(a[i])) and np.all(np.isfinite(b[i]))):
            continue
        try:
            a_T_h = transforms.frame_from_three_points(*a[i])
            b_T_h = transforms.frame_from_three_points(*b[i])
        except ValueError:
            continue
        per_frame.append(a_T_h @ transforms.invert(b_T_h))  # Eq. 6
        used.append(i)
    if not per_frame:
        raise ValueError("no frame has pelvis and both wrists seen by both cameras")
    T = average_transforms(np.array(per_frame))
    src = b[used].reshape(-1, 3)
    dst = a[used].reshape(-1, 3)
    return _summary("three-point", T, src, dst, np.ones(src.shape[0], dtype=bool))


def robot_three_point(world_points: F64, camera_points: F64) -> Calibration:
    """Camera -> world from three non-collinear robot points (Eqs. 7-9).

    ``world_points`` ``(3, 3)`` from the robot's forward kinematics, ``camera_points``
    ``(3, 3)`` the same points measured in the camera frame.
    """
    w = np.asarray(world_points, dtype=np.float64)
    c = np.asarray(camera_points, dtype=np.float64)
    if w.shape != (3, 3) or c.shape != (3, 3):
        raise ValueError(f"robot points must be (3, 3) each, got {w.shape} and {c.shape}")
    f_T_r = transforms.frame_from_three_points(*w)
    a_T_r = transforms.frame_from_three_points(*c)
    T = f_T_r @ transforms.invert(a_T_r)  # Eq. 8: F_T_A = F_T_R (A_T_R)^-1
    return _summary("robot-three-point", T, c, w, np.ones(3, dtype=bool))


def rigid_fit(src: F64, dst: F64, weights: F64 | None = None) -> F64:
    """Least-squares rigid transform with ``dst ~ T src`` (Kabsch; no scale)."""
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or src.shape[0] < 3:
        raise ValueError(f"need two (N>=3, 3) point sets, got {src.shape} and {dst.shape}")
    w = np.ones(src.shape[0]) if weights is None else weights
    w = w / w.sum()
    cs = w @ src
    cd = w @ dst
    H = (src - cs).T @ ((dst - cd) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    D = np.diag([1.0, 1.0, d if d != 0 else 1.0])
    R = Vt.T @ D @ U.T
    return transforms.make(R, cd - R @ cs)


def robust_rigid_fit(
    src: F64,
    dst: F64,
    inlier_threshold_m: float = 0.08,
    ransac_iterations: int = 200,
    seed: int = 0,
) -> Calibration:
    """Rigid fit over many matched points with outliers (occlusions, swaps, mis-detections).

    RANSAC over random triples finds the largest consensus set (distance under
    ``inlier_threshold_m``); Kabsch refits on it; then the threshold tightens to 3 x the
    robust spread of the inlier residuals and the fit repeats until the set is stable.
    Rows with NaN are dropped first.
    """
    s = np.asarray(src, dtype=np.float64)
    d = np.asarray(dst, dtype=np.float64)
    if s.shape != d.shape or s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f"need two (N, 3) point sets, got {s.shape} and {d.shape}")
    ok = np.all(np.isfinite(s), axis=1) & np.all(np.isfinite(d), axis=1)
    s, d = s[ok], d[ok]
    if s.shape[0] < 3:
        raise ValueError(f"need at least 3 matched points seen by both, got {s.shape[0]}")
    rng = np.random.default_rng(seed)
    best: NDArray[np.bool_] = np.ones(s.shape[0], dtype=bool)
    best_count = -1
    for _ in range(ransac_iterations):
        idx = rng.choice(s.shape[0], size=3, replace=False)
        try:
            T = rigid_fit(s[idx], d[idx])
        except np.linalg.LinAlgError:
            continue
        inl = _residuals(T, s, d) < inlier_threshold_m
        if inl.sum() > best_count:
            best, best_count = inl, int(inl.sum())
    if best.sum() < 3:
        best = np.ones(s.shape[0], dtype=bool)
    T = rigid_fit(s[best], d[best])
    for _ in range(10):
        r = _residuals(T, s, d)
        spread = 1.4826 * np.median(np.abs(r[best] - np.median(r[best])))
        threshold = min(inlier_threshold_m, float(np.median(r[best]) + 3.0 * max(spread, 1e-4)))
        new = r < threshold
        if new.sum() < 3 or np.array_equal(new, best):
            break
        best = new
        T = rigid_fit(s[best], d[best])
    return _summary("least-squares", T, s, d, best)
