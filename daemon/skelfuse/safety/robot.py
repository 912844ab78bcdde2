"""The robot for separation monitoring: capsules between its link end points, and the
``skelfuse/<cell>/robot/state`` message that carries them."""

from __future__ import annotations

import hashlib
import hmac
import json
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.configcheck import is_number
from skelfuse.jsonin import CONTROL_LIMIT, PayloadError, load_json, quote
from skelfuse.safety.settings import MAX_RADIUS_M, MAX_ROBOT_SPEED_M_S, Bounds, RobotConfig

F64 = NDArray[np.float64]

MAX_ROBOT_POINTS = 64
"""Link end points of one robot state at most (a 6-axis arm needs 7)."""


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
    return RobotState(
        now, np.asarray(robot.points, dtype=np.float64), np.asarray(robot.radii, dtype=np.float64)
    )


def robot_mac(secret: bytes, cell: str, body: dict[str, object]) -> str:
    """HMAC-SHA256 over ``robot\n<cell>\n`` + the state without ``mac`` as sorted compact JSON."""
    text = json.dumps(
        {k: v for k, v in body.items() if k != "mac"}, sort_keys=True, separators=(",", ":")
    )
    return hmac.new(secret, f"robot\n{cell}\n{text}".encode(), hashlib.sha256).hexdigest()


def parse_robot_state(
    payload: str | bytes,
    source: str,
    bounds: Bounds | None = None,
    signed_by: tuple[bytes, str] | None = None,
) -> RobotState:
    """A robot state message: ``{"t", "points": [[x, y, z], ...], "radii": [...], "speed"?}``.

    Raises ValueError (a :class:`~skelfuse.jsonin.PayloadError`) naming the source and the
    field on anything else: points outside ``bounds``, radii over 2 m, a speed over 10 m/s.
    """
    msg = load_json(payload, source, CONTROL_LIMIT)
    if not isinstance(msg, dict):
        raise PayloadError(f"{source}: expected a JSON object with t, points and radii")
    if signed_by is not None:
        secret, cell = signed_by
        mac = msg.get("mac")
        if not isinstance(mac, str):
            raise PayloadError(
                f"{source}: field 'mac': expected the state's HMAC "
                "([robot] secret_file is set), got none",
                "unsigned",
            )
        if not hmac.compare_digest(mac.lower(), robot_mac(secret, cell, msg)):
            raise PayloadError(f"{source}: field 'mac': wrong mac", "wrong-mac")
    t, pts, radii, speed = msg.get("t"), msg.get("points"), msg.get("radii"), msg.get("speed")
    if not is_number(t):
        raise PayloadError(f"{source}: field 't': expected Unix seconds, got {quote(t)}")
    if not (
        isinstance(pts, list)
        and 2 <= len(pts) <= MAX_ROBOT_POINTS
        and all(isinstance(p, list) and len(p) == 3 and all(is_number(v) for v in p) for p in pts)
    ):
        raise PayloadError(
            f"{source}: field 'points': expected 2..{MAX_ROBOT_POINTS} [x, y, z], got {quote(pts)}"
        )
    if not (
        isinstance(radii, list)
        and len(radii) == len(pts) - 1
        and all(is_number(r) and 0 <= r <= MAX_RADIUS_M for r in radii)
    ):
        raise PayloadError(
            f"{source}: field 'radii': expected {len(pts) - 1} radii 0..{MAX_RADIUS_M} m "
            f"(one per segment), got {quote(radii)}"
        )
    if speed is not None and not (is_number(speed) and 0 <= speed <= MAX_ROBOT_SPEED_M_S):
        raise PayloadError(
            f"{source}: field 'speed': expected 0..{MAX_ROBOT_SPEED_M_S} m/s, got {quote(speed)}",
            "out-of-bounds",
        )
    if bounds is not None:
        out = bounds.outside(pts)
        if out.any():
            i = int(np.flatnonzero(out)[0])
            raise PayloadError(
                f"{source}: field 'points[{i}]': expected {bounds.describe()}, got {quote(pts[i])}",
                "out-of-bounds",
            )
    return RobotState(
        float(t),
        np.asarray(pts, dtype=np.float64),
        np.asarray(radii, dtype=np.float64),
        None if speed is None else float(speed),
    )
