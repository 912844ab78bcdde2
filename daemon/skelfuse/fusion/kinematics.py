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
    lengths: F64 = np.linalg.norm(v, axis=-1)
    finite = np.isfinite(lengths)
    q = quaternion.from_two_vectors(LINK_REFERENCE_AXIS, np.where(finite[..., None], v, 1.0))
    q = np.where(finite[..., None], q, np.nan)
    return q, lengths


def directions(q: F64) -> F64:
    """Unit link directions v_i = q_i r_i q_i^-1 (Eq. 20), ``(..., L, 3)``."""
    return quaternion.rotate(q, np.broadcast_to(LINK_REFERENCE_AXIS, q.shape[:-1] + (3,)))


def offsets_from_pelvis(q: F64, lengths: F64) -> F64:
    """Joint positions relative to the pelvis from ``(L, 4)`` unit quaternions and lengths.

    Walks the chain outwards (Eq. 19): P_distal = P_proximal + l_i v_i. Returns ``(J, 3)``;
    joints not on the chain (the hips) are NaN.
    """
    v = directions(q) * lengths[:, None]
    out = np.full((N_JOINTS, 3), np.nan)
    out[Joint.PELVIS] = 0.0
    for link in CHAIN_ORDER:
        out[LINK_DISTAL[link]] = out[LINK_PROXIMAL[link]] + v[link]
    return out


def forward(pelvis: F64, q: F64, lengths: F64) -> F64:
    """Forward kinematics from the pelvis position (Eqs. 19-20): ``(J, 3)`` joints."""
    return offsets_from_pelvis(q, lengths) + pelvis


assert N_LINKS == len(CHAIN_ORDER)
