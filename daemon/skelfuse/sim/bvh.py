"""A BVH (Biovision hierarchy) reader and the mapping of CMU skeletons to the body points.

Reads the hierarchy (joints, offsets, channels) and the motion table, and computes every
joint's global position per frame. CMU clips are Y up in units of about 0.0564 m; they
are turned to the cell's Z-up metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from skelfuse.errors import InputError
from skelfuse.sim.body import N_POINTS, Extra, PersonShape
from skelfuse.skeleton import Joint

F64 = NDArray[np.float64]

CMU_METRES_PER_UNIT = 0.0564
"""CMU's usual scale (``../shared/data/README.md``)."""


@dataclass(slots=True)
class BvhJoint:
    """One node of the hierarchy."""

    name: str
    parent: int
    offset: F64
    channels: list[str] = field(default_factory=list)
    channel_start: int = 0


@dataclass(frozen=True, slots=True)
class BvhClip:
    """A parsed clip: the hierarchy and per-frame global joint positions (file units, Y up)."""

    joints: tuple[BvhJoint, ...]
    frame_time_s: float
    positions: F64
    """``(N, K, 3)`` global positions, file units and axes."""

    def index(self, name: str) -> int:
        """Index of a joint by name (ValueError naming the known ones if absent)."""
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise ValueError(
            f"joint {name!r} not in clip; has {', '.join(j.name for j in self.joints)}"
        )


def _rotation(axis: str, deg: F64) -> F64:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    R[..., i, i] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., j, k] = -s
    R[..., k, j] = s
    return R


def parse(text: str, source: str) -> BvhClip:
    """Parse BVH text; errors name ``source`` and the line."""
    lines = text.splitlines()
    joints: list[BvhJoint] = []
    stack: list[int] = []
    n_channels = 0
    i = 0
    pending: BvhJoint | None = None
    end_site = False

    def fail(msg: str) -> InputError:
        return InputError(source, msg, i + 1)

    while i < len(lines):
        tok = lines[i].split()
        i += 1
        if not tok:
            continue
        head = tok[0]
        if head in ("ROOT", "JOINT"):
            if len(tok) < 2:
                raise fail(f"{head} without a name")
            pending = BvhJoint(tok[1], stack[-1] if stack else -1, np.zeros(3))
        elif head == "End":
            end_site = True
        elif head == "{":
            if pending is not None:
                joints.append(pending)
                stack.append(len(joints) - 1)
                pending = None
            elif end_site:
                stack.append(-2)
            else:
                raise fail("'{' without a joint")
        elif head == "}":
            if not stack:
                raise fail("unbalanced '}'")
            if stack.pop() == -2:
                end_site = False
        elif head == "OFFSET":
            try:
                off = np.array([float(x) for x in tok[1:4]])
            except ValueError:
                raise fail(f"OFFSET expects three numbers, got {tok[1:]}") from None
            if off.shape != (3,):
                raise fail(f"OFFSET expects three numbers, got {tok[1:]}")
            if stack and stack[-1] >= 0 and not end_site:
                joints[stack[-1]].offset = off
        elif head == "CHANNELS":
            if not stack or stack[-1] < 0:
                raise fail("CHANNELS outside a joint")
            j = joints[stack[-1]]
            try:
                count = int(tok[1])
            except (IndexError, ValueError):
                raise fail("CHANNELS expects a count") from None
            j.channels = tok[2 : 2 + count]
            if len(j.channels) != count:
                raise fail(f"CHANNELS announces {count} names, got {len(j.channels)}")
            j.channel_start = n_channels
            n_channels += count
        elif head == "MOTION":
            break
    if not joints:
        raise InputError(source, "no HIERARCHY joints found")
    try:
        n_frames = int(lines[i].split(":")[1])
        frame_time = float(lines[i + 1].split(":")[1])
    except (IndexError, ValueError):
        raise InputError(
            source, "expected 'Frames: N' and 'Frame Time: T' after MOTION", i + 1
        ) from None
    data_lines = [ln for ln in lines[i + 2 :] if ln.strip()]
    if len(data_lines) < n_frames:
        raise InputError(source, f"MOTION announces {n_frames} frames, file has {len(data_lines)}")
    try:
        data = np.array([[float(x) for x in ln.split()] for ln in data_lines[:n_frames]])
    except ValueError as e:
        raise InputError(source, f"motion data is not numeric ({e})") from None
    if data.ndim != 2 or data.shape[1] != n_channels:
        raise InputError(source, f"each frame must have {n_channels} channel values")
    return BvhClip(tuple(joints), frame_time, _global_positions(joints, data))


