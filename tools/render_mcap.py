"""Render one moment of a skelfuse MCAP (``skelfuse fuse --mcap`` or ``skelfuse view
--record``) as a PNG: the scene's people, zones in their state colours, the robot and the
camera frustums, drawn in the world frame as Foxglove's 3D panel shows them.

    python tools/render_mcap.py CELL.mcap OUT.png [--when stop|warn|clear|any] [--at S]

``--when`` picks the first scene in which a zone is drawn in that state (default
``stop``), ``--at`` the first scene at least S seconds after the recording's start. The
scene is replayed from the start (entities replaced by id, deletions applied), so the
picture is what a viewer would see at that moment. Exit 2 on a file that is not a
skelfuse MCAP.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from skelfuse.geometry import quaternion
from skelfuse.view.scene import STATE_COLOURS

Frame = tuple[np.ndarray, np.ndarray]  # rotation, translation into the world


def _q(o: Any) -> np.ndarray:
    return np.array([o.w, o.x, o.y, o.z]) if (o.w, o.x, o.y, o.z) != (0, 0, 0, 0) else np.eye(4)[0]


def _rotation(o: Any) -> np.ndarray:
    return quaternion.to_matrix(_q(o))


def _pose(p: Any) -> Frame:
    return _rotation(p.orientation), np.array([p.position.x, p.position.y, p.position.z])


def _apply(frame: Frame, points: np.ndarray) -> np.ndarray:
    R, t = frame
    return points @ R.T + t


def _compose(a: Frame, b: Frame) -> Frame:
    return a[0] @ b[0], a[0] @ b[1] + a[1]


def _rgba(c: Any) -> tuple[float, float, float, float]:
    return (c.r, c.g, c.b, c.a)


def _ink(c: Any) -> tuple[float, float, float]:
    """A line's colour on white paper: the view's near-white (made for Foxglove's dark
    background) drawn dark grey."""
    return (0.25, 0.25, 0.25) if min(c.r, c.g, c.b) > 0.8 else (c.r, c.g, c.b)


def _state_of(colour: tuple[float, float, float, float]) -> str:
    for state, rgba in STATE_COLOURS.items():
        if np.allclose(colour, rgba, atol=1e-3):
            return state
    return ""


def read(path: Path, when: str, at: float | None) -> tuple[dict[str, Any], dict[str, Frame], float]:
    """The scene's entities and the frames at the chosen moment, and its time (s)."""
    entities: dict[str, Any] = {}
    frames: dict[str, Frame] = {"world": (np.eye(3), np.zeros(3))}
    start: float | None = None
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            t = message.log_time / 1e9
            start = t if start is None else start
            if channel.topic == "/tf":
                tf = FrameTransforms()
                tf.ParseFromString(message.data)
                for x in tf.transforms:
                    q = np.array([x.rotation.w, x.rotation.x, x.rotation.y, x.rotation.z])
                    p = np.array([x.translation.x, x.translation.y, x.translation.z])
                    frames[x.child_frame_id] = (quaternion.to_matrix(q), p)
            elif channel.topic == "/skelfuse/scene":
                u = SceneUpdate()
                u.ParseFromString(message.data)
                for d in u.deletions:
                    entities.pop(d.id, None)
                for e in u.entities:
                    entities[e.id] = e
                if at is not None:
                    if t - start >= at:
                        return entities, frames, t
                elif any(
                    when == "any" or _state_of(_rgba(_colour_of(e))) == when
                    for k, e in entities.items()
                    if k.startswith("zone/")
                ) and any(k.startswith("person/") for k in entities):
                    return entities, frames, t
    if start is None:
        raise ValueError("no messages")
    raise ValueError(
        f"no scene {'at ' + str(at) + ' s' if at is not None else 'with a zone ' + when}"
    )


def _colour_of(e: Any) -> Any:
    prims = list(e.cubes) or list(e.cylinders) or list(e.triangles)
    return prims[0].color


def _box_faces(size: np.ndarray) -> list[np.ndarray]:
    h = size / 2
    c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
    faces = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return [c[list(f)] for f in faces]


