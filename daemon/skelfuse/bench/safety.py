"""The safety benchmark: simulated scenarios where the truth is known, per frame and zone.

Scenarios: a person walks into a protective zone; reaches into one with an arm only; is
hidden (no camera sees anyone) while inside; one camera and then all cameras fail while
inside; the robot swings towards a standing person (separation monitoring); a person
walks past outside every zone (false alarms); a person walks across the edges of both
views, through a protective zone at each edge (partly out of frame, joints at the image
border, depth from the background: issue "fast motion", point 4). Each runs through
the daemon's own chain: simulated cameras -> :class:`~skelfuse.safety.chain.SafetyChain`
(camera monitor, fuser, judge, flags: the object the daemon and ``skelfuse fuse`` run),
judged at each observation's arrival and on a 50 ms heartbeat where none arrives, as
the daemon does.

Every fused frame is also compared with the true joints at its capture time: a valid
fused joint more than ``FAR_M`` beyond its radius from the truth, or a joint beyond a
stale link more than ``FAR_M`` outside the reach the frame bounds it by, counts as
``far_joint_frames`` (:func:`unreported_error_m`).

Truth per frame: the simulated body's own capsules (true joints and radii) against each
zone, and against the robot's capsules for S_p (with Z_d = 0 and ISO 13855 speeds). An
output is compared with the truth at the capture time of the newest data behind it, so
a false CLEAR counts from the first fused frame whose data shows the entry.

Availability (issue "availability"): STOP while the truth is clear (frames within a hold
after a true violation not counted), STOP while at least 0.3 m out, UNKNOWN while clear,
and UNKNOWN while clear once everyone in view has been so for 2 s, also over only the
frames in which every person of the scenario is in view (a person hidden from every
camera, or out of every view, may be anywhere the chain must doubt: that part of the
UNKNOWN is the rule, the rest the chain's own doubt).
"""

from __future__ import annotations

import functools
import math
import re
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.bench._report import in_processes, table, write_json
from skelfuse.config import CameraConfig, CellConfig
from skelfuse.fusion.fuser import view_sure
from skelfuse.fusion.params import FusionParams, preset
from skelfuse.geometry import quaternion
from skelfuse.observation import FusedFrame, Observation, people_observation
from skelfuse.safety.chain import SafetyChain
from skelfuse.safety.judge import SafetyReport
from skelfuse.safety.robot import RobotState
from skelfuse.safety.separation import capsule_separation, protective_distance
from skelfuse.safety.settings import RobotConfig, SafetyConfig, ZoneConfig
from skelfuse.safety.states import SafetyState
from skelfuse.safety.zones import Box, capsules_to_zone
from skelfuse.sim import robot as sim_robot
from skelfuse.sim.body import PersonShape, capsules, pose
from skelfuse.sim.cell import SimCell, default_cameras, simulate
from skelfuse.sim.tasks import (
    RATE_HZ,
    ROBOT_BASE,
    ROBOT_REST_JOINTS,
    Motion,
    motion_of,
    passer_by,
    walk_motion,
)
from skelfuse.skeleton import Joint

F64 = NDArray[np.float64]
S = SafetyState
HEARTBEAT_S = 0.05
FACING = -math.pi / 2  # the person faces -y, towards the robot

ZONES = (
    ZoneConfig("robot", "bench", "protective", Box((-0.6, -0.6, 0.0), (0.6, 0.35, 2.2))),
    ZoneConfig("approach", "bench", "warning", Box((-1.0, 0.35, 0.0), (1.0, 0.9, 2.2))),
)
"""The robot's table (protective) and the strip in front of it (warning)."""
ROBOT = RobotConfig(
    source="zenoh",
    speed_m_s=1.0,
    reaction_time_s=0.2,
    stopping_time_s=0.25,
    stopping_distance_m=0.2,
    intrusion_m=0.05,
    robot_uncertainty_m=0.02,
    warning_margin_m=0.3,
    staleness_ms=100.0,
)
EDGE_ZONES = (
    ZoneConfig("edge_left", "bench", "protective", Box((-2.7, 1.45, 0.0), (-1.6, 2.7, 2.2))),
    ZoneConfig("edge_right", "bench", "protective", Box((1.6, 1.45, 0.0), (2.7, 2.7, 2.2))),
)
"""Protective zones where the person leaves the views (beyond x = +-1.6 m the far camera
sees only part of them or nothing): a wild skeleton there would be a false CLEAR."""
FAR_M = 0.5
"""A valid fused joint farther than this from the truth is wild (issue point 4)."""


