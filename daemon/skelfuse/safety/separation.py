"""Speed and separation monitoring (ISO/TS 15066): the protective separation distance and
the smallest person-robot capsule distance. Pure numbers."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from skelfuse.safety.settings import RobotConfig

F64 = NDArray[np.float64]

V_HUMAN_M_S = 2.0
V_HUMAN_SLOW_M_S = 1.6
"""ISO 13855: 2.0 m/s; where the separation so computed exceeds 0.5 m, 1.6 m/s with at
least 0.5 m."""
ISO13855_SWITCH_M = 0.5


def protective_distance(
    robot: RobotConfig,
    v_robot: float,
    z_d: float,
    v_human_measured: float = 0.0,
    robot_age_s: float = 0.0,
) -> tuple[float, float]:
    """S_p = v_h (T_r + T_s) + v_r (T_r + robot age) + S_s + C + Z_d + Z_r, and the v_h used.

    T_r runs from the verdict on; what happened before it is in the data's age: the
    person's motion since their data was captured is in Z_d (each capsule's margin), the
    robot's since its state was taken is ``v_r`` x ``robot_age_s``. v_h is 2.0 m/s, or
    1.6 m/s (with S_p at least 0.5 m) where 2.0 m/s gives more than 0.5 m, unless the
    measured human speed is higher, which is then used.
    """
    T_r, T_s = robot.reaction_time_s, robot.stopping_time_s
    rest = (
        v_robot * (T_r + max(robot_age_s, 0.0))
        + robot.stopping_distance_m
        + robot.intrusion_m
        + z_d
        + robot.robot_uncertainty_m
    )

    def s_p(v_h: float) -> float:
        return v_h * (T_r + T_s) + rest

    v_h = V_HUMAN_M_S
    s = s_p(v_h)
    if s > ISO13855_SWITCH_M:
        v_h = V_HUMAN_SLOW_M_S
        s = max(s_p(v_h), ISO13855_SWITCH_M)
    if v_human_measured > v_h:
        v_h = v_human_measured
        s = s_p(v_h)
    return s, v_h


def segment_distances(a0: F64, a1: F64, b0: F64, b1: F64) -> F64:
    """Closest distances between every segment a (``(N, 3)`` ends) and every segment b
    (``(M, 3)``): ``(N, M)``. Exact, including parallel and degenerate (point) segments."""
    d1 = (a1 - a0)[:, None, :]
    d2 = (b1 - b0)[None, :, :]
    r = a0[:, None, :] - b0[None, :, :]
    shape = r.shape[:2]
    a = np.broadcast_to(np.sum(d1 * d1, axis=-1), shape)
    e = np.broadcast_to(np.sum(d2 * d2, axis=-1), shape)
    b = np.sum(d1 * d2, axis=-1)
    c = np.sum(d1 * r, axis=-1)
    f = np.sum(d2 * r, axis=-1)
    eps = 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):  # (Ericson, Real-Time Collision
        denom = a * e - b * b  # Detection, 5.1.9), every case at once
        s = np.where(denom > eps, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        s = np.where(
            t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s)
        )
        t = np.clip(t, 0.0, 1.0)
        # a point (or both): project the other end's segment onto it
        s = np.where(e <= eps, np.clip(-c / a, 0.0, 1.0), s)
        t = np.where(e <= eps, 0.0, t)
        t = np.where(a <= eps, np.clip(f / e, 0.0, 1.0), t)
        s = np.where(a <= eps, 0.0, s)
        both = (a <= eps) & (e <= eps)
        s, t = np.where(both, 0.0, s), np.where(both, 0.0, t)
    p = a0[:, None, :] + s[..., None] * d1
    q = b0[None, :, :] + t[..., None] * d2
    out: F64 = np.linalg.norm(p - q, axis=2)
    return out


def capsule_gaps(pa: F64, pb: F64, pr: F64, ra: F64, rb: F64, rr: F64) -> F64:
    """``(C,)`` each person capsule's (pa, pb, pr) smallest surface distance to the robot
    capsules (ra, rb, rr); 0 where they touch or overlap; inf without robot capsules."""
    if ra.shape[0] == 0:
        return np.full(pa.shape[0], np.inf)
    d = segment_distances(pa, pb, ra, rb) - pr[:, None] - rr[None, :]
    out: F64 = np.maximum(d.min(axis=1), 0.0)
    return out


def capsule_separation(pa: F64, pb: F64, pr: F64, ra: F64, rb: F64, rr: F64) -> float:
    """Smallest surface distance between person capsules (pa, pb, pr) and robot capsules
    (ra, rb, rr); 0 when they touch or overlap; inf when either set is empty."""
    if pa.shape[0] == 0:
        return float("inf")
    return float(capsule_gaps(pa, pb, pr, ra, rb, rr).min())