def _cylinder_faces(size: np.ndarray, n: int = 24) -> list[np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n + 1)
    r, h = size[0] / 2, size[2] / 2
    ring = np.c_[r * np.cos(a), r * np.sin(a)]
    faces = [
        np.array([[*ring[k], -h], [*ring[k + 1], -h], [*ring[k + 1], h], [*ring[k], h]])
        for k in range(n)
    ]
    faces += [np.c_[ring, np.full(n + 1, z)] for z in (-h, h)]
    return faces


def draw(entities: dict[str, Any], frames: dict[str, Frame], title: str, out: Path) -> int:
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    drawn = 0
    for eid, e in sorted(entities.items()):
        frame = frames.get(e.frame_id)
        if frame is None or eid.endswith("/radius"):  # radii: not drawn in the picture
            continue
        drawn += 1
        for line in e.lines:
            pts = _apply(
                _compose(frame, _pose(line.pose)), np.array([[p.x, p.y, p.z] for p in line.points])
            )
            for a, b in zip(pts[0::2], pts[1::2], strict=True):
                ax.plot(
                    *zip(a, b, strict=True),
                    color=_ink(line.color),
                    lw=2.5 if eid.startswith("person/") else 1,
                )
        if e.spheres:
            centres = np.array(
                [
                    _apply(
                        frame, np.array([[s.pose.position.x, s.pose.position.y, s.pose.position.z]])
                    )[0]
                    for s in e.spheres
                ]
            )
            ax.scatter(
                *centres.T,
                color=_ink(e.spheres[0].color),
                s=12 if eid.startswith("person/") else 40,
                depthshade=False,
            )
        for prim, faces in [
            (c, _box_faces(np.array([c.size.x, c.size.y, c.size.z]))) for c in e.cubes
        ] + [(c, _cylinder_faces(np.array([c.size.x, c.size.y, c.size.z]))) for c in e.cylinders]:
            world = _compose(frame, _pose(prim.pose))
            ax.add_collection3d(
                Poly3DCollection(
                    [_apply(world, f) for f in faces],
                    facecolor=_rgba(prim.color),
                    edgecolor=(0, 0, 0, 0.08),
                )
            )
        for tri in e.triangles:
            pts = _apply(
                _compose(frame, _pose(tri.pose)), np.array([[p.x, p.y, p.z] for p in tri.points])
            )
            ax.add_collection3d(
                Poly3DCollection(
                    list(pts.reshape(-1, 3, 3)),
                    facecolor=_rgba(tri.color),
                    edgecolor=(0, 0, 0, 0.05),
                )
            )
        for text in e.texts:
            p = _apply(
                frame,
                np.array([[text.pose.position.x, text.pose.position.y, text.pose.position.z]]),
            )[0]
            ax.text(*p, text.text.split("\n")[0], fontsize=7)
    ax.set_xlim(-2.0, 2.0)
    ax.set_ylim(-1.0, 3.0)
    ax.set_zlim(0.0, 2.5)
    ax.set_box_aspect((4, 4, 2.5))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=24, azim=125)  # from behind the people, towards the robot and cameras
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return drawn


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("mcap", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--when", choices=["stop", "warn", "clear", "any"], default="stop")
    p.add_argument("--at", type=float, help="seconds after the recording's start")
    a = p.parse_args(argv)
    try:
        entities, frames, t = read(a.mcap, a.when, a.at)
    except (OSError, McapError, ValueError) as e:
        print(f"render_mcap: {a.mcap}: {e}", file=sys.stderr)
        return 2
    states = ", ".join(
        f"{k[5:]} {_state_of(_rgba(_colour_of(e)))}"
        for k, e in entities.items()
        if k.startswith("zone/")
    )
    people = sorted(k for k in entities if k.startswith("person/") and "/radius" not in k)
    title = f"{a.mcap.name} at t = {t:.2f} s: {len(people)} people; zones: {states}"
    drawn = draw(entities, frames, title, a.out)
    print(
        f"render_mcap: {drawn} entities at t = {t:.2f} s ({', '.join(people)}; {states}) -> {a.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
