"""Per frame: from what the daemon knows to a state per zone, for separation and overall.

The judge is the pure core of the safety stage (a clock comes in as ``now``). Its order:

1. **Can the daemon vouch?** (:func:`skelfuse.safety.assessment.assess`): start-up, every
   camera stale, no calibration, an internal error -> every zone UNKNOWN.
2. **Is the picture consistent?** A person in view whom fusion cannot place (still
   capturing link lengths, or lost by the fuser), or cameras whose views of the pelvis
   disagree by more than ``[safety] disagreement_m`` (two people, or a camera that moved)
   -> every zone UNKNOWN. Separation monitoring on and the robot state stale -> UNKNOWN.
3. **Where is the person?** The body capsules (:mod:`skelfuse.safety.body`) inflated by the
   frame's uncertainty margin; each zone's distance to them: entered (<= 0) is STOP in a
   protective zone and WARN in a warning zone; near is within the warning margin.
   Nobody in view: CLEAR, unless someone was lost there (the flags' memory).
4. **Separation** (ISO/TS 15066): STOP under S_p, WARN under S_p + the warning margin.
5. **Flags** (:mod:`skelfuse.safety.flags`): assert at once, hold, latch, lost-inside.

The overall state is the worst of the zones and the separation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.fusion.fuser import EXTRAPOLATED, Fuser
from skelfuse.observation import FusedFrame
from skelfuse.safety.assessment import Assessment, assess
from skelfuse.safety.body import person_capsules, uncertainty_margin
from skelfuse.safety.flags import Evidence, ZoneFlags
from skelfuse.safety.robot import RobotState
from skelfuse.safety.separation import capsule_separation, protective_distance
from skelfuse.safety.settings import SafetyConfig, ZoneConfig
from skelfuse.safety.states import SafetyState
from skelfuse.safety.zones import capsules_to_zone
from skelfuse.skeleton import Joint

F64 = NDArray[np.float64]
I64 = NDArray[np.intp]

SEPARATION = "separation"
"""The flag name of speed and separation monitoring (not a zone: no telegram zone slot)."""


@dataclass(frozen=True, slots=True)
class SafetyReport:
    """What the outputs say about one instant."""

    state: SafetyState
    zone_set: str
    zone_set_index: int
    zones: tuple[tuple[str, SafetyState, float | None], ...]
    """Per zone of the active set, config order: name, state, distance (m; 0 inside;
    None when unknown or nobody is in view)."""
    separation_m: float | None = None
    required_m: float | None = None
    latched: tuple[str, ...] = ()
    reason: str = "ok"
    fail_safe: bool = False
    """UNKNOWN because the daemon cannot vouch (not because of what it saw)."""
    persons: int | None = None
    """People placed in view (telegram version 2's byte 25); None: cannot say."""

    def to_dict(self) -> dict[str, Any]:
        """The body of the ``skelfuse.zones/1`` message (without ``seq`` and ``t``)."""
        return {
            "zone_set": self.zone_set,
            "state": self.state.name.lower(),
            "zones": [
                {
                    "name": n,
                    "state": s.name.lower(),
                    "distance_m": None if d is None else round(d, 4),
                }
                for n, s, d in self.zones
            ],
            "separation_m": None if self.separation_m is None else round(self.separation_m, 4),
            "required_separation_m": None if self.required_m is None else round(self.required_m, 4),
            "latched": list(self.latched),
            "reason": self.reason,
        }


@dataclass
class FrameFacts:
    """Everything the judge needs of one instant, gathered by the daemon."""

    now: float
    """Unix seconds (the observations' clock)."""
    assessment: Assessment
    joints: F64 | None
    """The fused world joints when the fused frame is valid, else None."""
    reach: tuple[I64, F64] | None = None
    """:meth:`FusedFrame.reach` of a valid frame: joints beyond a link extrapolated too
    long count as balls round their anchors (None: every joint vouched for)."""
    extrapolated_links: int = 0
    placed_age_s: float = 0.0
    """How long ago the fused root was last measured (an extrapolated root has moved on
    by up to the approach speed times this, however fresh the cameras' frames)."""
    views: dict[str, F64] = field(default_factory=dict)
    """Fresh cameras' newest world joints ``(J, 3)`` (NaN = not seen)."""
    robot: RobotState | None = None
    human_speed_m_s: float = 0.0
    """Measured speed of the person (fastest joint), m/s."""
    crowded: list[str] = field(default_factory=list)
    """Fresh cameras that see more than one person."""
    mono: float | None = None
    """Monotonic seconds for the holds and the flag machine (None: ``now``, offline)."""


def gather_facts(
    now: float,
    fuser: Fuser,
    frame: FusedFrame | None,
    camera_last_t: dict[str, float],
    staleness_s: float,
    robot: RobotState | None = None,
    human_speed_m_s: float = 0.0,
    internal_error: str | None = None,
    crowded: list[str] | None = None,
    cannot_vouch: str | None = None,
    mono: float | None = None,
    uncalibrated: str | None = None,
) -> FrameFacts:
    """The facts of one instant, the same way in the daemon and offline: ``camera_last_t``
    has -inf for cameras the source cannot vouch for; ``uncalibrated``: why the extrinsics
    cannot be trusted (None: calibrated)."""
    valid = frame is not None and frame.valid
    a = assess(
        now=now,
        camera_last_t=camera_last_t,
        staleness_s=staleness_s,
        fused_valid=valid,
        calibrated=uncalibrated is None,
        uncalibrated=uncalibrated,
        extrapolating=bool(frame is not None and valid and EXTRAPOLATED in frame.sources),
        internal_error=internal_error,
        cannot_vouch=cannot_vouch,
    )
    usable = {n for n, t in camera_last_t.items() if np.isfinite(t)}
    views = {n: v for n, v in fuser.camera_views(now - staleness_s).items() if n in usable}
    joints = frame.joints if frame is not None and valid else None
    reach = frame.reach() if frame is not None and valid else None
    extrapolated = 0
    if frame is not None and valid:
        # A link extrapolated too long bounds its joints by their reach (``reach``) and adds
        # no flat margin; the margin stands for the short extrapolations.
        stale = frame.stale_links if frame.stale_links is not None else [False] * len(frame.sources)
        extrapolated = sum(
            s == EXTRAPOLATED and not bool(st) for s, st in zip(frame.sources, stale, strict=True)
        )
    placed_age = max(0.0, now - frame.root_t) if frame is not None and valid else 0.0
    return FrameFacts(
        now,
        a,
        joints,
        reach,
        extrapolated,
        placed_age,
        views,
        robot,
        human_speed_m_s,
        list(crowded or []),
        mono,
    )


class SafetyJudge:
    """Zones of the active set, separation, flags; one :meth:`judge` per telegram.

    The flags are the chain's safety memory (:class:`~skelfuse.safety.chain.SafetyChain`
    carries them from one judge to the next on a reload); a zone-set switch that would
    throw a latch or a lost person away is refused.
    """

    def __init__(
        self, safety: SafetyConfig, zone_set: str | None = None, flags: ZoneFlags | None = None
    ) -> None:
        self.cfg = safety
        self.zone_set = safety.zone_set if zone_set is None else zone_set
        self.flags = flags if flags is not None else self._flags_for(self.zone_set, None)

    def _flags_for(
        self, zone_set: str, old: ZoneFlags | None, keep: set[str] | None = None
    ) -> ZoneFlags:
        zones = self.cfg.zones_of(zone_set)
        names = [z.name for z in zones]
        if self.cfg.robot.enabled:
            names.append(SEPARATION)
        latching = frozenset(z.name for z in zones if z.restart_interlock)
        if old is None:
            return ZoneFlags(names, self.cfg.hold_s, latching)
        return old.carried(names, self.cfg.hold_s, latching, keep or set())

    def zones(self) -> list[ZoneConfig]:
        return self.cfg.zones_of(self.zone_set)

    def holding(self) -> tuple[str, str] | None:
        """(reason, what) when the active set holds memory a switch would lose, else None:
        ``latched`` (a restart interlock) or ``lost-person`` (lost from view near a zone)."""
        if self.flags.latched():
            return "latched", ", ".join(self.flags.latched())
        lost = self.flags.lost_inside()
        if lost or self.flags.lost_unplaced:
            return "lost-person", ", ".join(lost) or "a zone a reload removed"
        return None

    def set_zone_set(self, name: str) -> str | None:
        """Switch the active set; None when done, else why it was refused.

        Refused while the active set holds a latch (``latched``) or a person lost from
        view (``lost-person``); the set switched in starts held (UNKNOWN until its own
        evidence has been clear for the hold time).
        """
        sets = self.cfg.sets()
        if name not in sets:
            return f"no zone set {name!r} (sets: {', '.join(sets) or 'none configured'})"
        if name == self.zone_set:
            return None
        held = self.holding()
        if held is not None:
            why, what = held
            return f"{why}: zone set {self.zone_set!r} holds {what} (reset or see the person first)"
        self.flags = self._flags_for(name, self.flags, keep={SEPARATION})
        self.zone_set = name
        return None

    def reconfigured(self, safety: SafetyConfig) -> SafetyJudge | str:
        """A judge for a reloaded ``safety`` config that keeps this one's memory, or why the
        reload must be refused (it drops or renames a latched zone, so that latch could
        never be reset). The active set stays when the new config still has it."""
        zone_set = self.zone_set if self.zone_set in safety.sets() else safety.zone_set
        new_names = {z.name for z in safety.zones_of(zone_set)}
        if zone_set != self.zone_set and self.holding() is not None:
            why, what = self.holding() or ("", "")
            return f"{why}: the reload drops zone set {self.zone_set!r}, which holds {what}"
        dropped = [n for n in self.flags.latched() if n not in new_names]
        if dropped:
            return (
                f"latched: the reload drops or renames the latched zone(s) "
                f"{', '.join(dropped)} (reset them first)"
            )
        judge = SafetyJudge(safety, zone_set, self.flags)
        keep = new_names | {SEPARATION} if zone_set == self.zone_set else {SEPARATION}
        judge.flags = judge._flags_for(zone_set, self.flags, keep=keep)
        return judge

    def reset(self, zone: str) -> str | None:
        return self.flags.reset(zone)

    # --- one instant -------------------------------------------------------------------
    def _doubt(self, f: FrameFacts) -> str | None:
        """Why every zone must be UNKNOWN now, or None."""
        a = f.assessment
        if a.state is SafetyState.UNKNOWN:
            return a.reason
        if f.crowded:
            return (
                f"more than one person seen by {', '.join(f.crowded)} "
                "(multi-person fusion does not exist yet)"
            )
        seen = [v for v in f.views.values() if np.isfinite(v).any()]
        if f.joints is None and seen:
            return "a person is in view whom fusion cannot place yet"
        pelvis = {
            n: v[Joint.PELVIS] for n, v in f.views.items() if np.isfinite(v[Joint.PELVIS]).all()
        }
        names = sorted(pelvis)
        for i, m in enumerate(names):
            for n in names[i + 1 :]:
                gap = float(np.linalg.norm(pelvis[m] - pelvis[n]))
                if gap > self.cfg.disagreement_m:
                    return (
                        f"cameras {m} and {n} disagree about the person by {gap:.2f} m "
                        "(two people, or a camera moved)"
                    )
        robot = self.cfg.robot
        if robot.enabled and (f.robot is None or f.now - f.robot.t > robot.staleness_ms / 1000.0):
            return "robot state stale" if f.robot is not None else "no robot state yet"
        return None

    def judge(self, f: FrameFacts) -> SafetyReport:
        zones = self.zones()
        doubt = self._doubt(f)
        evidence: dict[str, Evidence] = {}
        distances: dict[str, float | None] = {z.name: None for z in zones}
        separation = required = None
        person = f.joints is not None and doubt is None
        in_view = any(np.isfinite(v).any() for v in f.views.values())
        if doubt is not None:
            # Someone is in view but where is not known: near every zone, so that losing
            # them leaves every zone waiting (lost inside); no data at all: nothing new.
            near = in_view and f.assessment.state is not SafetyState.UNKNOWN
            evidence = {n: Evidence(SafetyState.UNKNOWN, near=near) for n in distances}
            person = near
        else:
            a = f.assessment
            degraded = a.cameras_ok < a.cameras_configured
            age_s = max(a.data_age_ms / 1000.0, f.placed_age_s)
            margin = uncertainty_margin(self.cfg.body, age_s, f.extrapolated_links, degraded)
            caps = (  # no zone in the set: no capsules to check (a tenth of a frame's cost)
                person_capsules(f.joints, self.cfg.body, margin, f.reach)
                if f.joints is not None and zones
                else None
            )
            for z in zones:
                if caps is None:
                    evidence[z.name] = Evidence(SafetyState.CLEAR)
                    continue
                d = capsules_to_zone(*caps, z.shape)
                distances[z.name] = max(d, 0.0)
                entered = SafetyState.STOP if z.level == "protective" else SafetyState.WARN
                evidence[z.name] = Evidence(
                    entered if d <= 0.0 else SafetyState.CLEAR, near=d <= self.cfg.warning_margin_m
                )
            robot = self.cfg.robot
            if robot.enabled and f.robot is not None:
                v_r = f.robot.speed_m_s if f.robot.speed_m_s is not None else robot.speed_m_s
                required, _ = protective_distance(robot, v_r, margin, f.human_speed_m_s)
                if f.joints is not None:
                    bare = person_capsules(f.joints, self.cfg.body, 0.0, f.reach)
                    pts = f.robot.points
                    separation = capsule_separation(*bare, pts[:-1], pts[1:], f.robot.radii)
                    state = (
                        SafetyState.STOP
                        if separation < required
                        else SafetyState.WARN
                        if separation < required + robot.warning_margin_m
                        else SafetyState.CLEAR
                    )
                else:
                    state = SafetyState.CLEAR
                evidence[SEPARATION] = Evidence(state)
        states = self.flags.update(f.now if f.mono is None else f.mono, evidence, person)
        zone_rows = tuple((z.name, states[z.name], distances[z.name]) for z in zones)
        overall = max(states.values(), default=SafetyState.CLEAR)
        if doubt is not None:
            overall = SafetyState.UNKNOWN
        sets = self.cfg.sets()
        index = sets.index(self.zone_set) if self.zone_set in sets else 0
        reason = doubt or (
            f.assessment.reason
            if overall is SafetyState.UNKNOWN and f.assessment.state is SafetyState.UNKNOWN
            else "ok"
        )
        if doubt is None and self.flags.lost_inside():
            reason = "person lost from view in or near " + ", ".join(self.flags.lost_inside())
        elif doubt is None and self.flags.lost_unplaced:
            reason = "person lost from view near a zone the reload removed"
        return SafetyReport(
            overall,
            self.zone_set,
            index,
            zone_rows,
            separation,
            required,
            tuple(self.flags.latched()),
            reason,
            doubt is not None,
            None if doubt is not None else int(f.joints is not None),
        )


def fastest_joint_speed(prev: tuple[float, F64] | None, t: float, joints: F64) -> float:
    """The fastest joint's speed between two fused frames (m/s); 0 without a previous one."""
    if prev is None or t - prev[0] <= 1e-6:
        return 0.0
    d = np.linalg.norm(joints - prev[1], axis=1)
    d = d[np.isfinite(d)]
    return float(d.max() / (t - prev[0])) if d.size else 0.0