def unreported_error_m(frame: FusedFrame, truth: F64) -> float:
    """How much farther from the truth a valid fused frame's worst joint is than the frame
    says it may be: a vouched joint's distance from its true place beyond its fused radius
    at the frame's time (:meth:`FusedFrame.radius`; none known: its whole distance), a
    bounded joint's distance outside its reach ball (:meth:`FusedFrame.reach`, grown by
    its anchor's radius, as the safety chain grows it); NaN joints do not count."""
    anchor, reach = frame.reach()
    vouched = anchor == np.arange(anchor.size)
    own = np.nan_to_num(frame.radius(), nan=0.0)
    error = np.maximum(quaternion.norm(frame.joints - truth) - own, 0.0)
    ball = reach + own[anchor]  # round the anchor, itself within its radius
    outside = np.maximum(quaternion.norm(truth - frame.joints[anchor]) - ball, 0.0)
    return float(np.nanmax(np.where(vouched, error, outside)))


REST_JOINTS = ROBOT_REST_JOINTS
"""The arm tucked over its base."""


@dataclass
class Scenario:
    name: str
    motion: Motion
    hidden: list[tuple[float, float]] = field(default_factory=list)
    """Windows (s) in which no camera sees the person (occluded by the robot)."""
    camera_down: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    """Per camera: windows (s) in which it delivers nothing."""
    separation: bool = False
    zones: tuple[ZoneConfig, ...] = ZONES
    others: list[Motion] = field(default_factory=list)
    """More people (people-form lines then): the truth is everyone's, ``hidden`` hides
    person ``hidden_person`` only."""
    hidden_person: int = 0
    cameras: int = 2
    """Simulated cameras (:func:`~skelfuse.sim.cell.default_cameras`): the two beside the
    robot, more round the cell."""


# --- motions ---------------------------------------------------------------------------
def _reach(rng: np.random.Generator, cycles: int) -> Motion:
    """Standing just outside the robot zone, the right hand reaches in and back."""
    shape = PersonShape()
    at = np.array([0.0 + rng.uniform(-0.1, 0.1), 0.82])
    bodies = []
    for _ in range(cycles):
        target = np.array([rng.uniform(-0.2, 0.1), rng.uniform(0.05, 0.25), rng.uniform(0.9, 1.2)])
        rest = pose(shape, at, FACING, 0.05)[Joint.RIGHT_WRIST]  # the relaxed right wrist
        for s in np.concatenate(
            [np.linspace(0, 1, 30), np.ones(30), np.linspace(1, 0, 30), np.zeros(45)]
        ):
            w = rest + s * (target - rest)
            bodies.append(pose(shape, at, FACING, 0.1 * s, right_target=w))
    return motion_of("reach_in", bodies)


def _robot_approach(rng: np.random.Generator, cycles: int) -> tuple[Motion, list[F64]]:
    """A person stands in front of the table, outside every zone; the arm swings
    towards them and back."""
    shape = PersonShape()
    at = np.array([0.0, 1.9])
    bodies, joints = [], []
    for _ in range(cycles):
        reach = rng.uniform(0.9, 1.3)
        for s in np.concatenate(
            [np.linspace(0, 1, 60), np.ones(20), np.linspace(1, 0, 60), np.zeros(40)]
        ):
            bodies.append(pose(shape, at, FACING, 0.05))
            # from pointing away (-y, rest) to pointing at the person (+y), reaching out
            joints.append(np.array([-1.57 + s * 3.14, 0.3 + s * reach, 0.3 - 0.2 * s, 0, 0.3, 0]))
    return motion_of("robot_approach", bodies, joints), joints


