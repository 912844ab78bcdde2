"""The tracked joints and links of the upper body (paper Table 1) and tracker adapters.

Joints are rows of a ``(J, 3)`` array indexed by :class:`Joint`; a joint that was not
seen is NaN. Links point from a proximal to a distal joint, outwards from the pelvis.

The spine joint: trackers have no spine keypoint, so the spine joint is defined as the
point :data:`SPINE_FRACTION` of the way from the pelvis (hip midpoint) to the shoulder
midpoint. With 0.8 the spine link (pelvis -> spine, about 0.38 m on an adult) is the
longest link, longer than the upper arm (about 0.33 m), which the paper's length-capture
check "every ratio < 1" assumes (Sec. 2.3). The neck link (spine -> shoulder midpoint)
is then collinear with the spine link.

The paper's link 3 (shoulder to shoulder) is split in two clavicles, shoulder midpoint
-> each shoulder, so each arm hangs off its own link.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

SPINE_FRACTION = 0.8
"""Where the spine joint sits on the pelvis -> shoulder-midpoint segment (0 = pelvis)."""
JOINT_SPEED_M_S = 2.0
"""How fast a joint may move (ISO 13855 approach speed of a hand or arm, 2.0 m/s): how
fast an unmeasured joint's uncertainty grows."""


class Joint(IntEnum):
    """Row indices of a joint array. ``name.lower()`` is the joint's name in JSON."""

    PELVIS = 0
    SPINE = 1
    SHOULDER_MID = 2
    LEFT_SHOULDER = 3
    RIGHT_SHOULDER = 4
    LEFT_ELBOW = 5
    RIGHT_ELBOW = 6
    LEFT_WRIST = 7
    RIGHT_WRIST = 8
    LEFT_HIP = 9
    RIGHT_HIP = 10

    @property
    def key(self) -> str:
        """The joint's name in files and messages, e.g. ``left_wrist``."""
        return self.name.lower()


class Link(IntEnum):
    """Links of the kinematic chain (Table 1, link 3 split in two), proximal first."""

    SPINE = 0
    NECK = 1
    LEFT_CLAVICLE = 2
    RIGHT_CLAVICLE = 3
    LEFT_UPPER_ARM = 4
    LEFT_FOREARM = 5
    RIGHT_UPPER_ARM = 6
    RIGHT_FOREARM = 7

    @property
    def key(self) -> str:
        """The link's name in files and messages, e.g. ``left_forearm``."""
        return self.name.lower()


N_JOINTS = len(Joint)
N_LINKS = len(Link)
JOINT_BY_KEY = {j.key: j for j in Joint}

LINK_PROXIMAL = np.array(
    [
        Joint.PELVIS,
        Joint.SPINE,
        Joint.SHOULDER_MID,
        Joint.SHOULDER_MID,
        Joint.LEFT_SHOULDER,
        Joint.LEFT_ELBOW,
        Joint.RIGHT_SHOULDER,
        Joint.RIGHT_ELBOW,
    ],
    dtype=np.intp,
)
LINK_DISTAL = np.array(
    [
        Joint.SPINE,
        Joint.SHOULDER_MID,
        Joint.LEFT_SHOULDER,
        Joint.RIGHT_SHOULDER,
        Joint.LEFT_ELBOW,
        Joint.LEFT_WRIST,
        Joint.RIGHT_ELBOW,
        Joint.RIGHT_WRIST,
    ],
    dtype=np.intp,
)

UP = np.array([0.0, 0.0, 1.0])
DOWN = np.array([0.0, 0.0, -1.0])
LINK_REFERENCE_AXIS: NDArray[np.float64] = np.array(
    [UP, UP, DOWN, DOWN, DOWN, DOWN, DOWN, DOWN], dtype=np.float64
)
"""``(L, 3)`` world-frame axis that each link's quaternion rotates onto the link.

The paper rotates world +z onto every link (Eq. 15), which is singular for a link that
points straight down: a hanging arm, the commonest pose in a cell. Here each link's
reference is its usual direction (spine and neck up, clavicles and arms down), so the
singular direction (the opposite one) is a pose the link rarely takes.
"""

CHAIN_ORDER = tuple(Link)
"""Forward kinematics order: every link's proximal joint is placed before it (Eq. 19)."""

MIRROR_JOINT = {
    Joint.LEFT_SHOULDER: Joint.RIGHT_SHOULDER,
    Joint.LEFT_ELBOW: Joint.RIGHT_ELBOW,
    Joint.LEFT_WRIST: Joint.RIGHT_WRIST,
    Joint.LEFT_HIP: Joint.RIGHT_HIP,
}
MIRROR_JOINT |= {v: k for k, v in MIRROR_JOINT.items()}

TRACKED_JOINTS = (
    Joint.LEFT_SHOULDER,
    Joint.RIGHT_SHOULDER,
    Joint.LEFT_ELBOW,
    Joint.RIGHT_ELBOW,
    Joint.LEFT_WRIST,
    Joint.RIGHT_WRIST,
    Joint.LEFT_HIP,
    Joint.RIGHT_HIP,
)
"""The joints a keypoint tracker gives; pelvis, spine and shoulder midpoint are derived."""

