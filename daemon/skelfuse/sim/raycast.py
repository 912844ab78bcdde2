"""Depth by ray casting against capsules and planes, one pixel at a time, on demand.

A full 640 x 480 image per frame costs about 90 ms in numpy; lifting reads a few hundred
pixels (keypoint patches and the depth-step lines). :class:`RayCastDepth` casts only the
pixels asked for and caches them, and its noise is a hash of (seed, camera, frame,
pixel), so several tracker modes reading the same pixel of the same frame get the same
value, as they would from one real image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.lifting import Intrinsics

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
U64 = NDArray[np.uint64]


def ray_capsules(origin: F64, dirs: F64, a: F64, b: F64, r: F64) -> F64:
    """Distance along unit rays ``(R, 3)`` from ``origin`` to the nearest of K capsules.

    Capsules are segments ``a``, ``b`` ``(K, 3)`` with radii ``(K,)``; inf where a ray
    misses them all. Closed form per capsule: the infinite cylinder, clipped to the
    segment, then the two end spheres.
    """
    ba = b - a  # (K, 3)
    oa = origin[None, :] - a  # (K, 3)
    baba = np.sum(ba * ba, axis=1)  # (K,)
    bard = dirs @ ba.T  # (R, K)
    baoa = np.sum(ba * oa, axis=1)  # (K,)
    rdoa = dirs @ oa.T  # (R, K)
    oaoa = np.sum(oa * oa, axis=1)
    qa = baba[None, :] - bard * bard
    qb = baba[None, :] * rdoa - baoa[None, :] * bard
    qc = (baba * oaoa - baoa * baoa - r * r * baba)[None, :]
    h = qb * qb - qa * qc
    with np.errstate(invalid="ignore", divide="ignore"):
        t_cyl = (-qb - np.sqrt(h)) / qa
        y = baoa[None, :] + t_cyl * bard
        body = (h >= 0) & (qa > 1e-12) & (y > 0) & (y < baba[None, :]) & (t_cyl > 0)
        t = np.where(body, t_cyl, np.inf)
        for end in (a, b):
            oc = origin[None, :] - end  # (K, 3)
            sb = dirs @ oc.T
            sc = np.sum(oc * oc, axis=1)[None, :] - (r * r)[None, :]
            sh = sb * sb - sc
            ts = -sb - np.sqrt(sh)
            t = np.where((sh >= 0) & (ts > 0) & (ts < t), ts, t)
    out: F64 = t.min(axis=1) if t.shape[1] else np.full(dirs.shape[0], np.inf)
    return out


def ray_planes(origin: F64, dirs: F64, normals: F64, offsets: F64) -> F64:
    """Distance along rays to the nearest plane n . x = offset (inf where none is ahead)."""
    denom = dirs @ normals.T  # (R, P)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (offsets - normals @ origin)[None, :] / denom
    t = np.where((t > 0) & np.isfinite(t), t, np.inf)
    out: F64 = t.min(axis=1) if t.shape[1] else np.full(dirs.shape[0], np.inf)
    return out


def _splitmix(x: U64) -> U64:
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    out: U64 = x ^ (x >> np.uint64(31))
    return out


def hashed_uniforms(key: int, index: I64, count: int) -> F64:
    """``(N, count)`` uniforms in (0, 1), a pure function of ``key`` and each index."""
    base = _splitmix(
        np.uint64(key & 0xFFFFFFFFFFFFFFFF) + index.astype(np.uint64) * np.uint64(7919)
    )
    cols = [_splitmix(base + np.uint64(i + 1)) for i in range(count)]
    u = np.stack(cols, axis=1) >> np.uint64(11)
    out: F64 = (u.astype(np.float64) + 0.5) / float(1 << 53)
    return out


@dataclass(frozen=True, slots=True)
class DepthNoise:
    """Stereo depth errors: sigma = k z^2 (about 1 cm at 1.2 m), holes, a range limit."""

    k_per_m: float = 0.0069
    hole_fraction: float = 0.03
    max_range_m: float = 6.0


class RayCastDepth:
    """The depth image of one camera at one instant, cast on demand (a ``DepthImage``)."""

    def __init__(
        self,
        intrinsics: Intrinsics,
        to_world: F64,
        capsules: tuple[F64, F64, F64],
        planes: tuple[F64, F64],
        noise: DepthNoise,
        key: int,
    ) -> None:
        self.intrinsics = intrinsics
        self.R = to_world[:3, :3]
        self.origin = to_world[:3, 3].copy()
        self.capsules = capsules
        self.planes = planes
        self.noise = noise
        self.key = key
        self._cache = np.full(intrinsics.width * intrinsics.height, np.nan)
        self.rays_cast = 0

    def true_depth(self, u: F64, v: F64) -> tuple[F64, F64]:
        """Noise-free z-depth at (sub)pixels and the world distance along the ray."""
        rays_cam = self.intrinsics.rays(u, v)
        n = np.linalg.norm(rays_cam, axis=-1)
        dirs = (rays_cam / n[:, None]) @ self.R.T
        t = np.minimum(
            ray_capsules(self.origin, dirs, *self.capsules),
            ray_planes(self.origin, dirs, *self.planes),
        )
        self.rays_cast += u.size
        return t / n, t

    def sample(self, u: I64, v: I64) -> F64:
        idx = v.astype(np.int64) * self.intrinsics.width + u.astype(np.int64)
        vals = self._cache[idx]
        todo = np.isnan(vals)
        if todo.any():
            ids = np.unique(idx[todo])
            uu = (ids % self.intrinsics.width).astype(np.float64)
            vv = (ids // self.intrinsics.width).astype(np.float64)
            z, _ = self.true_depth(uu, vv)
            rnd = hashed_uniforms(self.key, ids, 3)
            gauss = np.sqrt(-2.0 * np.log(rnd[:, 0])) * np.cos(2.0 * np.pi * rnd[:, 1])
            nz = self.noise
            z = z + nz.k_per_m * z * z * gauss
            z = np.where((rnd[:, 2] < nz.hole_fraction) | ~np.isfinite(z), 0.0, z)
            z = np.where(z > nz.max_range_m, 0.0, z)
            self._cache[ids] = z
            vals = self._cache[idx]
        return vals
