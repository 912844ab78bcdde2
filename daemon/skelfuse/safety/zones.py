"""Safety zones in the world frame and how far a capsule is from each (numbers in, out).

Three shapes, all vertical (z up), as a cell layout is drawn: a box (axis-aligned or
rotated about z through its centre), a vertical cylinder, and a prism over a floor
polygon. Each zone is ``warning`` or ``protective`` and belongs to a named zone set.

Distances are exact for points (0 inside). A capsule (segment + radius) is sampled along
its axis every ``SEGMENT_STEP_M`` at most; the distance function of a shape is
1-Lipschitz, so the true distance is at least the sampled minimum minus half a step.
That half step is subtracted: a capsule is never reported further away than it may be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

SEGMENT_STEP_M = 0.02
"""Largest spacing of the samples along a capsule's axis (the conservative error bound is
half of it) for capsules up to ``(MAX_SAMPLES - 1) * SEGMENT_STEP_M`` = 2.54 m long."""
MAX_SAMPLES = 128
"""Samples per capsule at most: the cost of a zone check is bounded whatever the input."""

Level = Literal["warning", "protective"]
LEVELS: tuple[Level, ...] = ("warning", "protective")


@dataclass(frozen=True, slots=True)
class Box:
    """``min``/``max`` corners in the box's own axes, turned ``yaw_deg`` about +z through
    its centre (counter-clockwise seen from above)."""

    min: tuple[float, float, float]
    max: tuple[float, float, float]
    yaw_deg: float = 0.0

    def distance(self, points: F64) -> F64:
        lo, hi = np.asarray(self.min), np.asarray(self.max)
        centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        p = points - centre
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        local = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]], 1)
        out: F64 = np.linalg.norm(np.maximum(np.abs(local) - half, 0.0), axis=1)
        return out


@dataclass(frozen=True, slots=True)
class Cylinder:
    """A vertical cylinder: ``center`` (x, y), ``radius``, from ``z_min`` to ``z_max``."""

    center: tuple[float, float]
    radius: float
    z_min: float
    z_max: float

    def distance(self, points: F64) -> F64:
        r = np.hypot(points[:, 0] - self.center[0], points[:, 1] - self.center[1])
        return _with_height(np.maximum(r - self.radius, 0.0), points[:, 2], self.z_min, self.z_max)


@dataclass(frozen=True, slots=True)
class Prism:
    """A vertical prism: a simple floor polygon ``[(x, y), ...]`` from ``z_min`` to ``z_max``."""

    polygon: tuple[tuple[float, float], ...]
    z_min: float
    z_max: float

    def distance(self, points: F64) -> F64:
        poly = np.asarray(self.polygon, dtype=np.float64)
        a, b = poly, np.roll(poly, -1, axis=0)
        xy = points[:, :2]
        # distance to every edge (E edges) from every point (N points): (N, E)
        ab = b - a
        t = np.clip(
            np.einsum("nek,ek->ne", xy[:, None, :] - a[None], ab)
            / np.maximum(np.einsum("ek,ek->e", ab, ab), 1e-18),
            0.0,
            1.0,
        )
        nearest = a[None] + t[..., None] * ab[None]
        d_edge = np.linalg.norm(xy[:, None, :] - nearest, axis=2).min(axis=1)
        # inside by the even-odd rule (a simple polygon: the same as winding)
        ya, yb = a[None, :, 1], b[None, :, 1]
        py = xy[:, 1:2]
        crosses = (ya > py) != (yb > py)
        x_at = a[None, :, 0] + (py - ya) * (b[None, :, 0] - a[None, :, 0]) / np.where(
            yb - ya == 0, 1.0, yb - ya
        )
        inside = (np.count_nonzero(crosses & (xy[:, 0:1] < x_at), axis=1) % 2) == 1
        return _with_height(np.where(inside, 0.0, d_edge), points[:, 2], self.z_min, self.z_max)


def _with_height(d_xy: F64, z: F64, z_min: float, z_max: float) -> F64:
    d_z = np.maximum(np.maximum(z_min - z, z - z_max), 0.0)
    out: F64 = np.hypot(d_xy, d_z)
    return out


Shape = Box | Cylinder | Prism


def zone_corners(shape: Shape) -> F64:
    """Points whose bounding box contains the shape (for the cell-bounds check)."""
    if isinstance(shape, Box):
        lo, hi = np.asarray(shape.min), np.asarray(shape.max)
        c, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        r = math.hypot(half[0], half[1])  # any yaw stays within this radius
        return np.array([[c[0] - r, c[1] - r, lo[2]], [c[0] + r, c[1] + r, hi[2]]])
    if isinstance(shape, Cylinder):
        (x, y), r = shape.center, shape.radius
        return np.array([[x - r, y - r, shape.z_min], [x + r, y + r, shape.z_max]])
    poly = np.asarray(shape.polygon, dtype=np.float64)
    return np.array([[*poly.min(axis=0), shape.z_min], [*poly.max(axis=0), shape.z_max]])


def capsule_samples(
    a: F64, b: F64, step: float = SEGMENT_STEP_M, max_samples: int = MAX_SAMPLES
) -> tuple[F64, NDArray[np.int64], F64]:
    """Points along each capsule axis ``a[i] -> b[i]`` (``(C, 3)`` each) at most ``step``
    apart but at most ``max_samples`` per capsule, the index of the capsule each belongs
    to, and each capsule's actual spacing (``(C,)``, larger than ``step`` where capped)."""
    lengths = np.linalg.norm(b - a, axis=1)
    intervals = np.clip(np.ceil(lengths / step), 1, max_samples - 1).astype(np.int64)
    counts = intervals + 1
    owner = np.repeat(np.arange(a.shape[0]), counts)
    starts = np.cumsum(counts) - counts
    s = (np.arange(owner.size) - starts[owner]) / (counts[owner] - 1)
    points: F64 = a[owner] + s[:, None] * (b - a)[owner]
    spacing: F64 = lengths / intervals
    return points, owner, spacing


