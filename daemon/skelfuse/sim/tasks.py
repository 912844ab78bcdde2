"""Motions with ground truth: the paper's static and dynamic tasks, and real BVH motion.

A :class:`Motion` samples the body and the robot at a steady rate; cameras interpolate
it at their own frame times.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from skelfuse.sim import bvh, robot
from skelfuse.sim.body import Extra, PersonShape, pose
from skelfuse.skeleton import Joint

F64 = NDArray[np.float64]
RATE_HZ = 60.0
ROBOT_BASE = np.array([0.0, 0.0, 0.75])
"""The arm stands on a table; world z = 0 is the floor."""
FACING_ROBOT = -np.pi / 2
"""The person faces -y, towards the robot and the cameras."""


@dataclass(frozen=True, slots=True)
class Motion:
    """Sampled ground truth of one task."""

    name: str
    times: F64
    """``(N,)`` seconds from 0."""
    body: F64
    """``(N, P, 3)`` body points, world frame, metres."""
    robot_joints: F64
    """``(N, 6)`` robot joint angles, radians."""
    target: F64
    """``(N, 3)`` the point the test wrist touches (NaN where none)."""
    test_wrist: NDArray[np.int64]
    """``(N,)`` :class:`Joint` of the wrist under test, -1 where none."""
    evaluate: NDArray[np.bool_]
    """``(N,)`` samples that count in the wrist-error statistics (touch holds, tracking)."""
    position: NDArray[np.int64]
    """``(N,)`` Table 2 position (1..8) of the robot, 0 while it moves between them."""

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def window(self, start: int, stop: int) -> Motion:
        """Samples ``start:stop`` as a motion of its own, its clock starting at 0."""
        s = slice(start, stop)
        return Motion(
            self.name,
            self.times[s] - self.times[start],
            self.body[s],
            self.robot_joints[s],
            self.target[s],
            self.test_wrist[s],
            self.evaluate[s],
            self.position[s],
        )

    def at(self, t: float) -> tuple[F64, F64, int]:
        """Body points and robot joints at ``t`` (linear interpolation) and the sample index."""
        x = t * RATE_HZ
        i = min(max(int(x), 0), self.times.size - 2)
        f = min(max(x - i, 0.0), 1.0)
        body = (1 - f) * self.body[i] + f * self.body[i + 1]
        rj = (1 - f) * self.robot_joints[i] + f * self.robot_joints[i + 1]
        return body, rj, i if f < 0.5 else i + 1


def _smooth(s: F64) -> F64:
    s = np.clip(s, 0.0, 1.0)
    out: F64 = s * s * (3.0 - 2.0 * s)
    return out


def stance(target: F64, side: float, crossing: bool, shape: PersonShape) -> tuple[F64, float]:
    """Where the person stands to touch ``target`` with one wrist, and the body's lean.

    ``side`` +1 for the left wrist, -1 for the right. Extended: the target lies just
    outside the test shoulder; crossing: the arm reaches across the torso.
    """
    left = np.array([-np.sin(FACING_ROBOT), np.cos(FACING_ROBOT), 0.0])
    lateral = -0.15 * side if crossing else (shape.half_shoulder + 0.10) * side
    shoulder_z = shape.pelvis_height + shape.torso
    dz = float(target[2] - shoulder_z)
    lean = 0.25 if dz < -0.3 else 0.1
    reach = 0.86 * (shape.upper_arm + shape.forearm)
    dx = abs(lateral - shape.half_shoulder * side)  # target's offset from the test shoulder
    forward = np.sqrt(max(reach * reach - dx * dx - dz * dz, 0.05**2))
    fwd = np.array([np.cos(FACING_ROBOT), np.sin(FACING_ROBOT), 0.0])
    pelvis = (
        target[:2] - lateral * left[:2] - forward * fwd[:2] - np.sin(lean) * shape.torso * fwd[:2]
    )
    return pelvis, lean


def _rest_body(shape: PersonShape, xy: F64, lean: float, sway: F64) -> F64:
    return pose(shape, xy, FACING_ROBOT, lean * 0.3, sway=sway)


class _Builder:
    def __init__(self, name: str, shape: PersonShape, rng: np.random.Generator) -> None:
        self.name, self.shape, self.rng = name, shape, rng
        self.body: list[F64] = []
        self.robot: list[F64] = []
        self.target: list[F64] = []
        self.wrist: list[int] = []
        self.eval: list[bool] = []
        self.position: list[int] = []
        self.sway_phase = rng.uniform(0, 2 * np.pi, 3)

    def sway(self) -> F64:
        t = len(self.body) / RATE_HZ
        offset: F64 = 0.01 * np.sin(2 * np.pi * np.array([0.23, 0.31, 0.0]) * t + self.sway_phase)
        return offset

    def add(self, body: F64, rj: F64, target: F64 | None, wrist: int, ev: bool, pos: int) -> None:
        self.body.append(body)
        self.robot.append(rj)
        self.target.append(np.full(3, np.nan) if target is None else target)
        self.wrist.append(wrist)
        self.eval.append(ev)
        self.position.append(pos)

    def motion(self) -> Motion:
        n = len(self.body)
        return Motion(
            self.name,
            np.arange(n) / RATE_HZ,
            np.array(self.body),
            np.array(self.robot),
            np.array(self.target),
            np.array(self.wrist, dtype=np.int64),
            np.array(self.eval, dtype=bool),
            np.array(self.position, dtype=np.int64),
        )


def _samples(seconds: float) -> int:
    return max(1, round(seconds * RATE_HZ))


def static_task(
    touches_per_wrist: int = 50,
    positions: tuple[int, ...] = tuple(range(1, 9)),
    shape: PersonShape | None = None,
    seed: int = 0,
) -> Motion:
    """The static task: each wrist touches the tool tip at each Table 2 position, holding.

    Touches alternate between crossing the arm over the torso and extending it; between
    touches the arm hangs and the person steps to the next stance. Evaluated: the holds.
    """
    shape = shape or PersonShape()
    rng = np.random.default_rng(seed)
    b = _Builder("static", shape, rng)
    xy = np.array([0.0, 1.1])
    lean = 0.0
    prev_rj = np.array(robot.TABLE2_JOINTS[positions[0]])
    for pos in positions:
        rj = np.array(robot.TABLE2_JOINTS[pos])
        n = _samples(1.5)
        for k in range(n):  # the robot moves to the next position, the person rests
            sr = _smooth(np.array((k + 1) / n))
            b.add(
                _rest_body(shape, xy, lean, b.sway()),
                prev_rj + sr * (rj - prev_rj),
                None,
                -1,
                False,
                0,
            )
        prev_rj = rj
        target = robot.tool_tip(rj, ROBOT_BASE)
        for wrist, side in ((Joint.LEFT_WRIST, 1.0), (Joint.RIGHT_WRIST, -1.0)):
            for touch in range(touches_per_wrist):
                crossing = touch % 2 == 1
                new_xy, new_lean = stance(target, side, crossing, shape)
                new_xy = new_xy + rng.normal(0.0, 0.02, 2)
                n = _samples(0.8)
                for k in range(n):  # step to the stance
                    s = float(_smooth(np.array((k + 1) / n)))
                    body = _rest_body(
                        shape, xy + s * (new_xy - xy), lean + s * (new_lean - lean), b.sway()
                    )
                    b.add(body, rj, None, -1, False, pos)
                xy, lean = new_xy, new_lean
                rest = _rest_body(shape, xy, lean, b.sway())
                start = rest[wrist].copy()
                for phase, seconds in (("reach", 0.7), ("hold", 0.6), ("back", 0.7)):
                    n = _samples(seconds)
                    for k in range(n):
                        s = float(_smooth(np.array((k + 1) / n)))
                        if phase == "reach":
                            w = start + s * (target - start)
                        elif phase == "hold":
                            w = target + rng.normal(0.0, 0.002, 3)
                        else:
                            w = target + s * (start - target)
                        arm = {"left_target" if side > 0 else "right_target": w}
                        body = pose(shape, xy, FACING_ROBOT, lean, sway=b.sway(), **arm)
                        hold = phase == "hold" and k >= n // 3
                        b.add(body, rj, target, int(wrist), hold, pos)
    return b.motion()


def dynamic_task(
    cycles_131: int = 20,
    cycles_14631: int = 10,
    shape: PersonShape | None = None,
    seed: int = 0,
    segment_s: float = 2.5,
) -> Motion:
    """The dynamic task: the wrist rides on the tool tip through 1-3-1 and 1-4-6-3-1 cycles."""
    shape = shape or PersonShape()
    rng = np.random.default_rng(seed)
    b = _Builder("dynamic", shape, rng)
    route = [1] + [3, 1] * cycles_131 + [4, 6, 3, 1] * cycles_14631
    for wrist, side in ((Joint.LEFT_WRIST, 1.0), (Joint.RIGHT_WRIST, -1.0)):
        arm_key = "left_target" if side > 0 else "right_target"
        if side < 0:
            _switch_wrists(b, shape, np.array(robot.TABLE2_JOINTS[route[0]]))
        for a, c in itertools.pairwise(route):
            qa, qc = np.array(robot.TABLE2_JOINTS[a]), np.array(robot.TABLE2_JOINTS[c])
            n = _samples(segment_s)
            for k in range(n):
                s = float(_smooth(np.array((k + 1) / n)))
                rj = qa + s * (qc - qa)
                tip = robot.tool_tip(rj, ROBOT_BASE)
                xy, lean = stance(tip, side, False, shape)
                body = pose(shape, xy, FACING_ROBOT, lean, sway=b.sway(), **{arm_key: tip})
                b.add(body, rj, tip, int(wrist), True, c if k == n - 1 else 0)
    return b.motion()


def _switch_wrists(b: _Builder, shape: PersonShape, rj: F64, seconds: float = 1.5) -> None:
    """The person steps from the left wrist's stance at the tool tip to the right wrist's,
    the left hand leaving the tip as the right one reaches it (not scored): a real person
    moves between the two halves of the task, where the truth would otherwise jump."""
    tip = robot.tool_tip(rj, ROBOT_BASE)
    (xy_l, lean_l), (xy_r, lean_r) = (stance(tip, s, False, shape) for s in (1.0, -1.0))
    n = _samples(seconds)
    for k in range(n):
        s = float(_smooth(np.array((k + 1) / n)))
        xy, lean = xy_l + s * (xy_r - xy_l), lean_l + s * (lean_r - lean_l)
        rest = pose(shape, xy, FACING_ROBOT, lean)
        left = tip + s * (rest[Joint.LEFT_WRIST] - tip)
        right = rest[Joint.RIGHT_WRIST] + s * (tip - rest[Joint.RIGHT_WRIST])
        body = pose(
            shape, xy, FACING_ROBOT, lean, sway=b.sway(), left_target=left, right_target=right
        )
        b.add(body, rj, None, -1, False, 0)


def bvh_task(
    path: Path, robot_route: tuple[int, ...] = (1, 3), seed: int = 0, min_seconds: float = 10.0
) -> Motion:
    """Real human motion from a BVH clip, performed in front of the robot while it cycles.

    The clip's travel (the straight-line trend of the pelvis over the clip) is taken out,
    so a walk becomes a walk on the spot at the person's place (y = 1.1 m) and stays in
    the cameras' view; everything else (limbs, sway, turns) is the recorded motion. The
    clip is turned so that the person faces the robot on average. Clips
    shorter than ``min_seconds`` play forwards then backwards until long enough (long
    enough for the link lengths to be captured). Every sample is evaluated.
    """
    clip = bvh.load(path)
    points = bvh.body_points(clip)
    step = max(1, round(1.0 / (clip.frame_time_s * RATE_HZ)))
    points = points[::step]
    n0 = points.shape[0]
    xy = points[:, Joint.PELVIS, :2]
    frame_index = np.arange(n0, dtype=np.float64)
    A = np.column_stack([np.ones(n0), frame_index])
    coef, *_ = np.linalg.lstsq(A, xy, rcond=None)
    trend = A @ coef
    left = (points[:, Joint.LEFT_HIP] - points[:, Joint.RIGHT_HIP]).mean(axis=0)
    facing = np.cross(left, [0.0, 0.0, 1.0])  # left = z x facing
    turn = FACING_ROBOT - float(np.arctan2(facing[1], facing[0]))
    c, s = np.cos(turn), np.sin(turn)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    shift = np.zeros((n0, 1, 3))
    shift[:, 0, :2] = trend
    body = (points - shift) @ R.T + np.array([0.0, 1.1, 0.0])
    while body.shape[0] < min_seconds * RATE_HZ:
        body = np.concatenate([body, body[::-1][1:]], axis=0)
    n = body.shape[0]
    route = list(robot_route) * (n // _samples(2.5) + 2)
    rjs = []
    for i in range(n):
        seg, k = divmod(i, _samples(2.5))
        qa, qc = (
            np.array(robot.TABLE2_JOINTS[route[seg]]),
            np.array(robot.TABLE2_JOINTS[route[seg + 1]]),
        )
        rjs.append(qa + float(_smooth(np.array(k / _samples(2.5)))) * (qc - qa))
    return Motion(
        f"bvh:{path.stem}",
        np.arange(n) / RATE_HZ,
        body,
        np.array(rjs),
        np.full((n, 3), np.nan),
        np.full(n, -1, dtype=np.int64),
        np.ones(n, dtype=bool),
        np.zeros(n, dtype=np.int64),
    )


# --- walking people ----------------------------------------------------------------------
ROBOT_REST_JOINTS = np.array([1.57, 0.3, 0.3, 0.0, 0.3, 0.0])
"""The arm at rest, pointing away from the people."""


def motion_of(name: str, bodies: list[F64], robot_joints: list[F64] | None = None) -> Motion:
    """A motion of body samples at :data:`RATE_HZ` (the robot at rest unless given), with
    no touch targets."""
    n = len(bodies)
    rj = np.array(robot_joints) if robot_joints is not None else np.tile(ROBOT_REST_JOINTS, (n, 1))
    none = np.full(n, -1, dtype=np.int64)
    return Motion(
        name,
        np.arange(n) / RATE_HZ,
        np.array(bodies),
        rj,
        np.full((n, 3), np.nan),
        none,
        np.zeros(n, bool),
        np.zeros(n, np.int64),
    )


def walk_path(points: list[tuple[float, float]], speed: float, dwell: list[float]) -> list[F64]:
    """Pelvis xy samples walking through ``points`` at ``speed``, dwelling at each."""
    out: list[F64] = []
    for i, p in enumerate(points):
        out += [np.array(p, float)] * max(1, int(dwell[i] * RATE_HZ))
        if i + 1 < len(points):
            a, b = np.array(p, float), np.array(points[i + 1], float)
            n = max(1, int(np.linalg.norm(b - a) / speed * RATE_HZ))
            out += [a + (b - a) * (k + 1) / n for k in range(n)]
    return out


FULL_PACE_M_S = 1.2
"""An adult's walking pace (the walks' default speed): the stride is full from here on."""
STRIDE_M = 1.4
"""Distance walked per gait cycle (two steps of 0.7 m at :data:`FULL_PACE_M_S`)."""
FOOT_SWING_M = 0.35
"""How far an ankle swings ahead of and behind the hip at a full walking pace (CMU 02_01,
a walk: 0.36 m at its 95th percentile)."""


def walk_motion(
    name: str,
    points: list[tuple[float, float]],
    dwell: list[float],
    rng: np.random.Generator,
    speed: float = FULL_PACE_M_S,
) -> Motion:
    """A person walking through ``points`` (pelvis xy) facing the robot, swaying a little."""
    return motion_of(name, _walking(walk_path(points, speed, dwell), rng))


def _walking(xy: list[F64], rng: np.random.Generator) -> list[F64]:
    """Body points along pelvis positions ``xy`` (one per sample), facing the robot; the
    legs stride along the way walked, the ankles swinging ahead of and behind the hips
    (less at a slow pace, not at all standing)."""
    shape = PersonShape()
    sway = rng.uniform(0, 2 * np.pi, 2)
    path = np.array(xy, dtype=np.float64).reshape(-1, 2)
    step = np.diff(path, axis=0, prepend=path[:1])
    walked = np.linalg.norm(step, axis=1)
    phase = 2 * np.pi * np.cumsum(walked) / STRIDE_M
    bodies = []
    heading = np.zeros(2)
    pace = 0.0
    for k, p in enumerate(xy):
        s = 0.01 * np.sin(2 * np.pi * np.array([0.23, 0.31]) * k / RATE_HZ + sway)
        body = pose(shape, p, FACING_ROBOT, 0.05, sway=np.array([s[0], s[1], 0.0]))
        speed = float(walked[k]) * RATE_HZ
        if speed > 1e-6:
            heading = step[k] / walked[k]
        pace += 0.1 * (min(speed / FULL_PACE_M_S, 1.0) - pace)  # grows and fades with pace
        swing = FOOT_SWING_M * pace * np.sin(phase[k])
        for ahead, knee, ankle in (
            (swing, Extra.LEFT_KNEE, Extra.LEFT_ANKLE),
            (-swing, Extra.RIGHT_KNEE, Extra.RIGHT_ANKLE),
        ):
            body[ankle, :2] += ahead * heading
            body[knee, :2] += 0.5 * ahead * heading
        bodies.append(body)
    return bodies


def passer_by(k: int, samples: int, seed: int = 0) -> Motion:
    """Person ``k`` (1, 2, ...) of a busy cell: walks across behind the worker and back,
    0.6 m further from the robot than person ``k - 1`` and the other way, so that
    neighbours pass each other and hide each other from the cameras; ``samples`` long."""
    rng = np.random.default_rng([seed, 7, k])
    y = 1.9 + 0.6 * (k - 1)
    ends = [(-2.2, y), (2.2, y)] if k % 2 else [(2.2, y), (-2.2, y)]
    loop = walk_path([*ends, ends[0]], 0.9 + 0.1 * k, [0.8, 0.8, 0.0])
    xy = (loop * (samples // len(loop) + 1))[:samples]
    return motion_of(f"passer_{k}", _walking(xy, rng))