BLAZEPOSE_INDEX = {
    Joint.LEFT_SHOULDER: 11,
    Joint.RIGHT_SHOULDER: 12,
    Joint.LEFT_ELBOW: 13,
    Joint.RIGHT_ELBOW: 14,
    Joint.LEFT_WRIST: 15,
    Joint.RIGHT_WRIST: 16,
    Joint.LEFT_HIP: 23,
    Joint.RIGHT_HIP: 24,
}
"""BlazePose's 33-landmark topology: index of each tracked joint."""

COCO_INDEX = {
    Joint.LEFT_SHOULDER: 5,
    Joint.RIGHT_SHOULDER: 6,
    Joint.LEFT_ELBOW: 7,
    Joint.RIGHT_ELBOW: 8,
    Joint.LEFT_WRIST: 9,
    Joint.RIGHT_WRIST: 10,
    Joint.LEFT_HIP: 11,
    Joint.RIGHT_HIP: 12,
}
"""COCO's 17-keypoint topology: index of each tracked joint."""


def empty_joints(dim: int = 3) -> NDArray[np.float64]:
    """A ``(J, dim)`` array of NaN: nothing seen."""
    return np.full((N_JOINTS, dim), np.nan)


def derive_joints(joints: NDArray[np.float64], copy: bool = True) -> NDArray[np.float64]:
    """Fill pelvis, shoulder midpoint and spine from hips and shoulders where missing.

    ``joints`` is ``(J, D)``; returns a new array (or fills ``joints`` itself when
    ``copy`` is False). A derived joint stays NaN when one of its sources is NaN. Given
    pelvis/shoulder-midpoint/spine values are kept.
    """
    out = joints.copy() if copy else joints
    missing = [bool(m) for m in np.asarray(np.isnan(joints[:3]).any(axis=-1))]  # 0, 1, 2
    if missing[Joint.PELVIS]:
        out[Joint.PELVIS] = 0.5 * (joints[Joint.LEFT_HIP] + joints[Joint.RIGHT_HIP])
    if missing[Joint.SHOULDER_MID]:
        out[Joint.SHOULDER_MID] = 0.5 * (joints[Joint.LEFT_SHOULDER] + joints[Joint.RIGHT_SHOULDER])
    if missing[Joint.SPINE]:
        pelvis, mid = out[Joint.PELVIS], out[Joint.SHOULDER_MID]
        out[Joint.SPINE] = pelvis + SPINE_FRACTION * (mid - pelvis)
    return out


DERIVED_FROM = (
    (Joint.PELVIS, (Joint.LEFT_HIP, Joint.RIGHT_HIP)),
    (Joint.SHOULDER_MID, (Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER)),
    (Joint.SPINE, (Joint.PELVIS, Joint.SHOULDER_MID)),
)
"""The joints trackers do not give and the two each is derived from, in the order
derived (the spine from the other two)."""


def derive_confidence(confidence: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(J,)`` confidences with pelvis, shoulder midpoint and spine filled where NaN: the
    mean of their two sources' (the spine's: of the pelvis and the shoulder midpoint), so a
    derived joint is no surer than what it is made of on average (unset, it counted as
    sure)."""
    out = confidence.copy()
    for joint, (a, b) in DERIVED_FROM:
        if np.isnan(out[joint]):
            out[joint] = 0.5 * (out[a] + out[b])  # NaN when either is NaN
    return out


def sure_as_sources(sure: NDArray[np.bool_], given: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``(J,)`` joints one is sure of when a derived joint that was not ``given`` counts
    only where both its sources do: one hip read at the background's depth puts the
    pelvis derived from it half as far off, however sure the other hip is (the fusion's
    averaged confidence keeps such a pelvis, for its gates to weigh; who is who and where
    a view places someone must not)."""
    out = sure.copy()
    for joint, (a, b) in DERIVED_FROM:
        if not given[joint]:
            out[joint] &= out[a] & out[b]
    return out


def _from_layout(
    points: NDArray[np.float64], index: dict[Joint, int], size: int, layout: str
) -> NDArray[np.float64]:
    if points.ndim != 2 or points.shape[0] != size:
        raise ValueError(f"{layout} keypoints must have shape ({size}, D), got {points.shape}")
    out = empty_joints(points.shape[1])
    for joint, i in index.items():
        out[joint] = points[i]
    return derive_joints(out)


def from_blazepose(landmarks: NDArray[np.float64]) -> NDArray[np.float64]:
    """BlazePose ``(33, D)`` landmarks (NaN = not seen) -> ``(J, D)`` joints, derived filled."""
    return _from_layout(np.asarray(landmarks, dtype=np.float64), BLAZEPOSE_INDEX, 33, "BlazePose")


def from_coco(keypoints: NDArray[np.float64]) -> NDArray[np.float64]:
    """COCO ``(17, D)`` keypoints (NaN = not seen) -> ``(J, D)`` joints, derived filled."""
    return _from_layout(np.asarray(keypoints, dtype=np.float64), COCO_INDEX, 17, "COCO")