def capsules_to_zone(a: F64, b: F64, radius: F64, shape: Shape) -> float:
    """Smallest distance (m) from any capsule's surface to the zone; <= 0 means it enters.

    Conservative: half of each capsule's sample spacing is subtracted (see the module
    docstring). The cost is bounded whatever the input: at most :data:`MAX_SAMPLES`
    points per capsule (a capsule longer than that many steps gets a coarser spacing and
    so a larger, still conservative, subtraction).
    """
    if a.shape[0] == 0:
        return math.inf
    if not (np.isfinite(a).all() and np.isfinite(b).all() and np.isfinite(radius).all()):
        return -math.inf  # a capsule that is not a number is nowhere known: inside
    points, owner, spacing = capsule_samples(a, b)
    d = shape.distance(points) - radius[owner] - 0.5 * spacing[owner]
    return float(d.min())


def segments_cross(p1: F64, p2: F64, q1: F64, q2: F64) -> bool:
    """Whether 2D segments p1-p2 and q1-q2 properly cross or touch (not sharing an end)."""

    def orient(a: F64, b: F64, c: F64) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on(a: F64, b: F64, c: F64) -> bool:
        return bool(
            min(a[0], b[0]) <= c[0] <= max(a[0], b[0])
            and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])
        )

    o1, o2 = orient(p1, p2, q1), orient(p1, p2, q2)
    o3, o4 = orient(q1, q2, p1), orient(q1, q2, p2)
    if o1 * o2 < 0 and o3 * o4 < 0:
        return True
    return any(
        o == 0 and on(x, y, z)
        for o, x, y, z in ((o1, p1, p2, q1), (o2, p1, p2, q2), (o3, q1, q2, p1), (o4, q1, q2, p2))
    )


def polygon_problem(polygon: list[tuple[float, float]]) -> str | None:
    """Why a floor polygon is no good (fewer than 3 points, no area, self-crossing), or None."""
    if len(polygon) < 3:
        return "at least 3 [x, y] points"
    p = np.asarray(polygon, dtype=np.float64)
    area = 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    if abs(area) < 1e-9:
        return "a polygon with an area (its points are on one line)"
    n = len(p)
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbouring edges share a point
            if segments_cross(p[i], p[(i + 1) % n], p[j], p[(j + 1) % n]):
                return f"a simple polygon (edge {i}-{(i + 1) % n} crosses edge {j}-{(j + 1) % n})"
    return None