def _global_positions(joints: list[BvhJoint], data: F64) -> F64:
    n = data.shape[0]
    Rg = np.zeros((len(joints), n, 3, 3))
    pg = np.zeros((len(joints), n, 3))
    for k, j in enumerate(joints):
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        t = np.broadcast_to(j.offset, (n, 3)).copy()
        for c, name in enumerate(j.channels):
            col = data[:, j.channel_start + c]
            if name.endswith("position"):
                t[:, "XYZ".index(name[0])] += col
            elif name.endswith("rotation"):
                R = R @ _rotation(name[0], col)
        if j.parent < 0:
            Rg[k], pg[k] = R, t
        else:
            pg[k] = pg[j.parent] + np.einsum("nij,nj->ni", Rg[j.parent], t)
            Rg[k] = Rg[j.parent] @ R
    out: F64 = np.transpose(pg, (1, 0, 2))
    return out


def load(path: Path) -> BvhClip:
    """Read and parse a BVH file."""
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(str(path), f"cannot read: {e.strerror}") from None
    return parse(text, str(path))


_CMU_NAMES: dict[int, tuple[str, ...]] = {
    Joint.LEFT_HIP: ("LeftUpLeg", "LeftHip"),
    Joint.RIGHT_HIP: ("RightUpLeg", "RightHip"),
    Joint.LEFT_SHOULDER: ("LeftArm", "LeftShoulder"),
    Joint.RIGHT_SHOULDER: ("RightArm", "RightShoulder"),
    Joint.LEFT_ELBOW: ("LeftForeArm", "LeftElbow"),
    Joint.RIGHT_ELBOW: ("RightForeArm", "RightElbow"),
    Joint.LEFT_WRIST: ("LeftHand", "LeftWrist"),
    Joint.RIGHT_WRIST: ("RightHand", "RightWrist"),
    Extra.HEAD: ("Head",),
    Extra.LEFT_KNEE: ("LeftLeg", "LeftKnee"),
    Extra.RIGHT_KNEE: ("RightLeg", "RightKnee"),
    Extra.LEFT_ANKLE: ("LeftFoot", "LeftAnkle"),
    Extra.RIGHT_ANKLE: ("RightFoot", "RightAnkle"),
}
"""Body point -> CMU joint names, first found wins (the 131 clips name joints differently:
there LeftShoulder is the shoulder joint and LeftCollar the clavicle)."""


def body_points(clip: BvhClip, metres_per_unit: float = CMU_METRES_PER_UNIT) -> F64:
    """``(N, P, 3)`` body points in metres, Z up, from a CMU-style clip.

    Pelvis and shoulder midpoint are the midpoints of the hips and shoulders; hands
    extend the forearm as :class:`PersonShape`'s do; the lowest ankle of the clip is put
    6 cm above z = 0.
    """
    names = {j.name for j in clip.joints}
    pos = clip.positions * metres_per_unit
    # Y up -> Z up: (x, y, z) -> (x, -z, y), a proper rotation.
    pos = np.stack([pos[..., 0], -pos[..., 2], pos[..., 1]], axis=-1)
    n = pos.shape[0]
    P = np.zeros((n, N_POINTS, 3))
    for point, candidates in _CMU_NAMES.items():
        name = next((c for c in candidates if c in names), None)
        if name is None:
            raise ValueError(f"clip has none of {candidates} for body point {point}")
        P[:, point] = pos[:, clip.index(name)]
    P[:, Joint.PELVIS] = 0.5 * (P[:, Joint.LEFT_HIP] + P[:, Joint.RIGHT_HIP])
    P[:, Joint.SHOULDER_MID] = 0.5 * (P[:, Joint.LEFT_SHOULDER] + P[:, Joint.RIGHT_SHOULDER])
    P[:, Joint.SPINE] = P[:, Joint.PELVIS] + 0.8 * (P[:, Joint.SHOULDER_MID] - P[:, Joint.PELVIS])
    hand_m = PersonShape().hand
    for wrist, elbow, hand in (
        (Joint.LEFT_WRIST, Joint.LEFT_ELBOW, Extra.LEFT_HAND),
        (Joint.RIGHT_WRIST, Joint.RIGHT_ELBOW, Extra.RIGHT_HAND),
    ):
        d = P[:, wrist] - P[:, elbow]
        P[:, hand] = P[:, wrist] + hand_m * d / np.linalg.norm(d, axis=-1, keepdims=True)
    floor = min(P[:, Extra.LEFT_ANKLE, 2].min(), P[:, Extra.RIGHT_ANKLE, 2].min())
    P[..., 2] += 0.06 - floor
    return P
