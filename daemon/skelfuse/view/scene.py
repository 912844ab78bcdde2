"""What the cell looks like in Foxglove: people, zones, the robot and the cameras as
``foxglove.SceneUpdate`` entities (the cell config and skelfuse's JSON messages in,
Foxglove messages out; no I/O).

The same functions draw the live view (``skelfuse view``, messages from Zenoh) and the
offline MCAP (``skelfuse fuse --mcap``, the fused lines), so both show the same scene.
Frames: ``world`` (the cell's world frame, z up) and ``camera/<name>`` (x right, y down,
z forward), joined by ``/tf``. Everything from the network is read defensively: a field
that is not what the format says is left out of the picture, never a crash.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)
from numpy.typing import NDArray

from skelfuse.config import CameraConfig
from skelfuse.configcheck import is_number
from skelfuse.geometry import quaternion
from skelfuse.lifting import Intrinsics
from skelfuse.observation import Observation
from skelfuse.safety.settings import ZoneConfig
from skelfuse.safety.zones import Box, Cylinder, Prism
from skelfuse.skeleton import LINK_DISTAL, LINK_PROXIMAL, Joint, Link

F64 = NDArray[np.float64]

WORLD = "world"
STATE_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "clear": (0.1, 0.8, 0.2, 0.35),
    "warn": (1.0, 0.7, 0.0, 0.35),
    "stop": (0.9, 0.1, 0.1, 0.45),
    "unknown": (0.5, 0.5, 0.5, 0.35),
}
"""RGBA of a zone in each state (grey where the state is not known)."""
PERSON_COLOURS: tuple[tuple[float, float, float, float], ...] = (
    (0.12, 0.47, 0.71, 1.0),
    (1.0, 0.5, 0.05, 1.0),
    (0.58, 0.4, 0.74, 1.0),
    (0.09, 0.75, 0.81, 1.0),
    (0.89, 0.47, 0.76, 1.0),
    (0.55, 0.34, 0.29, 1.0),
    (0.74, 0.74, 0.13, 1.0),
    (0.0, 0.0, 0.5, 1.0),
)
"""A person's colour is ``PERSON_COLOURS[id % 8]``: stable for the id's lifetime."""
ROBOT_COLOUR = (0.35, 0.45, 0.85, 0.6)
CAMERA_COLOUR = (0.9, 0.9, 0.9, 1.0)
RAW_JOINT_COLOUR = (1.0, 1.0, 1.0, 0.9)
JOINT_SPHERE_M = 0.06
RAW_JOINT_SPHERE_M = 0.04
LINK_THICKNESS_M = 0.03
FRUSTUM_DEPTH_M = 0.5
"""How far the drawn frustum reaches from the camera."""
NOMINAL_INTRINSICS = Intrinsics(640, 480, 460.0, 460.0, 319.5, 239.5)
"""The frustum of a camera whose config gives no intrinsics (an OAK reads its own)."""
_JOINT_KEYS = tuple(j.key for j in Joint)
_LINK_ENDS = tuple(
    (link.key, Joint(int(a)).key, Joint(int(b)).key)
    for link, a, b in zip(Link, LINK_PROXIMAL, LINK_DISTAL, strict=True)
)


def camera_frame(name: str) -> str:
    return f"camera/{name}"


def timestamp(t: float) -> Timestamp:
    """Unix seconds as a Foxglove timestamp (0 for a time that is not finite)."""
    if not math.isfinite(t) or t < 0:
        return Timestamp(0, 0)
    sec = int(t)
    return Timestamp(sec, min(round((t - sec) * 1e9), 999_999_999))


def _colour(rgba: Sequence[float]) -> Color:
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a)


def _pose(position: Sequence[float], q_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0)) -> Pose:
    w, x, y, z = (float(v) for v in q_wxyz)
    px, py, pz = (float(v) for v in position)
    return Pose(position=Vector3(x=px, y=py, z=pz), orientation=Quaternion(x=x, y=y, z=z, w=w))


def _point(p: Sequence[float]) -> Point3:
    return Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _text(position: Sequence[float], text: str, size: float = 0.12) -> TextPrimitive:
    return TextPrimitive(
        pose=_pose(position),
        billboard=True,
        font_size=size,
        color=_colour((1.0, 1.0, 1.0, 1.0)),
        text=text,
    )


def point_of(value: Any) -> tuple[float, float, float] | None:
    """A JSON ``[x, y, z]`` of finite numbers, else None (left out of the picture)."""
    if not isinstance(value, list) or len(value) != 3 or not all(map(is_number, value)):
        return None
    x, y, z = (float(v) for v in value)
    return (x, y, z) if math.isfinite(x + y + z) else None


def person_joints(person: Mapping[str, Any]) -> dict[str, tuple[float, float, float]]:
    """The valid joints of one ``persons`` item of a skeleton message or fused line."""
    joints = person.get("joints")
    if not isinstance(joints, dict) or person.get("valid") is False:
        return {}
    out = {}
    for key in _JOINT_KEYS:
        p = point_of(joints.get(key))
        if p is not None:
            out[key] = p
    return out


def _id_of(person: Mapping[str, Any]) -> int | None:
    """A ``persons`` item's id when it is one (an integer >= 0), else None."""
    pid = person.get("id")
    return pid if isinstance(pid, int) and not isinstance(pid, bool) and pid >= 0 else None