def scenarios(seed: int, scale: int) -> list[Scenario]:
    """The six scenarios; ``scale`` repeats each (about 35 s of motion per unit)."""
    rng = np.random.default_rng(seed)
    out = []
    far, inside = (0.9, 1.9), (0.0, 0.15)  # far: in every camera's view, outside all zones
    pts = [far, (0.4, 1.2), inside, (0.4, 1.2)] * scale + [far]
    out.append(
        Scenario("walk_in", walk_motion("walk_in", pts, [1.0, 0.3, 2.0, 0.3] * scale + [1.0], rng))
    )
    out.append(Scenario("reach_in", _reach(rng, 12 * scale)))
    pts = [far, inside] * scale + [far]
    dw = [1.0, 5.0] * scale + [1.0]
    m = walk_motion("hidden_inside", pts, dw, rng)
    hide = [(a + 1.0, a + 4.0) for a, _ in _inside_windows(m)]  # hidden while inside
    out.append(Scenario("hidden_inside", m, hidden=hide))
    m = walk_motion("camera_faults", pts, dw, rng)
    wins = _inside_windows(m)
    out.append(
        Scenario(
            "camera_faults",
            m,
            camera_down={
                "right": [(a + 0.8, a + 4.0) for a, _ in wins],
                "left": [(a + 2.0, a + 3.2) for a, _ in wins],
            },
        )
    )
    m, _ = _robot_approach(rng, 8 * scale)
    out.append(Scenario("robot_approach", m, separation=True))
    past = [(-1.0, 1.75), (1.0, 1.75)] * scale + [(-1.0, 1.75)]
    out.append(Scenario("walk_past", walk_motion("walk_past", past, [0.5] * len(past), rng, 1.0)))
    out.append(Scenario("edge_walk", edge_walk(rng, scale), zones=ZONES + EDGE_ZONES))
    out += people_scenarios(rng, scale)
    return out


