"""Unit quaternions as ``(..., 4)`` float arrays in ``(w, x, y, z)`` order (Hamilton).

Only what the fusion needs: product, rotation of vectors, the rotation that
takes one direction onto another (Eqs. 10-15) and rotation averages.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

_EPS = 1e-12


def cross(a: F64, b: F64) -> F64:
    """Cross product of ``(..., 3)`` vectors (np.cross is several times slower on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def norm(v: F64) -> F64:
    """Euclidean norm over the last axis."""
    out: F64 = np.sqrt(np.einsum("...i,...i->...", v, v))
    return out


def multiply(a: F64, b: F64) -> F64:
    """Hamilton product ``a * b`` of ``(..., 4)`` quaternions."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def normalize(q: F64) -> F64:
    """Scale ``(..., 4)`` quaternions to unit norm (the identity where the norm is 0)."""
    n = norm(q)[..., None]
    out: F64 = q / np.maximum(n, _EPS)
    small = n[..., 0] <= _EPS
    if np.any(small):
        out[small] = [1.0, 0.0, 0.0, 0.0]
    return out


def rotate(q: F64, v: F64) -> F64:
    """Rotate ``(..., 3)`` vectors by unit quaternions: the vector part of q v q^-1 (Eq. 20)."""
    w = q[..., :1]
    u = q[..., 1:]
    # q v q* = v + 2 w (u x v) + 2 u x (u x v), the expanded form of Eq. 20.
    uv = cross(u, v)
    out: F64 = v + 2.0 * (w * uv + cross(u, uv))
    return out


def from_two_vectors(reference: F64, v: F64) -> F64:
    """The shortest rotation taking the unit ``reference`` axis onto the direction of ``v``.

    Eqs. 12-15 with the sign fixed: axis m = reference x v (the printed v x z rotates the
    wrong way) and theta = atan2(|reference x v|, reference . v). When v is opposite the
    reference the axis is undefined; any axis perpendicular to the reference works, and a
    fixed one is taken so the result is deterministic. ``reference`` ``(..., 3)`` and ``v``
    ``(..., 3)`` broadcast; v needs no normalising (a zero v gives the identity).
    """
    n = norm(v)[..., None]
    d = v / np.maximum(n, _EPS)
    ref = np.broadcast_to(reference, d.shape)
    rxd = cross(ref, d)
    dot = np.einsum("...i,...i->...", ref, d)[..., None]
    # Half-angle form: q = (1 + r.d, r x d) / norm, stable except at r.d = -1.
    q = np.concatenate([1.0 + dot, rxd], axis=-1)
    opposite = (1.0 + dot[..., 0]) < 1e-9
    if np.any(opposite):
        r_opp = ref[opposite]
        helper = np.where(np.abs(r_opp[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        axis = cross(r_opp, helper)
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        q[opposite] = np.concatenate([np.zeros((axis.shape[0], 1)), axis], axis=-1)
    zero = n[..., 0] < _EPS
    if np.any(zero):
        q[zero] = [1.0, 0.0, 0.0, 0.0]
    return normalize(q)


def angle_from_reference(q: F64) -> F64:
    """theta of Eq. 15: the rotation angle of unit quaternions, in [0, pi]."""
    out: F64 = 2.0 * np.arctan2(norm(q[..., 1:]), np.abs(q[..., 0]))
    return out


def axis(q: F64) -> F64:
    """The unit rotation axis m of Eq. 12 (zero where the rotation is the identity)."""
    s = q[..., 1:] * np.sign(np.where(q[..., :1] < 0, -1.0, 1.0))
    n = norm(s)[..., None]
    out: F64 = np.where(n > 1e-9, s / np.maximum(n, 1e-9), 0.0)
    return out


def angle_between(a: F64, b: F64) -> F64:
    """The angle of the rotation taking ``a`` to ``b``, in [0, pi] radians."""
    d = np.abs(np.sum(a * b, axis=-1))
    out: F64 = 2.0 * np.arccos(np.clip(d, 0.0, 1.0))
    return out


def to_matrix(q: F64) -> F64:
    """``(..., 4)`` unit quaternions -> ``(..., 3, 3)`` rotation matrices."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(R: F64) -> F64:
    """``(3, 3)`` rotation matrix -> unit quaternion with w >= 0 (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"rotation matrix must be (3, 3), got {m.shape}")
    tr = np.trace(m)
    candidates = np.array([tr, m[0, 0], m[1, 1], m[2, 2]])
    i = int(np.argmax(candidates))
    if i == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif i == 1:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif i == 2:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = normalize(np.array(q))
    return -out if out[0] < 0 else out


def average(quaternions: F64, weights: F64 | None = None) -> F64:
    """The rotation average of ``(N, 4)`` quaternions: the principal eigenvector of sum w q q^T.

    Insensitive to the sign of each input; the result has w >= 0.
    """
    q = np.asarray(quaternions, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] == 0:
        raise ValueError(f"quaternions must be (N, 4) with N >= 1, got {q.shape}")
    w = np.ones(q.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    M = (q * w[:, None]).T @ q
    _, vecs = np.linalg.eigh(M)
    out: F64 = vecs[:, -1]
    return -out if out[0] < 0 else out