def person_id(person: Mapping[str, Any]) -> str:
    """The entity id of a ``persons`` item: ``person/<id>``."""
    return f"person/{person.get('id')}"


def person_entity(person: Mapping[str, Any], t: float) -> SceneEntity | None:
    """``person/<id>``: a line list of its links (two points per link whose both ends are
    given), a sphere per joint, and its id and state; None when it has no joints."""
    pid = _id_of(person)
    joints = person_joints(person)
    if pid is None or not joints:
        return None
    colour = _colour(PERSON_COLOURS[pid % len(PERSON_COLOURS)])
    points = [
        _point(joints[end])
        for _, a, b in _LINK_ENDS
        if a in joints and b in joints
        for end in (a, b)
    ]
    size = Vector3(x=JOINT_SPHERE_M, y=JOINT_SPHERE_M, z=JOINT_SPHERE_M)
    spheres = [SpherePrimitive(pose=_pose(p), size=size, color=colour) for p in joints.values()]
    top = max(joints.values(), key=lambda p: p[2])
    state = person.get("state")
    label = f"person {pid} {state}" if isinstance(state, str) else f"person {pid}"
    return SceneEntity(
        timestamp=timestamp(t),
        frame_id=WORLD,
        id=person_id(person),
        lines=[
            LinePrimitive(
                type=LinePrimitiveLineType.LineList,
                pose=_pose((0.0, 0.0, 0.0)),
                thickness=LINK_THICKNESS_M,
                points=points,
                color=colour,
            )
        ],
        spheres=spheres,
        texts=[_text((top[0], top[1], top[2] + 0.3), label)],
    )


MAX_DRAWN_RADIUS_M = 3.0
"""A radius drawn larger than this is drawn at this (a ball the size of the cell says
nothing more)."""
RADIUS_ALPHA = 0.12


def radius_entity(person: Mapping[str, Any], t: float) -> SceneEntity | None:
    """``person/<id>/radius``: a faint sphere per joint of the radius the fusion gives it
    (``radius`` of the skeleton message: how far the true joint may be), the margin the
    safety chain inflates that joint's capsules by (never less than the ``[safety.body]``
    margins, docs/safety.md); None without radii."""
    pid = _id_of(person)
    radii = person.get("radius")
    if pid is None or not isinstance(radii, dict):
        return None
    joints = person_joints(person)
    r, g, b, _ = PERSON_COLOURS[pid % len(PERSON_COLOURS)]
    colour = _colour((r, g, b, RADIUS_ALPHA))
    spheres = []
    for key, p in joints.items():
        radius = radii.get(key)
        if not is_number(radius) or radius <= 0:
            continue
        d = 2.0 * min(float(radius), MAX_DRAWN_RADIUS_M)
        spheres.append(SpherePrimitive(pose=_pose(p), size=Vector3(x=d, y=d, z=d), color=colour))
    if not spheres:
        return None
    return SceneEntity(
        timestamp=timestamp(t), frame_id=WORLD, id=f"{person_id(person)}/radius", spheres=spheres
    )


def _yaw(deg: float) -> tuple[float, float, float, float]:
    half = math.radians(deg) / 2.0
    return (math.cos(half), 0.0, 0.0, math.sin(half))


