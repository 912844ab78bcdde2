"""Link quaternions and lengths from joints (Eqs. 10-15) and forward kinematics (Eqs. 19-20)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from skelfuse.geometry import quaternion
from skelfuse.skeleton import (
    CHAIN_ORDER,
    LINK_DISTAL,
    LINK_PROXIMAL,
    LINK_REFERENCE_AXIS,
    N_JOINTS,
    N_LINKS,
    Joint,
)

F64 = NDArray[np.float64]


def link_vectors(joints: F64) -> F64:
    """``(..., J, 3)`` joints -> ``(..., L, 3)`` link vectors v = P_distal - P_proximal (Eq. 14)."""
    v: F64 = joints[..., LINK_DISTAL, :] - joints[..., LINK_PROXIMAL, :]
    return v


def inverse(joints: F64) -> tuple[F64, F64]:
    """Joints -> (link quaternions ``(..., L, 4)``, link lengths ``(..., L)``, metres).

    Each quaternion rotates the link's reference axis (:data:`LINK_REFERENCE_AXIS`) onto
    its direction (Eqs. 10-15 with the sign fixed). A link with a NaN end is NaN.
    """
    v = link_vectors(joints)
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    lengths: F64 = np.sqrt(vx * vx + vy * vy + vz * vz)
    # Every reference axis is +z or -z (s = +-1), so q = (|v| + s v_z, -s v_y, s v_x, 0)
    # normalised: the half-angle form of from_two_vectors with r = (0, 0, s).
    s = _REF_SIGN
    w = lengths + s * vz
    qn = np.sqrt(w * w + vx * vx + vy * vy)
    opposite = qn <= 1e-9 * lengths  # NaN compares False: a missing link stays NaN
    inv = 1.0 / np.where(opposite, 1.0, qn)
    q = np.zeros((*w.shape, 4))
    q[..., 0] = w * inv
    q[..., 1] = -s * vy * inv
    q[..., 2] = s * vx * inv
    if np.any(opposite):
        q[opposite] = quaternion.from_two_vectors(
            np.broadcast_to(LINK_REFERENCE_AXIS, v.shape)[opposite], v[opposite]
        )
    return q, lengths


_REF_SIGN: F64 = LINK_REFERENCE_AXIS[:, 2].copy()
assert np.all(np.abs(LINK_REFERENCE_AXIS[:, :2]) == 0.0)
assert np.all(np.abs(_REF_SIGN) == 1.0)


def directions(q: F64) -> F64:
    """Unit link directions v_i = q_i r_i q_i^-1 (Eq. 20), ``(..., L, 3)``.

    With r = (0, 0, s) this is s times the third column of q's rotation matrix.
    """
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty((*q.shape[:-1], 3))
    out[..., 0] = 2.0 * (x * z + w * y)
    out[..., 1] = 2.0 * (y * z - w * x)
    out[..., 2] = 1.0 - 2.0 * (x * x + y * y)
    out *= _REF_SIGN[:, None]
    return out


def _path_matrix() -> F64:
    """``(J, L)``: 1 where link l lies on the chain from the pelvis to joint j, NaN rows for
    joints off the chain, so that offsets = A @ (l_i v_i) walks Eq. 19 in one product."""
    A = np.zeros((N_JOINTS, N_LINKS))
    on_chain = np.zeros(N_JOINTS, dtype=bool)
    on_chain[Joint.PELVIS] = True
    for link in CHAIN_ORDER:
        A[LINK_DISTAL[link]] = A[LINK_PROXIMAL[link]]
        A[LINK_DISTAL[link], link] = 1.0
        on_chain[LINK_DISTAL[link]] = True
    A[~on_chain] = np.nan
    return A


_PATH = _path_matrix()
ON_PATH: NDArray[np.bool_] = np.nan_to_num(_PATH) > 0.0
"""``(J, L)``: link l lies on the chain from the pelvis to joint j."""
PATH_SUM: F64 = ON_PATH.astype(np.float64)
"""``(J, L)``: ``PATH_SUM @ x`` sums a per-link value along each joint's chain."""
PATH_SUM.setflags(write=False)


def reach_bounds(stale: NDArray[np.bool_], lengths: F64) -> tuple[NDArray[np.intp], F64]:
    """Where each joint can still be vouched for when some links are ``stale`` (``(L,)``,
    unmeasured for too long to trust their extrapolation): joint j lies within
    ``radius[j]`` of joint ``anchor[j]``. A joint with no stale link on its path from the
    pelvis is its own anchor (radius 0); beyond the first stale link the anchor is that
    link's proximal joint and the radius the summed lengths from there (an arm cannot reach
    farther than it is long, whatever its extrapolation says). The hips follow the pelvis."""
    anchor = np.arange(N_JOINTS)
    radius = np.zeros(N_JOINTS)
    if not stale.any():
        return anchor, radius
    for link in CHAIN_ORDER:
        p, d = LINK_PROXIMAL[link], LINK_DISTAL[link]
        if stale[link] or anchor[p] != p:
            anchor[d] = anchor[p]
            radius[d] = radius[p] + lengths[link]
    return anchor, radius


def chain_distances(lengths: F64, hip_m: float) -> F64:
    """``(J, J)``: how far apart two joints can be, along the body (the links of lengths
    ``lengths``, each hip ``hip_m`` from the pelvis)."""
    d = np.full((N_JOINTS, N_JOINTS), np.inf)
    np.fill_diagonal(d, 0.0)
    edges = [
        (int(LINK_PROXIMAL[k]), int(LINK_DISTAL[k]), float(lengths[k])) for k in range(N_LINKS)
    ]
    edges += [(int(Joint.PELVIS), int(h), hip_m) for h in (Joint.LEFT_HIP, Joint.RIGHT_HIP)]
    for a, b, w in edges:
        d[a, b] = d[b, a] = min(d[a, b], w)
    for k in range(N_JOINTS):  # Floyd-Warshall on eleven joints
        d = np.minimum(d, d[:, k : k + 1] + d[k : k + 1, :])
    return d


def offsets_from_pelvis(q: F64, lengths: F64) -> F64:
    """Joint positions relative to the pelvis from ``(L, 4)`` unit quaternions and lengths.

    Walks the chain outwards (Eq. 19): P_distal = P_proximal + l_i v_i. Returns ``(J, 3)``;
    joints not on the chain (the hips) are NaN.
    """
    v = directions(q) * lengths[:, None]
    out: F64 = _PATH @ v
    return out


def forward(pelvis: F64, q: F64, lengths: F64) -> F64:
    """Forward kinematics from the pelvis position (Eqs. 19-20): ``(J, 3)`` joints."""
    return offsets_from_pelvis(q, lengths) + pelvis


assert len(CHAIN_ORDER) == N_LINKS
