"""Rigid transforms as ``(4, 4)`` homogeneous matrices (a frame -> another frame, metres)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def make(R: F64, t: F64) -> F64:
    """``T = [R | t; 0 0 0 1]``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert(T: F64) -> F64:
    """The inverse of a rigid transform (R^T, -R^T t)."""
    R = T[:3, :3]
    return make(R.T, -R.T @ T[:3, 3])


def apply(T: F64, points: F64) -> F64:
    """Map ``(..., 3)`` points through ``T``; NaN points stay NaN."""
    return points @ T[:3, :3].T + T[:3, 3]


def frame_from_three_points(p1: F64, p2: F64, p3: F64) -> F64:
    """The frame of Eqs. 1-5 built on three non-collinear points, as a transform to their frame.

    x = p2 - p1, z = x cross (p3 - p1), y = z cross x (each normalised), origin p1;
    returns ``T`` with ``T @ [0,0,0,1] = p1``: frame H -> the points' frame.
    """
    x = p2 - p1
    z = np.cross(x, p3 - p1)
    nx, nz = float(np.linalg.norm(x)), float(np.linalg.norm(z))
    if nx < 1e-9 or nz < 1e-9 * max(nx, 1.0):
        raise ValueError("the three points are collinear or coincide: no frame can be built")
    x = x / nx
    z = z / nz
    y = np.cross(z, x)
    return make(np.column_stack([x, y, z]), p1)


def is_rigid(T: F64, tol: float = 1e-6) -> bool:
    """Whether ``T`` is a proper rigid transform (orthonormal R with det +1, last row 0 0 0 1)."""
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol)
    )


def rotation_angle_deg(R: F64) -> float:
    """The angle of a rotation matrix in degrees (for residuals and errors)."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def look_at(position: F64, target: F64, up: F64 | None = None) -> F64:
    """Camera -> world transform for a camera at ``position`` looking at ``target``.

    Camera frame as in OpenCV and depthai: x right, y down, z forward along the optical axis.
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    z = target - position
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("camera looks straight along the up vector: choose another up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make(np.column_stack([x, y, z]), position)
