"""A 6-DOF arm like the paper's Comau e.Do, drawn as capsules.

Kinematics fitted to Table 2: joint 1 yaws about the base's z axis (from world +x), and
joints 2, 3 and 5 pitch the links in the vertical plane (joint 2 from vertical,
cumulative). Link lengths: base column 0.338 m, upper arm 0.207, forearm 0.268, wrist and
tool 0.318. With the printed joint angles this reproduces Table 2's end-effector
positions to within 0.5 cm, except that positions 4 and 6 come out with x of the other
sign: the printed x of positions 4 and 6 is taken as a misprint (the angles put
position 4 beside position 1, which the paper says it is).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

BASE_HEIGHT_M = 0.338
LINK_LENGTHS_M = (0.207, 0.268, 0.318)
LINK_RADII_M = (0.075, 0.06, 0.05, 0.04)
"""Capsule radii: base column, upper arm, forearm, wrist and tool."""

TABLE2_JOINTS: dict[int, tuple[float, ...]] = {
    1: (2.07, 1.57, 0.0, 0.0, 0.0, 0.0),
    2: (1.57, 1.57, 0.0, 0.0, 0.0, 0.0),
    3: (1.07, 1.57, 0.0, 0.0, 0.0, 0.0),
    # Printed with 7 values "(2.37,0.6,1.0,0,0,1.0,0)": one zero too many; joint 5 = 1.0.
    4: (2.37, 0.6, 1.0, 0.0, 1.0, 0.0),
    5: (1.57, 0.6, 1.0, 0.0, 1.0, 0.0),
    6: (0.77, 0.6, 1.0, 0.0, 1.0, 0.0),
    7: (1.17, 0.8, 0.3, 0.0, 0.0, 0.0),
    8: (1.97, 0.8, 0.3, 0.0, 0.0, 0.0),
}
"""Robot joint angles of the 8 test positions (Table 2), radians."""

TABLE2_POSITIONS_CM: dict[int, tuple[float, float, float]] = {
    1: (-37.9, 69.6, 33.8),
    2: (0.1, 79.3, 33.8),
    3: (38.1, 69.5, 33.8),
    4: (39.4, 38.2, 23.3),
    5: (0.1, 54.9, 23.3),
    6: (-39.3, 38.3, 23.3),
    7: (26.1, 61.7, 74.8),
    8: (-26.1, 61.7, 74.8),
}
"""End-effector positions as printed in Table 2, robot base frame, cm."""


def link_points(joints: F64, base: F64) -> F64:
    """Joint angles ``(6,)`` -> ``(5, 3)`` points: base, shoulder, elbow, wrist, tool tip."""
    j1, j2, j3, _, j5, _ = joints
    heading = np.array([np.cos(j1), np.sin(j1), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    pts = [base, base + BASE_HEIGHT_M * up]
    pitch = 0.0
    for length, dq in zip(LINK_LENGTHS_M, (j2, j3, j5), strict=True):
        pitch += dq
        pts.append(pts[-1] + length * (np.sin(pitch) * heading + np.cos(pitch) * up))
    return np.array(pts)


def tool_tip(joints: F64, base: F64) -> F64:
    """The end-effector tip (the target the wrist touches)."""
    out: F64 = link_points(joints, base)[-1]
    return out


def capsules(joints: F64, base: F64) -> list[tuple[F64, F64, float]]:
    """The arm as capsules ``(a, b, radius)``, one per segment."""
    pts = link_points(joints, base)
    return [(pts[i], pts[i + 1], LINK_RADII_M[i]) for i in range(4)]
