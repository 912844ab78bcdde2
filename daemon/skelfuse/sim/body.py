"""The simulated person: anthropometric segments, poses, and the body as capsules.

A pose is a ``(P, 3)`` array of body points, world frame, metres: the tracked joints
(rows indexed by :class:`~skelfuse.skeleton.Joint`) followed by the points only the
body's shape needs (:class:`Extra`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from skelfuse.skeleton import N_JOINTS, Joint

F64 = NDArray[np.float64]


class Extra(IntEnum):
    """Body points after the joints: head centre, hand tips, knees, ankles."""

    HEAD = N_JOINTS
    LEFT_HAND = N_JOINTS + 1
    RIGHT_HAND = N_JOINTS + 2
    LEFT_KNEE = N_JOINTS + 3
    RIGHT_KNEE = N_JOINTS + 4
    LEFT_ANKLE = N_JOINTS + 5
    RIGHT_ANKLE = N_JOINTS + 6


N_POINTS = N_JOINTS + len(Extra)


@dataclass(frozen=True, slots=True)
class PersonShape:
    """Segment lengths and radii of an adult of about 1.75 m (metres)."""

    pelvis_height: float = 0.93
    torso: float = 0.47
    """Pelvis (hip midpoint) to shoulder midpoint."""
    half_shoulder: float = 0.18
    half_hip: float = 0.09
    upper_arm: float = 0.325
    forearm: float = 0.255
    hand: float = 0.155
    """Wrist to the hand capsule's end point: with ``hand_radius`` the fingertips lie
    0.19 m past the wrist (an adult's hand length, ISO 7250-1): the truth of the
    benchmarks must not call a frame with the fingers in a zone clear."""
    head_above_shoulders: float = 0.24
    thigh: float = 0.45
    torso_radius: float = 0.11
    head_radius: float = 0.10
    neck_radius: float = 0.06
    upper_arm_radius: float = 0.05
    forearm_radius: float = 0.035
    hand_radius: float = 0.035
    thigh_radius: float = 0.075
    shank_radius: float = 0.055


def two_bone_ik(shoulder: F64, target: F64, l1: float, l2: float, pole: F64) -> tuple[F64, F64]:
    """Elbow and wrist for a wrist target; the elbow bends towards ``pole`` (a direction).

    A target out of reach is pulled in along the shoulder-target line.
    """
    axis = target - shoulder
    d = float(np.linalg.norm(axis))
    axis = axis / max(d, 1e-9)
    d = min(max(d, abs(l1 - l2) + 1e-3), l1 + l2 - 1e-4)
    a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
    h = np.sqrt(max(l1 * l1 - a * a, 0.0))
    perp = pole - axis * float(pole @ axis)
    n = float(np.linalg.norm(perp))
    if n < 1e-9:
        perp = np.cross(axis, [1.0, 0.0, 0.0])
        n = float(np.linalg.norm(perp))
    elbow = shoulder + a * axis + h * perp / n
    return elbow, shoulder + d * axis


def pose(
    shape: PersonShape,
    pelvis_xy: F64,
    yaw: float,
    lean: float = 0.0,
    left_target: F64 | None = None,
    right_target: F64 | None = None,
    sway: F64 | None = None,
) -> F64:
    """A standing pose. ``yaw``: facing direction from world +x (rad); ``lean``: forward tilt.

    An arm with no target hangs relaxed (forearm almost straight down).
    """
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    left = np.array([-np.sin(yaw), np.cos(yaw), 0.0])  # z x forward
    up_body = np.cos(lean) * np.array([0.0, 0.0, 1.0]) + np.sin(lean) * fwd
    pelvis = np.array([pelvis_xy[0], pelvis_xy[1], shape.pelvis_height])
    if sway is not None:
        pelvis = pelvis + sway
    P = np.zeros((N_POINTS, 3))
    P[Joint.PELVIS] = pelvis
    P[Joint.LEFT_HIP] = pelvis + shape.half_hip * left
    P[Joint.RIGHT_HIP] = pelvis - shape.half_hip * left
    mid = pelvis + shape.torso * up_body
    P[Joint.SHOULDER_MID] = mid
    P[Joint.SPINE] = pelvis + 0.8 * shape.torso * up_body
    P[Extra.HEAD] = mid + shape.head_above_shoulders * up_body
    for side, target in ((1.0, left_target), (-1.0, right_target)):
        sh = mid + side * shape.half_shoulder * left
        if target is None:
            out = side * 0.15 * left
            elbow = sh + shape.upper_arm * _unit(np.array([0.0, 0.0, -1.0]) + out + 0.05 * fwd)
            wrist = elbow + shape.forearm * _unit(np.array([0.0, 0.0, -1.0]) + 0.12 * fwd)
        else:
            pole = np.array([0.0, 0.0, -1.0]) + side * 0.6 * left - 0.3 * fwd
            elbow, wrist = two_bone_ik(sh, target, shape.upper_arm, shape.forearm, pole)
        hand = wrist + shape.hand * _unit(wrist - elbow)
        if side > 0:
            P[Joint.LEFT_SHOULDER], P[Joint.LEFT_ELBOW], P[Joint.LEFT_WRIST] = sh, elbow, wrist
            P[Extra.LEFT_HAND] = hand
        else:
            P[Joint.RIGHT_SHOULDER], P[Joint.RIGHT_ELBOW], P[Joint.RIGHT_WRIST] = sh, elbow, wrist
            P[Extra.RIGHT_HAND] = hand
    for hip, knee, ankle in (
        (Joint.LEFT_HIP, Extra.LEFT_KNEE, Extra.LEFT_ANKLE),
        (Joint.RIGHT_HIP, Extra.RIGHT_KNEE, Extra.RIGHT_ANKLE),
    ):
        P[knee] = P[hip] - np.array([0.0, 0.0, shape.thigh]) + 0.03 * fwd
        P[ankle] = np.array([P[hip][0], P[hip][1], 0.06])
    return P


def _unit(v: F64) -> F64:
    out: F64 = v / np.linalg.norm(v)
    return out


def capsules(points: F64, shape: PersonShape) -> list[tuple[F64, F64, float]]:
    """The body as capsules ``(a, b, radius)``: torso halves, neck, head, arms, hands, legs."""
    P = points
    pelvis, mid = P[Joint.PELVIS], P[Joint.SHOULDER_MID]
    across = P[Joint.LEFT_SHOULDER] - P[Joint.RIGHT_SHOULDER]
    across = across / max(float(np.linalg.norm(across)), 1e-9)
    caps: list[tuple[F64, F64, float]] = [
        (pelvis + s * 0.06 * across, mid + s * 0.07 * across, shape.torso_radius)
        for s in (1.0, -1.0)
    ]
    caps.append((mid, P[Extra.HEAD], shape.neck_radius))
    caps.append((P[Extra.HEAD], P[Extra.HEAD], shape.head_radius))
    for sh, el, wr, hand in (
        (Joint.LEFT_SHOULDER, Joint.LEFT_ELBOW, Joint.LEFT_WRIST, Extra.LEFT_HAND),
        (Joint.RIGHT_SHOULDER, Joint.RIGHT_ELBOW, Joint.RIGHT_WRIST, Extra.RIGHT_HAND),
    ):
        caps.append((P[sh], P[el], shape.upper_arm_radius))
        caps.append((P[el], P[wr], shape.forearm_radius))
        caps.append((P[wr], P[hand], shape.hand_radius))
    for hip, knee, ankle in (
        (Joint.LEFT_HIP, Extra.LEFT_KNEE, Extra.LEFT_ANKLE),
        (Joint.RIGHT_HIP, Extra.RIGHT_KNEE, Extra.RIGHT_ANKLE),
    ):
        caps.append((P[hip], P[knee], shape.thigh_radius))
        caps.append((P[knee], P[ankle], shape.shank_radius))
    return caps


def joint_radius(shape: PersonShape) -> F64:
    """Per tracked joint, the radius of the limb around it (for the occlusion test)."""
    r = np.zeros(N_JOINTS)
    r[[Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER]] = shape.upper_arm_radius
    r[[Joint.LEFT_ELBOW, Joint.RIGHT_ELBOW]] = shape.upper_arm_radius
    r[[Joint.LEFT_WRIST, Joint.RIGHT_WRIST]] = shape.forearm_radius
    r[[Joint.LEFT_HIP, Joint.RIGHT_HIP, Joint.PELVIS]] = shape.torso_radius
    r[[Joint.SPINE, Joint.SHOULDER_MID]] = shape.torso_radius
    return r
