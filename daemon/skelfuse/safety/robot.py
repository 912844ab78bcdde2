"""The robot for separation monitoring: capsules between its link end points, and the
``skelfuse/<cell>/robot/state`` message that carries them."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.configcheck import is_number
from skelfuse.safety.settings import RobotConfig

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class RobotState:
    """The robot as capsules between consecutive link end points, world frame."""

    t: float
    """Unix seconds the state was taken."""
    points: F64
    """``(P, 3)`` link end points."""
    radii: F64
    """``(P - 1,)`` capsule radii."""
    speed_m_s: float | None = None


def static_robot(robot: RobotConfig, now: float) -> RobotState:
    """``[robot] source = "static"``: the configured capsules, always current."""
    return RobotState(now, np.asarray(robot.points, dtype=np.float64),
                      np.asarray(robot.radii, dtype=np.float64))  # fmt: skip


def parse_robot_state(payload: str, source: str) -> RobotState:
    """A robot state message: ``{"t", "points": [[x, y, z], ...], "radii": [...], "speed"?}``.

    Raises ValueError naming the source and the field on anything else.
    """
    try:
        msg = json.loads(payload)
    except json.JSONDecodeError as e:
        raise ValueError(f"{source}: not JSON ({e.msg})") from None
    if not isinstance(msg, dict):
        raise ValueError(f"{source}: expected a JSON object with t, points and radii")
    t, pts, radii, speed = msg.get("t"), msg.get("points"), msg.get("radii"), msg.get("speed")
    if not is_number(t):
        raise ValueError(f"{source}: field 't': expected Unix seconds, got {t!r}")
    if not (
        isinstance(pts, list)
        and len(pts) >= 2
        and all(isinstance(p, list) and len(p) == 3 and all(is_number(v) for v in p) for p in pts)
    ):
        raise ValueError(f"{source}: field 'points': expected at least 2 [x, y, z], got {pts!r}")
    if not (
        isinstance(radii, list)
        and len(radii) == len(pts) - 1
        and all(is_number(r) and r >= 0 for r in radii)
    ):
        raise ValueError(
            f"{source}: field 'radii': expected {len(pts) - 1} radii >= 0 "
            f"(one per segment), got {radii!r}"
        )
    if speed is not None and not (is_number(speed) and speed >= 0):
        raise ValueError(f"{source}: field 'speed': expected m/s >= 0, got {speed!r}")
    return RobotState(
        float(t),
        np.asarray(pts, dtype=np.float64),
        np.asarray(radii, dtype=np.float64),
        None if speed is None else float(speed),
    )