def _ear_clip(polygon: Sequence[tuple[float, float]]) -> list[tuple[int, int, int]]:
    """Triangles of a simple polygon (either winding) by ear clipping."""
    pts = np.asarray(polygon, dtype=np.float64)
    x, y = pts[:, 0], pts[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    order = list(range(len(pts))) if area >= 0 else list(range(len(pts)))[::-1]
    out: list[tuple[int, int, int]] = []

    def cross(o: F64, a: F64, b: F64) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    guard = 0
    while len(order) > 3 and guard < 10_000:
        guard += 1
        for k in range(len(order)):
            i, j, m = order[k - 1], order[k], order[(k + 1) % len(order)]
            if cross(pts[i], pts[j], pts[m]) <= 0:
                continue  # a reflex corner is no ear
            inside = any(
                cross(pts[i], pts[j], pts[n]) >= 0
                and cross(pts[j], pts[m], pts[n]) >= 0
                and cross(pts[m], pts[i], pts[n]) >= 0
                for n in order
                if n not in (i, j, m)
            )
            if not inside:
                out.append((i, j, m))
                order.pop(k)
                break
        else:
            break  # degenerate (collinear) rest: drawn as far as it goes
    if len(order) == 3:
        out.append((order[0], order[1], order[2]))
    return out


@functools.cache
def _prism_corners(shape: Prism) -> tuple[tuple[float, float, float], ...]:
    """Floor, roof and walls of a prism as triangle corners (3 per triangle): a zone's
    shape is fixed, so it is triangulated once, not in every scene."""
    poly = list(shape.polygon)
    lo, hi = shape.z_min, shape.z_max
    tris: list[tuple[float, float, float]] = []
    for i, j, m in _ear_clip(poly):
        for z in (lo, hi):
            tris += [(*poly[i], z), (*poly[j], z), (*poly[m], z)]
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        tris += [(*a, lo), (*b, lo), (*b, hi), (*a, lo), (*b, hi), (*a, hi)]
    return tuple(tris)


def _zone_top(shape: Box | Cylinder | Prism) -> tuple[float, float, float]:
    if isinstance(shape, Box):
        lo, hi = np.asarray(shape.min), np.asarray(shape.max)
        c = 0.5 * (lo + hi)
        return (float(c[0]), float(c[1]), float(hi[2]) + 0.1)
    if isinstance(shape, Cylinder):
        return (shape.center[0], shape.center[1], shape.z_max + 0.1)
    xy = np.mean(np.asarray(shape.polygon, dtype=np.float64), axis=0)
    return (float(xy[0]), float(xy[1]), shape.z_max + 0.1)


def zone_entity(
    zone: ZoneConfig, state: str, distance_m: float | None, t: float, note: str = ""
) -> SceneEntity:
    """``zone/<name>``: a translucent box (with its yaw), cylinder or prism in the colour
    of its state, and its name, level, state and distance as text."""
    colour = _colour(STATE_COLOURS.get(state, STATE_COLOURS["unknown"]))
    shape = zone.shape
    cubes: list[CubePrimitive] = []
    cylinders: list[CylinderPrimitive] = []
    triangles: list[TriangleListPrimitive] = []
    if isinstance(shape, Box):
        lo, hi = np.asarray(shape.min), np.asarray(shape.max)
        c, s = 0.5 * (lo + hi), hi - lo
        cubes.append(
            CubePrimitive(
                pose=_pose(c, _yaw(shape.yaw_deg)),
                size=Vector3(x=float(s[0]), y=float(s[1]), z=float(s[2])),
                color=colour,
            )
        )
    elif isinstance(shape, Cylinder):
        d, h = 2.0 * shape.radius, shape.z_max - shape.z_min
        centre = (shape.center[0], shape.center[1], 0.5 * (shape.z_min + shape.z_max))
        cylinders.append(
            CylinderPrimitive(
                pose=_pose(centre),
                size=Vector3(x=d, y=d, z=h),
                bottom_scale=1.0,
                top_scale=1.0,
                color=colour,
            )
        )
    else:
        triangles.append(
            TriangleListPrimitive(
                pose=_pose((0.0, 0.0, 0.0)),
                points=[_point(p) for p in _prism_corners(shape)],
                color=colour,
            )
        )
    dist = "" if distance_m is None else f" {distance_m:.2f} m"
    label = f"{zone.name} ({zone.level}) {state}{dist}" + (f"\n{note}" if note else "")
    return SceneEntity(
        timestamp=timestamp(t),
        frame_id=WORLD,
        id=f"zone/{zone.name}",
        cubes=cubes,
        cylinders=cylinders,
        triangles=triangles,
        texts=[_text(_zone_top(shape), label)],
    )


def robot_entity(points: F64, radii: F64, t: float) -> SceneEntity:
    """``robot``: a capsule (cylinder and two end spheres) per link of the robot."""
    colour = _colour(ROBOT_COLOUR)
    cylinders, spheres = [], []
    z_axis = np.array([0.0, 0.0, 1.0])
    for a, b, r in zip(points[:-1], points[1:], radii, strict=True):
        axis = b - a
        length = float(np.linalg.norm(axis))
        d = 2.0 * float(r)
        size = Vector3(x=d, y=d, z=d)
        spheres += [SpherePrimitive(pose=_pose(end), size=size, color=colour) for end in (a, b)]
        if length > 1e-9:
            q = quaternion.from_two_vectors(z_axis, axis / length)
            cylinders.append(
                CylinderPrimitive(
                    pose=_pose(0.5 * (a + b), q.tolist()),
                    size=Vector3(x=d, y=d, z=length),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=colour,
                )
            )
    return SceneEntity(
        timestamp=timestamp(t), frame_id=WORLD, id="robot", cylinders=cylinders, spheres=spheres
    )


def frustum_points(
    intrinsics: Intrinsics, depth: float = FRUSTUM_DEPTH_M
) -> list[tuple[float, float, float]]:
    """The frustum's 8 edges as 16 camera-frame points: apex to each image corner at
    ``depth``, and the rectangle of the corners."""
    w, h = intrinsics.width, intrinsics.height
    corners = [
        (
            (u - intrinsics.cx) * depth / intrinsics.fx,
            (v - intrinsics.cy) * depth / intrinsics.fy,
            depth,
        )
        for u, v in ((0, 0), (w, 0), (w, h), (0, h))
    ]
    out: list[tuple[float, float, float]] = []
    for k, c in enumerate(corners):
        out += [(0.0, 0.0, 0.0), c, c, corners[(k + 1) % 4]]
    return out


def camera_entity(camera: CameraConfig, t: float) -> SceneEntity:
    """``camera/<name>``, in the camera's own frame: its frustum as lines and its name."""
    intr = camera.intrinsics or NOMINAL_INTRINSICS
    return SceneEntity(
        timestamp=timestamp(t),
        frame_id=camera_frame(camera.name),
        id=f"camera/{camera.name}",
        lines=[
            LinePrimitive(
                type=LinePrimitiveLineType.LineList,
                pose=_pose((0.0, 0.0, 0.0)),
                thickness=0.01,
                points=[_point(p) for p in frustum_points(intr)],
                color=_colour(CAMERA_COLOUR),
            )
        ],
        texts=[_text((0.0, -0.1, 0.0), camera.name)],
    )


def camera_transforms(cameras: Iterable[CameraConfig], t: float) -> FrameTransforms:
    """``world`` -> ``camera/<name>`` for every camera: its ``to_world`` (the camera's pose
    in the world)."""
    out = []
    for cam in cameras:
        R, p = cam.to_world[:3, :3], cam.to_world[:3, 3]
        w, x, y, z = (float(v) for v in quaternion.from_matrix(R))
        out.append(
            FrameTransform(
                timestamp=timestamp(t),
                parent_frame_id=WORLD,
                child_frame_id=camera_frame(cam.name),
                translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                rotation=Quaternion(x=x, y=y, z=z, w=w),
            )
        )
    return FrameTransforms(transforms=out)


def observation_update(obs: Observation, t: float) -> SceneUpdate:
    """``/skelfuse/cameras/<name>``: the camera's raw joints (every person it reports) as
    small spheres in its own frame, one entity that each frame replaces."""
    views = [p.joints for p in obs.people] if obs.people is not None else [obs.joints]
    size = Vector3(x=RAW_JOINT_SPHERE_M, y=RAW_JOINT_SPHERE_M, z=RAW_JOINT_SPHERE_M)
    colour = _colour(RAW_JOINT_COLOUR)
    spheres = [
        SpherePrimitive(pose=_pose(row), size=size, color=colour)
        for joints in views
        for row in joints
        if np.all(np.isfinite(row))
    ]
    return SceneUpdate(
        entities=[
            SceneEntity(
                timestamp=timestamp(t),
                frame_id=camera_frame(obs.camera),
                id=f"camera/{obs.camera}/joints",
                spheres=spheres,
            )
        ]
    )


def deletions(ids: Iterable[str], t: float) -> list[SceneEntityDeletion]:
    return [SceneEntityDeletion(timestamp=timestamp(t), id=i) for i in ids]