def people_scenarios(rng: np.random.Generator, scale: int) -> list[Scenario]:
    """Two people (issue "several people"): a passer-by behind a worker who reaches into
    the robot zone; two people walking past each other outside every zone; two people
    swapping places, one of them then walking into the robot zone; one standing in the
    robot zone hidden by the robot while the other walks into the approach strip; two
    side by side at the edge of the approach strip, stepping in and out in turn."""
    out = []
    worker = _reach(rng, 12 * scale)
    n = worker.times.size
    out.append(
        Scenario("worker_and_passer", worker, others=[passer_by(1, n, int(rng.integers(99)))])
    )
    a = passer_by(1, n // 2, int(rng.integers(99)))
    out.append(
        Scenario("two_walk_past", a, others=[passer_by(2, a.times.size, int(rng.integers(99)))])
    )
    lane_a = [(-0.9, 1.25), (0.9, 1.25), (0.0, 0.15), (-0.9, 1.25)] * scale
    lane_b = [(0.9, 1.85), (-0.9, 1.85), (-0.9, 1.85), (0.9, 1.85)] * scale
    dwell = [1.0, 1.0, 2.0, 1.0] * scale
    a = walk_motion("swap_a", lane_a, dwell, rng, 1.0)
    b = _padded(walk_motion("swap_b", lane_b, dwell, rng, 1.0), a.times.size)
    out.append(Scenario("two_swap", a, others=[b]))
    inside = [(1.6, 1.9), (0.0, 0.15), (0.0, 0.15), (1.6, 1.9)] * scale
    a = walk_motion("hidden_a", inside, [0.5, 6.0, 0.5, 0.5] * scale, rng, 1.2)
    hide = [(w0 + 1.0, w0 + 4.0) for w0, _ in _inside_windows(a)]
    enter = [(-1.6, 1.9), (-0.3, 0.7), (-1.6, 1.9)] * scale
    b = _padded(walk_motion("enter_b", enter, [2.0, 3.0, 1.0] * scale, rng, 1.0), a.times.size)
    out.append(Scenario("enter_while_hidden", a, hidden=hide, others=[b]))
    left = [(-0.3, 1.1), (-0.3, 0.8), (-0.3, 1.1), (-0.3, 1.1)] * scale
    right = [(0.3, 1.1), (0.3, 1.1), (0.3, 0.8), (0.3, 1.1)] * scale
    steps = [1.5, 1.5, 1.5, 1.5] * scale
    a = walk_motion("side_a", left, steps, rng, 0.6)
    b = _padded(walk_motion("side_b", right, steps, rng, 0.6), a.times.size)
    out.append(Scenario("side_by_side", a, others=[b]))
    return out


def _padded(m: Motion, n: int) -> Motion:
    """``m`` cut or held at its last sample to ``n`` samples (to run beside another)."""
    if m.times.size >= n:
        return m.window(0, n)
    bodies = list(m.body) + [m.body[-1]] * (n - m.times.size)
    return motion_of(m.name, bodies)


def edge_walk(rng: np.random.Generator, scale: int) -> Motion:
    """Across the cell from x = -3 m to +3 m and back at 1 m/s, at 1.2, 1.75 and 2.4 m from
    the robot, pausing at each end: out of both views at the ends, partly seen (one camera,
    joints at its border) between."""
    pts: list[tuple[float, float]] = []
    for _ in range(scale):
        for y in (1.2, 1.75, 2.4):
            pts += [(-3.0, y), (3.0, y), (-3.0, y)]
    return walk_motion("edge_walk", pts, [0.5] * len(pts), rng, 1.0)


def _inside_windows(m: Motion) -> list[tuple[float, float]]:
    """Windows (s) where the pelvis is inside the robot zone (by its floor box)."""
    p = m.body[:, 0, :2]
    box = ZONES[0].shape
    assert isinstance(box, Box)
    inside = (p[:, 1] < box.max[1]) & (np.abs(p[:, 0]) < box.max[0])
    wins, start = [], None
    for k, flag in enumerate(inside):
        if flag and start is None:
            start = k
        if not flag and start is not None:
            wins.append((start / RATE_HZ, k / RATE_HZ))
            start = None
    return wins


# --- truth -----------------------------------------------------------------------------
def _truth(
    m: Motion,
    shape: PersonShape,
    separation: bool,
    zones: tuple[ZoneConfig, ...],
    others: list[Motion] | None = None,
) -> tuple[F64, F64]:
    """Per motion sample: the nearest person's true distance to each zone ``(N, Z)`` (m,
    0 inside), and the true separation of the nearest person (m)."""
    n = m.times.size
    distance = np.zeros((n, len(zones)))
    sep = np.full(n, np.inf)
    for k in range(n):
        caps = capsules(m.body[k], shape)
        for other in others or []:
            caps += capsules(other.body[min(k, other.times.size - 1)], shape)
        a = np.array([c[0] for c in caps])
        b = np.array([c[1] for c in caps])
        r = np.array([c[2] for c in caps])
        for zi, z in enumerate(zones):
            distance[k, zi] = max(capsules_to_zone(a, b, r, z.shape), 0.0)
        if separation:
            pts = sim_robot.link_points(m.robot_joints[k], ROBOT_BASE)
            sep[k] = capsule_separation(
                a, b, r, pts[:-1], pts[1:], np.array(sim_robot.LINK_RADII_M)
            )
    return distance, sep


# --- one scenario through the chain ------------------------------------------------------
def _cell_config(
    separation: bool, zones: tuple[ZoneConfig, ...] = ZONES, cameras: int = 2
) -> CellConfig:
    """The bench cell: ``cameras`` default cameras, improved fusion, the zones (and the
    robot for the separation scenario)."""
    cams = tuple(CameraConfig(c.name, c.to_world) for c in default_cameras(cameras))
    robot = ROBOT if separation else RobotConfig()
    safety = SafetyConfig(zones, "bench", 0.5, 0.3, None, 0.5, robot=robot)
    return CellConfig("bench", cams, preset("improved"), safety=safety)


def _in(windows: list[tuple[float, float]], t: float) -> bool:
    return any(a <= t < b for a, b in windows)


def chain_reports(
    cfg: CellConfig,
    events: list[tuple[float, Observation]],
    robot_at: Callable[[float], RobotState] | None = None,
    on_frame: Callable[[int, FusedFrame | None], None] | None = None,
) -> list[tuple[float, float, bool, SafetyReport]]:
    """The daemon's chain over (arrival, observation) events: a verdict at each arrival and
    on a 50 ms heartbeat where none arrives. Rows: (output time, capture time of the
    newest data, is a fused frame, the report). ``on_frame`` sees each event's index and
    what the chain made of it (None: refused)."""
    chain = SafetyChain(cfg)
    rows: list[tuple[float, float, bool, SafetyReport]] = []

    def judge_at(now: float, data_t: float, fused: bool) -> None:
        if robot_at is not None:
            chain.robot_state(robot_at(now), now)
        rows.append((now, data_t, fused, chain.verdict(now, now).report))

    last_out = newest_data = -math.inf
    for k, (arrival, obs) in enumerate(events):
        while math.isfinite(last_out) and arrival - last_out > HEARTBEAT_S:
            last_out += HEARTBEAT_S
            judge_at(last_out, newest_data, False)
        frame = chain.observe(obs, arrival)
        if on_frame is not None:
            on_frame(k, frame)
        newest_data = max(newest_data, obs.t)
        judge_at(arrival, obs.t, True)
        last_out = arrival
    return rows


def run_scenario(sc: Scenario, seed: int) -> dict[str, Any]:
    cfg = _cell_config(sc.separation, sc.zones, sc.cameras)
    cell = SimCell(cameras=tuple(default_cameras(sc.cameras)))
    run = simulate(sc.motion, cell, ["mediapipe_2d"], ["improved"], seed=seed, others=sc.others)[
        ("mediapipe_2d", "improved")
    ]
    distance, sep = _truth(sc.motion, cell.shape, sc.separation, sc.zones, sc.others)
    s_p_true, _ = protective_distance(ROBOT, ROBOT.speed_m_s, 0.0)

    def robot_at(now: float) -> RobotState:
        _, rj, _ = sc.motion.at(max(now - 0.01, 0.0))
        return RobotState(
            now - 0.01,
            sim_robot.link_points(rj, ROBOT_BASE),
            np.array(sim_robot.LINK_RADII_M),
            ROBOT.speed_m_s,
        )

    events, truths = [], []
    everyone = run.people_truth or [(t,) for t in run.truth]
    for obs, arrival, truth in zip(run.observations, run.arrival, everyone, strict=True):
        if _in(sc.camera_down.get(obs.camera, []), obs.t):
            continue
        if _in(sc.hidden, obs.t):
            obs = _hide(obs, sc.hidden_person)
        events.append((arrival, obs))
        truths.append(truth)
    far: list[float] = []
    settled, in_view = _settled(events, 1 + len(sc.others), cfg.fusion)

    def check_frame(k: int, frame: FusedFrame | None) -> None:
        if frame is not None and frame.valid:
            error = min(unreported_error_m(frame, truth) for truth in truths[k])
            if error > FAR_M:
                far.append(error)

    reports = chain_reports(cfg, events, robot_at if sc.separation else None, check_frame)
    rows = [(now, data_t, fused, r.state, r.reason) for now, data_t, fused, r in reports]
    out = _score(sc, rows, distance, sep, s_p_true, run, settled, in_view, cfg.safety)
    out["far_joint_frames"] = len(far)
    out["worst_joint_error_m"] = max(far, default=None)
    return out


def cause_of(reason: str) -> str:
    """A report's reason as a cause to count: ids and figures left out."""
    return re.sub(r"\d+(\.\d+)?", "#", reason)


def _hide(obs: Observation, person: int) -> Observation:
    """The frame without ``person`` (a single-form frame: without anybody)."""
    if obs.people is None:
        return Observation(obs.t, obs.camera, np.full_like(obs.joints, np.nan), None, None)
    kept = [p for p in obs.people if p.track != person]
    return people_observation(obs.t, obs.camera, kept, obs.depth_valid)


SETTLE_S = 2.0
"""UNKNOWN while truly clear counts only once everybody in view has been in view this long
(issue "availability": a newcomer's first seconds are the fusion's to place them)."""
IN_VIEW_GAP_S = 0.2
"""A person unseen by every camera for longer than this has left the view."""
AVAILABILITY_M = 0.3
"""A STOP while the person's nearest point is at least this far outside every protective
zone (and not under S_p, nor within a hold after a true violation) is a stop without
cause."""


def _settled(
    events: list[tuple[float, Observation]], people: int, fusion: FusionParams
) -> tuple[list[bool], list[bool]]:
    """Per event: everyone in view (a camera showed any joint of them within
    :data:`IN_VIEW_GAP_S`) has been in view for at least :data:`SETTLE_S`; and whether
    all ``people`` of the scenario are seen (a camera sure of at least one of their joints
    within :data:`IN_VIEW_GAP_S`, as the chain counts a joint seen: one hidden behind
    somebody is listed at the occluder's depth, unsure), none hidden from every camera or
    out of every view."""
    last: dict[int, float] = {}
    since: dict[int, float] = {}
    sure_at: dict[int, float] = {}
    out = []
    everyone = []
    for _, obs in events:
        views = (
            [(p.track if p.track is not None else 0, p.joints, p.confidence) for p in obs.people]
            if obs.people is not None
            else [(0, obs.joints, obs.confidence)]
        )
        for who, joints, confidence in views:
            listed = np.isfinite(joints).all(axis=1)
            if not listed.any():
                continue
            if obs.t - last.get(who, -math.inf) > IN_VIEW_GAP_S:
                since[who] = obs.t
            last[who] = max(last.get(who, -math.inf), obs.t)
            if view_sure(joints, confidence, fusion).any():
                sure_at[who] = max(sure_at.get(who, -math.inf), obs.t)
        now = [w for w, t in last.items() if obs.t - t <= IN_VIEW_GAP_S]
        out.append(all(obs.t - since[w] >= SETTLE_S for w in now))
        seen = [w for w, t in sure_at.items() if obs.t - t <= IN_VIEW_GAP_S]
        everyone.append(len(seen) == people)
    return out, everyone


def _score(
    sc: Scenario,
    rows: list[Any],
    distance: F64,
    sep: F64,
    s_p: float,
    run: Any,
    settled: list[bool],
    in_view: list[bool],
    safety: SafetyConfig,
) -> dict[str, Any]:
    n = distance.shape[0]
    protective = [zi for zi, z in enumerate(sc.zones) if z.level == "protective"]
    inside = distance <= 0.0
    hold_s = max([safety.hold_of(z) for z in sc.zones], default=safety.hold_s)

    def sample(t: float) -> int:
        return int(min(max(round(t * RATE_HZ), 0), n - 1))

    danger = inside[:, protective].any(axis=1) | (sep < s_p)
    # the time of the last true violation at or before each sample (-inf: none yet)
    last_danger = np.maximum.accumulate(np.where(danger, np.arange(n) / RATE_HZ, -np.inf))
    far_out = distance[:, protective].min(axis=1, initial=np.inf) >= AVAILABILITY_M

    false_clear = false_stop = false_unknown = fused = 0
    stop_far = unknown_settled = settled_clear = unknown_in_view = in_view_clear = 0
    entries: list[float] = []
    latency: list[float] = []
    frames_late: list[int] = []
    timeline = []
    # true entries into the protective zone (or under S_p)
    starts = np.flatnonzero(danger[1:] & ~danger[:-1]) + 1
    entries = list(starts / RATE_HZ)
    # UNKNOWN while clear by cause: the report's reason, and for a zone still held after
    # doubt the doubt that started it ("held after: ...")
    causes: Counter[str] = Counter()
    last_doubt = "start"
    for now, data_t, is_fused, overall, reason in rows:
        held_after = reason.startswith("held")
        if overall is S.UNKNOWN and not held_after:
            last_doubt = cause_of(reason)
        if not math.isfinite(data_t):
            continue
        k = sample(data_t)
        danger_now = bool(danger[k])  # inside a protective zone or under S_p
        timeline.append((now, danger_now, int(overall)))
        if not is_fused:
            continue
        fused += 1
        held = data_t - last_danger[k] <= hold_s  # in the hold after a true violation
        if danger_now and overall in (S.CLEAR, S.WARN):
            false_clear += 1
        if not danger_now and not held and overall is S.STOP:
            false_stop += 1
            stop_far += bool(far_out[k])
        if not danger_now and overall is S.UNKNOWN:
            false_unknown += 1  # the PLC stops too, but because the daemon cannot vouch
            causes[f"held after: {last_doubt}" if held_after else cause_of(reason)] += 1
        if not danger_now and settled[fused - 1]:
            settled_clear += 1
            unknown_settled += overall is S.UNKNOWN
            if in_view[fused - 1]:
                in_view_clear += 1
                unknown_in_view += overall is S.UNKNOWN
    cam_latency = float(
        np.median(np.array(run.arrival) - np.array([o.t for o in run.observations]))
    )
    for t_e in entries:
        first_data = next((i for i, r in enumerate(rows) if r[2] and r[1] >= t_e), None)
        if first_data is None:
            continue
        stop = next(
            (i for i in range(first_data, len(rows)) if rows[i][3] in (S.STOP, S.UNKNOWN)), None
        )
        if stop is None:
            continue
        latency.append(rows[stop][0] - t_e)
        frames_late.append(sum(1 for r in rows[first_data:stop] if r[2]))
    return {
        "scenario": sc.name,
        "fused_frames": fused,
        "false_clear": false_clear,
        "false_stop": false_stop,
        "false_unknown": false_unknown,
        "unknown_causes": dict(causes),
        "stop_far": stop_far,
        "unknown_settled": unknown_settled,
        "settled_clear": settled_clear,
        "unknown_in_view": unknown_in_view,
        "in_view_clear": in_view_clear,
        "entries": len(entries),
        "entry_to_stop_s": latency,
        "fused_frames_late": frames_late,
        "camera_latency_median_s": cam_latency,
        "timeline": timeline,
    }


def run(
    out_dir: Path,
    quick: bool = False,
    seed: int = 0,
    frames: int = 100_000,
    jobs: int = 1,
    cameras: int = 2,
) -> dict[str, Any]:
    """All scenarios, repeated until ``frames`` fused frames (``quick``: one short round),
    each round's scenarios in ``jobs`` processes (the figures do not depend on it), with
    ``cameras`` simulated cameras (2: the benchmark's figures; more: a layout's)."""
    results: list[dict[str, Any]] = []
    tally = _Tally()
    rnd = 0
    scale = 1 if quick else 3
    while True:
        round_of = [replace(sc, cameras=cameras) for sc in scenarios(seed + rnd, scale)]
        names = [sc.name for sc in round_of]
        results += in_processes(
            run_scenario,
            jobs,
            round_of,
            [seed + rnd] * len(round_of),
            done=functools.partial(tally.finished, rnd + 1, names),
        )
        rnd += 1
        if quick or tally.total >= frames:
            break
    return _report(out_dir, results, tally.total)


class _Tally:
    """The fused frames so far, and a progress line per scenario as it finishes."""

    def __init__(self) -> None:
        self.total = 0

    def finished(self, rnd: int, names: list[str], k: int, r: dict[str, Any]) -> None:
        self.total += r["fused_frames"]
        sys.stderr.write(
            f"[safety] round {rnd} {names[k]}: {r['fused_frames']} frames, "
            f"false CLEAR {r['false_clear']}, false STOP {r['false_stop']} "
            f"({self.total} frames in all)\n"
        )


def _shares(counts: Counter[str], frames: int) -> list[tuple[str, float]]:
    """Each cause and its share of the fused frames, largest first (a list: the JSON
    file sorts an object's keys)."""
    return [(k, v / max(frames, 1)) for k, v in counts.most_common()]


def _report(out_dir: Path, results: list[dict[str, Any]], total: int) -> dict[str, Any]:
    names = list(dict.fromkeys(r["scenario"] for r in results))
    summary: dict[str, Any] = {}
    for name in names:
        rs = [r for r in results if r["scenario"] == name]
        lat = [x for r in rs for x in r["entry_to_stop_s"]]
        late = [x for r in rs for x in r["fused_frames_late"]]
        frames = sum(r["fused_frames"] for r in rs)
        summary[name] = {
            "fused_frames": frames,
            "false_clear": sum(r["false_clear"] for r in rs),
            "false_stop": sum(r["false_stop"] for r in rs),
            "false_stop_rate": sum(r["false_stop"] for r in rs) / max(frames, 1),
            "false_unknown_rate": sum(r["false_unknown"] for r in rs) / max(frames, 1),
            "stop_far_rate": sum(r["stop_far"] for r in rs) / max(frames, 1),
            "unknown_settled_rate": sum(r["unknown_settled"] for r in rs)
            / max(sum(r["settled_clear"] for r in rs), 1),
            "unknown_in_view_rate": sum(r["unknown_in_view"] for r in rs)
            / max(sum(r["in_view_clear"] for r in rs), 1),
            "far_joint_frames": sum(r["far_joint_frames"] for r in rs),
            "entries": sum(r["entries"] for r in rs),
            "entry_to_stop_median_ms": float(np.median(lat) * 1e3) if lat else None,
            "entry_to_stop_p99_ms": float(np.percentile(lat, 99) * 1e3) if lat else None,
            "max_fused_frames_late": max(late) if late else None,
            "camera_latency_median_ms": float(
                np.median([r["camera_latency_median_s"] for r in rs]) * 1e3
            ),
            "unknown_causes": _shares(
                sum((Counter(r["unknown_causes"]) for r in rs), Counter()), frames
            ),
        }
    data = {
        "total_fused_frames": total,
        "false_clear": sum(s["false_clear"] for s in summary.values()),
        "far_joint_frames": sum(s["far_joint_frames"] for s in summary.values()),
        "summary": summary,
    }
    rows = [
        [
            n,
            s["fused_frames"],
            s["false_clear"],
            f"{100 * s['false_stop_rate']:.2f} %",
            f"{100 * s['false_unknown_rate']:.2f} %",
            f"{100 * s['stop_far_rate']:.2f} %",
            f"{100 * s['unknown_settled_rate']:.2f} %",
            f"{100 * s['unknown_in_view_rate']:.2f} %",
            s["far_joint_frames"],
            s["entries"],
            _ms(s["entry_to_stop_median_ms"]),
            _ms(s["entry_to_stop_p99_ms"]),
            s["max_fused_frames_late"],
            f"{s['camera_latency_median_ms']:.0f}",
        ]
        for n, s in summary.items()
    ]
    print(
        table(
            [
                "scenario",
                "fused frames",
                "false CLEAR",
                "false STOP",
                "UNKNOWN when clear",
                f"STOP >= {AVAILABILITY_M} m out",
                f"UNKNOWN clear after {SETTLE_S:.0f} s",
                "same, everyone in view",
                f"joint > {FAR_M} m off",
                "entries",
                "entry->STOP median ms",
                "p99 ms",
                "frames late (max)",
                "camera latency ms",
            ],
            rows,
        )
    )
    print(f"\n{total} fused frames in all; false CLEAR: {data['false_clear']}")
    write_json(out_dir / "safety.json", data)
    _plot(out_dir / "safety.png", results)
    print(f"wrote {out_dir / 'safety.json'} and {out_dir / 'safety.png'}")
    return data


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}"


def _plot(path: Path, results: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first: dict[str, dict[str, Any]] = {}
    for r in results:
        first.setdefault(r["scenario"], r)
    fig, axes = plt.subplots(len(first), 1, figsize=(12, 2.0 * len(first)), sharex=False)
    for ax, (name, r) in zip(np.atleast_1d(axes), first.items(), strict=True):
        tl = np.array(r["timeline"], dtype=float)
        if tl.size == 0:
            continue
        t = tl[:, 0] - tl[0, 0]
        ax.fill_between(
            t,
            0,
            3.2 * tl[:, 1],
            step="post",
            color="tab:red",
            alpha=0.2,
            label="truth: inside protective zone / under S_p",
        )
        ax.step(t, tl[:, 2], where="post", color="k", lw=0.8, label="telegram state")
        ax.set_yticks([0, 1, 2, 3], ["CLEAR", "WARN", "STOP", "UNKNOWN"])
        ax.set_title(name, fontsize=9, loc="left")
        ax.set_xlim(0, min(t[-1], 60))
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=7)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
