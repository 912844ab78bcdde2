"""Per frame: from what the daemon knows to a state per zone, for separation and overall.

The judge is the pure core of the safety stage (a clock comes in as ``now``). Its order:

1. **Can the daemon vouch?** (:func:`skelfuse.safety.assessment.assess`): start-up, every
   camera stale, no calibration, an internal error -> every zone UNKNOWN.
2. **Is the picture consistent?** A person in view whom fusion cannot place (single form:
   still capturing link lengths, or lost by the fuser; people form: no pelvis seen, or a
   stray the camera is sure of nothing of), more people than ``[fusion] max_people``,
   two people no camera sees together who stay within a metre (one person seen twice?)
   -> every zone UNKNOWN. Cameras whose views of a person's pelvis disagree by more than
   ``[safety] disagreement_m`` (both forms) are judged as the person being at each place
   (below) and make every zone UNKNOWN only when they disagree about every person both
   see for :data:`MOVED_CAMERA_S` (a camera moved). Separation monitoring on and the
   robot state stale -> UNKNOWN.
3. **Where is everybody?** Each person's body capsules (:mod:`skelfuse.safety.body`)
   inflated by that person's uncertainty margin (people form: a person whose track is not
   confirmed and fused yet is placed by one camera's own view with the degraded margin,
   unseen parts as balls of a large adult's reach; a person whose cameras disagree also
   by each camera's own view, with the degraded margin); each zone's distance to the nearest:
   entered (<= 0) is STOP in a protective zone and WARN in a warning zone; near is within
   the warning margin. Two people too close to tell apart: the zones within the warning
   margin plus :data:`AMBIGUITY_REACH_M` of either are UNKNOWN. Nobody in view: CLEAR,
   unless someone was lost there (the flags' memory).
4. **Separation** (ISO/TS 15066): STOP under S_p, WARN under S_p + the warning margin, for
   the person nearest to it (each with their own margin and speed).
5. **Flags** (:mod:`skelfuse.safety.flags`): assert at once, hold, latch, lost-inside.

The overall state is the worst of the zones and the separation.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.fusion import kinematics
from skelfuse.fusion.crowd import FusedPerson
from skelfuse.fusion.fuser import EXTRAPOLATED, Fuser
from skelfuse.fusion.people import TORSO
from skelfuse.observation import FusedFrame
from skelfuse.safety.assessment import Assessment, assess
from skelfuse.safety.body import (
    APPROACH_SPEED_M_S,
    LARGE_ADULT_HALF_HIP_M,
    LARGE_ADULT_LINKS_M,
    joint_margins,
    person_capsules,
    uncertainty_margin,
)
from skelfuse.safety.flags import SINGLE_FORM_ID, SOMEONE, STRAY, Evidence, ZoneFlags
from skelfuse.safety.robot import RobotState
from skelfuse.safety.separation import capsule_gaps, capsule_separation, protective_distance
from skelfuse.safety.settings import SafetyConfig, ZoneConfig
from skelfuse.safety.states import SafetyState
from skelfuse.safety.zones import capsules_to_zone
from skelfuse.skeleton import CHAIN_ORDER, LINK_DISTAL, LINK_PROXIMAL, N_JOINTS, Joint

F64 = NDArray[np.float64]
REMEMBER_S = 10.0
"""How long the judge remembers where a person was last placed, to tell whether one
placed anew could be them (after 10 s at 2 m/s anyone in a cell could be)."""
Capsules = tuple[F64, F64, F64]
"""Capsules of a person: ends ``(C, 3)`` and ``(C, 3)``, radii ``(C,)``."""
I64 = NDArray[np.intp]

SEPARATION = "separation"
"""The flag name of speed and separation monitoring (not a zone: no telegram zone slot)."""
AMBIGUITY_REACH_M = 0.5
"""How far a skeleton fused from two people mixed up may lie from either (the tracker's
gate): the zones this close to an ambiguous person are UNKNOWN."""
SEEN_LINK_GATE = 0.3
"""A camera's link places a joint the fused skeleton only bounds only if its length, in
the camera's newest frame, lies within this fraction of the fused length: the fusion's
gates passed an earlier frame of it, and the newest may be read at another depth (the
improved preset's length gate, 0.2, and room for a short link's depth noise)."""
MOVED_CAMERA_S = 0.5
"""People form: two cameras whose views of the pelvis disagree by more than ``[safety]
disagreement_m`` about every person both see, in every frame for this long, say that one
of them moved: every zone UNKNOWN. Until then a person whose cameras disagree is judged
at every place a camera puts them (its fused skeleton and each camera's own view)."""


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
    """Confirmed people placed in view (telegram version 2's byte 25); None: cannot say."""
    zone_persons: tuple[tuple[int, ...], ...] = ()
    """Per zone (as ``zones``): ids of the people placed inside it or within its warning
    margin (empty where none, or unknown)."""

    def to_dict(self) -> dict[str, Any]:
        """The body of the ``skelfuse.zones/2`` message (without ``seq`` and ``t``)."""
        near = self.zone_persons or ((),) * len(self.zones)
        return {
            "zone_set": self.zone_set,
            "state": self.state.name.lower(),
            "zones": [
                {
                    "name": n,
                    "state": s.name.lower(),
                    "distance_m": None if d is None else round(d, 4),
                    "persons": list(ids),
                }
                for (n, s, d), ids in zip(self.zones, near, strict=True)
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
    extrapolated_links: int | F64 = 0
    """Per joint: the links on its chain extrapolated (not too long); 0: none."""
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
    people: list[PersonFacts] = field(default_factory=list)
    """The people of people-form lines (the fields above are the single form's person)."""
    crowd_doubt: str | None = None
    """Why the people form cannot be vouched for (too many people, a person seen twice)."""
    radius: F64 | None = None
    """``(J,)`` the single form's fused joints' radii as of ``now`` (None: not known)."""
    sure_views: dict[str, F64] = field(default_factory=dict)
    """The single form: fresh cameras' world joints they are sure of (NaN elsewhere), where
    a joint the fused skeleton only bounds is judged where seen."""
    link_sources: tuple[str, ...] = ()
    """The single form: per link, the camera whose candidate the fusion took at its last
    tick (:data:`~skelfuse.fusion.fuser.EXTRAPOLATED` where none)."""


@dataclass(frozen=True, slots=True)
class PersonFacts:
    """One person of people-form lines, as the judge needs them."""

    id: int
    joints: F64 | None
    """World joints to judge them by (fused, or one camera's own view); None: not placed
    (hidden from every camera, or seen without a pelvis: ``in_view`` says which)."""
    reach: tuple[I64, F64] | None = None
    extrapolated_links: int | F64 = 0
    placed_age_s: float = 0.0
    radius: F64 | None = None
    """``(J,)`` fused joints' radii as of the verdict (None: placed by a view, or unknown)."""
    from_view: bool = False
    """Placed by one camera's view, not fused: judged with the degraded margin."""
    views: dict[str, F64] = field(default_factory=dict)
    """Fresh cameras' views of them (empty: hidden from every camera)."""
    confirmed: bool = False
    ambiguous: bool = False
    speed_m_s: float = 0.0
    host: int | None = None
    """A stray (:data:`~skelfuse.safety.flags.STRAY`): the person its camera's tracker id
    says it is; judged as that person's placement with the stray's joints where the
    camera sees them (None: judged alone, by its view)."""
    link_sources: tuple[str, ...] = ()
    """Fused: per link, the camera whose candidate the fusion took at its last tick."""

    @property
    def in_view(self) -> bool:
        """A fresh camera sees some of them."""
        return bool(self.views)


def _extrapolated(frame: FusedFrame) -> F64:
    """``(J,)`` per joint the links on its chain extrapolated but not too long (each adds
    ``extrapolated_link_margin_m`` to its least margin; a link extrapolated too long
    bounds its joints by their reach instead, :meth:`FusedFrame.reach`)."""
    stale = frame.stale_links if frame.stale_links is not None else [False] * len(frame.sources)
    links = np.array(
        [s == EXTRAPOLATED and not bool(st) for s, st in zip(frame.sources, stale, strict=True)],
        dtype=np.float64,
    )
    out: F64 = kinematics.PATH_SUM @ links
    return out


def _radius(frame: FusedFrame, now: float, speed_m_s: float) -> F64 | None:
    """The fused joints' radii as of ``now`` (None where the fuser gives none)."""
    return None if frame.joint_err is None else frame.radius(now, speed_m_s)


def person_facts(
    person: FusedPerson,
    now: float,
    speed_m_s: float = 0.0,
    approach_m_s: float = APPROACH_SPEED_M_S,
) -> PersonFacts:
    """What the judge needs of one person of the people form: fused and confirmed, by
    their fused skeleton; else by their fresh views (the one that sees most, gaps filled
    from the others, each moved onto the association's torso; unseen or implausibly long
    links as balls of :data:`LARGE_ADULT_LINKS_M`); else not placed."""
    frame = person.frame
    if person.state == "confirmed" and frame.valid:
        return PersonFacts(
            person.id,
            frame.joints,
            frame.reach(),
            _extrapolated(frame),
            max(0.0, now - frame.root_t),
            _radius(frame, now, approach_m_s),
            views=person.views,
            confirmed=True,
            ambiguous=person.ambiguous,
            speed_m_s=speed_m_s,
            link_sources=frame.sources,
        )
    if not person.views or person.state == "lost":
        return PersonFacts(person.id, None, ambiguous=person.ambiguous)
    return placed_by_views(person.id, person.views, person.torso, person.ambiguous)


def placed_by_views(
    pid: int, views: dict[str, F64], torso: F64 | None = None, ambiguous: bool = False
) -> PersonFacts:
    """Person ``pid`` not fused (not yet, or no longer), placed by the fresh cameras' views
    of them (the joints each is sure of): the view that sees most, its gaps filled from the
    others, each moved onto the association's ``torso`` where given; unseen or implausibly
    long links as balls of :data:`LARGE_ADULT_LINKS_M` (:func:`view_placement`); judged
    with the degraded margin. Not placed (in view, where unknown) without a joint to hang
    the body from."""
    ranked = sorted(views.values(), key=lambda v: -int(np.isfinite(v[:, 0]).sum()))
    view: F64 = np.full((N_JOINTS, 3), np.nan)
    for v in ranked:  # the view that sees most, its gaps filled from the others
        v = _at_torso(v, torso)
        gaps = ~np.isfinite(view).all(axis=1)
        view[gaps] = v[gaps]
    placed = view_placement(view)
    if placed is None:
        return PersonFacts(pid, None, views=views, ambiguous=ambiguous)
    return PersonFacts(pid, *placed, from_view=True, views=views, ambiguous=ambiguous)


def view_placement(view: F64) -> tuple[F64, tuple[I64, F64]] | None:
    """A camera's view (``(J, 3)`` world, NaN unseen) as joints to judge and the reach
    bounds of what it does not vouch for: hips pulled onto the pelvis where unseen or too
    far, unseen or implausibly long links as balls of :data:`LARGE_ADULT_LINKS_M`; without
    a pelvis the first joint seen of :data:`_ANCHORS` (a torso joint, else a limb's)
    vouches for the seen joints within a large adult's body of it, and every other joint
    is a ball of a large adult's body round the vouched joint nearest to it; None without
    any."""
    view = view.copy()
    seen: NDArray[np.bool_] = np.all(np.isfinite(view), axis=1)
    if seen[Joint.PELVIS]:
        for hip in (Joint.LEFT_HIP, Joint.RIGHT_HIP):
            far = np.linalg.norm(view[hip] - view[Joint.PELVIS]) > LARGE_ADULT_HALF_HIP_M
            if not seen[hip] or far:
                view[hip] = view[Joint.PELVIS]
        return view, _view_reach(view, seen)
    # No pelvis: the first torso joint seen (else a limb's) vouches for every seen joint
    # within a large adult's body of it (along the body), which stays where the camera sees
    # it; every other joint is a ball round the vouched joint nearest to it along the body
    # (a joint lies within that distance of each of its body's joints).
    anchor = next((j for j in _ANCHORS if seen[j]), None)
    if anchor is None:
        return None
    with np.errstate(invalid="ignore"):
        apart = np.linalg.norm(view - view[anchor], axis=1)
    vouched = np.flatnonzero(seen & (apart <= _ALONG_BODY_M[anchor]))  # the anchor among them
    along = _ALONG_BODY_M[vouched]  # (V, J); 0 from a vouched joint to itself
    nearest = np.argmin(along, axis=0)
    anchors = vouched[nearest]
    view[:] = view[anchors]
    return view, (anchors, along[nearest, np.arange(N_JOINTS)])


def _view_reach(view: F64, seen: NDArray[np.bool_]) -> tuple[I64, F64]:
    """Per joint of one camera's view with its pelvis, what it is bounded by: walking the
    chain out from the pelvis, a joint seen within a large adult's reach of the last joint
    its chain vouches for is where the camera sees it (a seen arm beyond a hidden
    shoulder); one unseen, or farther (read at an occluder's or the background's depth),
    is a ball of that reach round that joint."""
    anchor = np.arange(N_JOINTS)
    radius = np.zeros(N_JOINTS)
    for link in CHAIN_ORDER:
        p, d = LINK_PROXIMAL[link], LINK_DISTAL[link]
        a, r = anchor[p], radius[p] + LARGE_ADULT_LINKS_M[link]
        if seen[d] and float(np.linalg.norm(view[d] - view[a])) <= r:
            continue  # vouched for by the camera itself
        anchor[d], radius[d] = a, r
    return anchor, radius


def _at_torso(view: F64, torso: F64 | None) -> F64:
    """One camera's view moved to the association's torso: its depth may be an occluder's
    or the background's, which the association's torso follows only slowly."""
    if torso is None or not np.isfinite(view[TORSO]).any():
        return view
    with np.errstate(invalid="ignore"):
        d = torso - view[TORSO]
    ok = np.isfinite(d).all(axis=1)
    if not ok.any():
        return view
    out: F64 = view + np.median(d[ok], axis=0)
    return out


_ANCHORS = (
    Joint.SHOULDER_MID,
    Joint.SPINE,
    Joint.LEFT_SHOULDER,
    Joint.RIGHT_SHOULDER,
    Joint.LEFT_HIP,
    Joint.RIGHT_HIP,
    Joint.LEFT_ELBOW,
    Joint.RIGHT_ELBOW,
    Joint.LEFT_WRIST,
    Joint.RIGHT_WRIST,
)
"""Where a view without a pelvis is hung from, best first (a limb only for a person no
track follows: a track always has a torso joint)."""
_ALONG_BODY_M = kinematics.chain_distances(LARGE_ADULT_LINKS_M, LARGE_ADULT_HALF_HIP_M)
"""``(J, J)``: how far apart two joints of a large adult can be."""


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
    persons: Sequence[FusedPerson] = (),
    speeds: dict[int, float] | None = None,
    crowd_doubt: str | None = None,
    approach_m_s: float = APPROACH_SPEED_M_S,
    strays: Sequence[tuple[str, F64, int | None]] = (),
) -> FrameFacts:
    """The facts of one instant, the same way in the daemon and offline: ``camera_last_t``
    has -inf for cameras the source cannot vouch for; ``uncalibrated``: why the extrinsics
    cannot be trusted (None: calibrated); ``persons``: the people of people-form lines
    and ``speeds`` their measured speeds (m/s) by id; ``strays``: people that cameras see
    and no track follows (:meth:`~skelfuse.fusion.crowd.CrowdFuser.strays`), each judged
    by that camera's view as :data:`~skelfuse.safety.flags.STRAY`."""
    valid = frame is not None and frame.valid
    usable = {n for n, t in camera_last_t.items() if np.isfinite(t)}
    crowd = []
    for person in persons:
        if any(n not in usable for n in person.views):
            person = replace(person, views={n: v for n, v in person.views.items() if n in usable})
        crowd.append(person_facts(person, now, (speeds or {}).get(person.id, 0.0), approach_m_s))
    for camera, stray, host in strays:
        if camera not in usable:
            continue
        placed = view_placement(stray)
        if placed is None:  # sure of none of their joints: in view, where not known
            crowd.append(PersonFacts(STRAY, None, views={camera: stray}))
        else:
            crowd.append(
                PersonFacts(STRAY, *placed, from_view=True, views={camera: stray}, host=host)
            )
    fused = [p.frame for p in persons if p.state == "confirmed" and p.frame.valid]
    if valid and frame is not None:
        fused.append(frame)
    a = assess(
        now=now,
        camera_last_t=camera_last_t,
        staleness_s=staleness_s,
        fused_valid=bool(fused),
        calibrated=uncalibrated is None,
        uncalibrated=uncalibrated,
        extrapolating=any(EXTRAPOLATED in f.sources for f in fused),
        internal_error=internal_error,
        cannot_vouch=cannot_vouch,
    )
    views = {n: v for n, v in fuser.camera_views(now - staleness_s).items() if n in usable}
    # what the cameras are sure of: to place a person not fused, or joints beyond a stale link
    bounding = (
        frame is not None and frame.stale_links is not None and bool(np.any(frame.stale_links))
    )
    sure = (
        {
            n: v
            for n, v in fuser.camera_views(now - staleness_s, sure=True).items()
            if n in usable and np.isfinite(v).any()
        }
        if frame is not None and (not valid or bounding)
        else {}
    )
    if frame is not None and not valid and sure:
        # The single form's person in view but not fused (lengths not captured yet, or
        # nothing fresh to extrapolate from): placed by the views, as the people form
        # places a person not fused (UNKNOWN only where no view is sure of a joint).
        crowd.append(placed_by_views(SINGLE_FORM_ID, sure))
    joints = frame.joints if frame is not None and valid else None
    reach = frame.reach() if frame is not None and valid else None
    extrapolated: int | F64 = _extrapolated(frame) if frame is not None and valid else 0
    placed_age = max(0.0, now - frame.root_t) if frame is not None and valid else 0.0
    radius = _radius(frame, now, approach_m_s) if frame is not None and valid else None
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
        crowd,
        crowd_doubt,
        radius,
        sure if valid else {},
        frame.sources if frame is not None and valid else (),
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
        self._disagree_since: dict[tuple[str, str], float] = {}
        """People form: camera pairs disagreeing about every person both see, since when
        (the judge's clock)."""
        self._last_placed: dict[int, tuple[float, list[Capsules]]] = {}
        """Per person placed within :data:`REMEMBER_S`: when they were last placed and
        their capsules then (margins in, one set per placement)."""

    def _flags_for(
        self, zone_set: str, old: ZoneFlags | None, keep: set[str] | None = None
    ) -> ZoneFlags:
        zones = self.cfg.zones_of(zone_set)
        names = [z.name for z in zones]
        if self.cfg.robot.enabled:
            names.append(SEPARATION)
        latching = frozenset(z.name for z in zones if z.restart_interlock)
        holds = {z.name: z.hold_s for z in zones if z.hold_s is not None}
        if old is None:
            return ZoneFlags(names, self.cfg.hold_s, latching, holds)
        return old.carried(names, self.cfg.hold_s, latching, keep or set(), holds)

    @staticmethod
    def _capsules_by_person(
        placed: Sequence[_Placed], caps: Sequence[Capsules]
    ) -> dict[int, list[Capsules]]:
        """Each counted person's capsules this frame (one set per placement of them)."""
        out: dict[int, list[Capsules]] = {}
        for person, cap in zip(placed, caps, strict=True):
            if person.id not in (STRAY, SOMEONE):
                out.setdefault(person.id, []).append(cap)
        return out

    def _could_be(
        self, now: float, by_person: dict[int, list[Capsules]]
    ) -> dict[int, frozenset[int]]:
        """For each person placed now and not in the last frame: which of the people lost
        (waited for by a zone, or placed lately and not now) they could be, by where
        they stand: within the warning margin plus the approach speed times the time
        since of the lost person's last placement (capsules to capsules, margins in; two
        placements of one person 38 ms apart, a fused skeleton and then a view at a view's
        edge, lay 0.2-0.35 m apart)."""
        before = self.flags.placed
        new = [k for k in by_person if k not in before]
        if not new:
            return {}
        # whom they could be: anyone placed lately and not now, or waited for by a zone
        lost = self.flags.lost_people() | (self._last_placed.keys() - by_person.keys())
        speed = self.cfg.body.approach_speed_m_s
        out: dict[int, frozenset[int]] = {}
        for k in new:
            whom = set()
            for other in lost:
                last = self._last_placed.get(other)
                if other == SOMEONE or last is None:
                    whom.add(other)  # could be anywhere
                    continue
                t, was = last
                reach = self.cfg.warning_margin_m + speed * max(now - t, 0.0)
                if any(capsule_separation(*a, *b) <= reach for a in by_person[k] for b in was):
                    whom.add(other)
            out[k] = frozenset(whom)
        return out

    def _remember(self, now: float, by_person: dict[int, list[Capsules]]) -> None:
        """Keep where each person was last placed, for :data:`REMEMBER_S` after (a person
        no longer remembered could be anyone)."""
        for k, caps in by_person.items():
            self._last_placed[k] = (now, caps)
        for k in [k for k, (t, _) in self._last_placed.items() if now - t > REMEMBER_S]:
            del self._last_placed[k]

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
        judge._disagree_since = dict(self._disagree_since)
        judge._last_placed = dict(self._last_placed)  # who a person seen anew could be
        keep = new_names | {SEPARATION} if zone_set == self.zone_set else {SEPARATION}
        judge.flags = judge._flags_for(zone_set, self.flags, keep=keep)
        return judge

    def reset(self, zone: str) -> str | None:
        return self.flags.reset(zone)

    # --- one instant -------------------------------------------------------------------
    def _doubt(
        self, f: FrameFacts, moved: tuple[tuple[str, str], float] | None = None
    ) -> str | None:
        """Why every zone must be UNKNOWN now, or None (``moved``: a camera pair that has
        disagreed about every person both see for :data:`MOVED_CAMERA_S`, and how long)."""
        a = f.assessment
        if a.state is SafetyState.UNKNOWN:
            return a.reason
        if f.crowded:
            return (
                f"more than one person seen by {', '.join(f.crowded)} in single-form lines "
                "(the camera cannot say who is who; the people form can)"
            )
        if f.crowd_doubt is not None:
            return f.crowd_doubt
        seen = [v for v in f.views.values() if np.isfinite(v).any()]
        by_views = any(p.id == SINGLE_FORM_ID and p.joints is not None for p in f.people)
        if f.joints is None and seen and not by_views:
            return "a person is in view whom fusion cannot place yet"
        unplaced = [p for p in f.people if p.joints is None and p.in_view]
        if unplaced and unplaced[0].id == STRAY:
            return (
                f"camera {', '.join(unplaced[0].views)} sees a person whom no track follows "
                "and is sure of none of their joints"
            )
        if unplaced:
            return f"person {unplaced[0].id} is in view but no camera places their pelvis"
        if moved is not None:
            (m, n), lasted = moved
            return (
                f"cameras {m} and {n} disagree about every person both see, for "
                f"{lasted:.1f} s (a camera moved?)"
            )
        robot = self.cfg.robot
        if robot.enabled and (f.robot is None or f.now - f.robot.t > robot.staleness_ms / 1000.0):
            return "robot state stale" if f.robot is not None else "no robot state yet"
        return None

    def _placed(self, f: FrameFacts) -> list[_Placed]:
        """Everybody to judge this instant, each joint with its own margin: its fused
        radius, never under the least margin (:func:`uncertainty_margin`)."""
        a = f.assessment
        degraded = a.cameras_ok < a.cameras_configured
        age_s = a.data_age_ms / 1000.0

        def margins(radius: F64 | None, placed_age_s: float, links: int | F64, worse: bool) -> F64:
            # a fused radius carries its joint's own data age; without one, the frame's
            age = 0.0 if radius is not None else max(age_s, placed_age_s)
            return joint_margins(uncertainty_margin(self.cfg.body, age, links, worse), radius)

        out = []
        if f.joints is not None:
            m = margins(f.radius, f.placed_age_s, f.extrapolated_links, degraded)
            placed = _Placed(0, f.joints, f.reach, m, True, False, f.human_speed_m_s)
            view_m = margins(None, f.placed_age_s, 0, True)
            out.append(
                _seen_beyond_stale(
                    placed, f.sure_views, f.link_sources, view_m, self.cfg.disagreement_m
                )
            )
            if _disagreement(f.views, self.cfg.disagreement_m) is not None:
                # single form: cameras that disagree about the person (two people, an
                # occluder's depth, a camera that moved): judged at every camera's place
                m = margins(None, f.placed_age_s, 0, True)
                out += _at_views(f.views.values(), 0, m, False, f.human_speed_m_s)
        hosts: dict[int, _Placed] = {}
        for p in f.people:
            if p.joints is None:
                continue
            m = margins(p.radius, p.placed_age_s, p.extrapolated_links, degraded or p.from_view)
            host = hosts.get(p.host) if p.host is not None else None
            if host is not None:  # a stray on the person it is: their placement, its joints
                out.append(_on_host(host, next(iter(p.views.values())), m))
                continue
            placed = _Placed(p.id, p.joints, p.reach, m, p.confirmed, p.ambiguous, p.speed_m_s)
            limit = self.cfg.disagreement_m
            if p.confirmed and not p.from_view and not p.ambiguous:
                # joints beyond a stale link that a fresh camera sees: where it sees them
                view_m = margins(None, p.placed_age_s, 0, True)
                placed = _seen_beyond_stale(placed, p.views, p.link_sources, view_m, limit)
            hosts.setdefault(p.id, placed)
            out.append(placed)
            if _disagreement(p.views, limit) is None:
                views = [v for v in p.views.values() if _torso_apart(v, p.joints) > limit]
            else:
                views = list(p.views.values())
            # their cameras disagree (an occluder's depth, or a camera that moved), or one
            # camera's torso lies away from where they are placed (without a pelvis to
            # compare): judged wherever such a camera puts them too, by its own view with
            # the degraded margin
            if views:
                m = margins(None, p.placed_age_s, 0, True)
                out += _at_views(views, p.id, m, p.ambiguous, p.speed_m_s)
        return out

    def _moved_camera(self, f: FrameFacts) -> tuple[tuple[str, str], float] | None:
        """Track, per camera pair, since when they have disagreed about every person both
        see (a frame where they agree about one, or share nobody, ends it); the first
        pair past :data:`MOVED_CAMERA_S`, or None."""
        now = f.now if f.mono is None else f.mono
        disagreeing: set[tuple[str, str]] = set()
        agreeing: set[tuple[str, str]] = set()
        for views in [p.views for p in f.people] + [f.views]:  # f.views: the single form's
            for m, n, gap in _pelvis_gaps(views):
                far = gap > self.cfg.disagreement_m
                (disagreeing if far else agreeing).add((m, n))
        pairs = disagreeing - agreeing
        self._disagree_since = {pair: self._disagree_since.get(pair, now) for pair in sorted(pairs)}
        for pair, since in self._disagree_since.items():
            if now - since >= MOVED_CAMERA_S:
                return pair, now - since
        return None

    def judge(self, f: FrameFacts) -> SafetyReport:
        zones = self.zones()
        doubt = self._doubt(f, self._moved_camera(f))
        evidence: dict[str, Evidence] = {}
        distances: dict[str, float | None] = {z.name: None for z in zones}
        near_ids: dict[str, tuple[int, ...]] = {z.name: () for z in zones}
        separation = required = None
        placed: list[_Placed] = []
        caps: list[Capsules] = []
        in_view = any(np.isfinite(v).any() for v in f.views.values()) or any(
            p.in_view for p in f.people
        )
        if doubt is not None:
            # Someone is in view but where is not known: near every zone, so that losing
            # them leaves every zone waiting (lost inside); no data at all: nothing new.
            near = in_view and f.assessment.state is not SafetyState.UNKNOWN
            who = frozenset({SOMEONE}) if near else frozenset()
            evidence = {n: Evidence(SafetyState.UNKNOWN, near=who) for n in distances}
            placed_ids: frozenset[int] = who
        else:
            placed = self._placed(f)
            placed_ids = frozenset(p.id for p in placed)
            caps = (
                [  # no zone in the set: no capsules to check (a tenth of a frame's cost)
                    person_capsules(p.joints, self.cfg.body, p.margin, p.reach) for p in placed
                ]
                if zones or self.cfg.robot.enabled
                else []
            )
            warn = self.cfg.warning_margin_m
            for z in zones:
                entered = SafetyState.STOP if z.level == "protective" else SafetyState.WARN
                state, close, nearest = SafetyState.CLEAR, [], None
                for person, cap in zip(placed, caps, strict=True):
                    d = capsules_to_zone(*cap, z.shape)
                    nearest = d if nearest is None else min(nearest, d)
                    if d <= 0.0:
                        state = max(state, entered)
                    if d <= warn:
                        close.append(person.id)
                    if person.ambiguous and d <= warn + AMBIGUITY_REACH_M:
                        state = SafetyState.UNKNOWN
                if nearest is not None:
                    distances[z.name] = max(nearest, 0.0)
                # a person placed twice: once; a stray has no id to name
                near_ids[z.name] = tuple(k for k in dict.fromkeys(close) if k != STRAY)
                evidence[z.name] = Evidence(state, near=frozenset(close))
            robot = self.cfg.robot
            if robot.enabled and f.robot is not None:
                evidence[SEPARATION] = Evidence(SafetyState.CLEAR)
                v_r = f.robot.speed_m_s if f.robot.speed_m_s is not None else robot.speed_m_s
                robot_age = f.now - f.robot.t  # the arm's motion since its state was taken
                pts = f.robot.points
                worst = None
                for person, cap in zip(placed, caps, strict=True):
                    # Z_d of S_p: each capsule's own margin (the capsule pair that sets the
                    # separation is the one nearest to its S_p)
                    a0, b0, bare = person_capsules(person.joints, self.cfg.body, 0.0, person.reach)
                    gaps = capsule_gaps(a0, b0, bare, pts[:-1], pts[1:], f.robot.radii)
                    for gap, z_d in zip(gaps.tolist(), (cap[2] - bare).tolist(), strict=True):
                        need, _ = protective_distance(robot, v_r, z_d, person.speed_m_s, robot_age)
                        if worst is None or gap - need < worst[0] - worst[1]:
                            worst = (gap, need)
                if worst is None:  # nobody placed: S_p of the bare margin, no separation
                    a = f.assessment
                    margin = float(
                        uncertainty_margin(
                            self.cfg.body,
                            a.data_age_ms / 1000.0,
                            0,
                            a.cameras_ok < a.cameras_configured,
                        )
                    )
                    required, _ = protective_distance(robot, v_r, margin, 0.0, robot_age)
                else:
                    separation, required = worst
                    evidence[SEPARATION] = Evidence(
                        SafetyState.STOP
                        if separation < required
                        else SafetyState.WARN
                        if separation < required + robot.warning_margin_m
                        else SafetyState.CLEAR
                    )
        clock = f.now if f.mono is None else f.mono
        by_person = self._capsules_by_person(placed, caps) if caps else None
        could_be = self._could_be(clock, by_person) if by_person is not None else None
        states = self.flags.update(clock, evidence, placed_ids, could_be)
        if by_person is not None:
            self._remember(clock, by_person)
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
        if reason == "ok" and overall is SafetyState.UNKNOWN:
            reason = (
                f"held: a zone stays UNKNOWN until its evidence has been clear for "
                f"{self.cfg.hold_s * 1e3:.0f} ms (start, a zone set switched in, after doubt)"
            )
        ambiguous = list(dict.fromkeys(p.id for p in placed if p.ambiguous and p.id != STRAY))
        if doubt is None and self.flags.lost_inside():
            reason = "person lost from view in or near " + ", ".join(self.flags.lost_inside())
        elif doubt is None and self.flags.lost_unplaced:
            reason = "person lost from view near a zone the reload removed"
        elif doubt is None and ambiguous and overall is SafetyState.UNKNOWN:
            reason = (
                f"people {', '.join(map(str, ambiguous))} too close to tell apart "
                "(the zones near them UNKNOWN)"
            )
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
            None if doubt is not None else sum(p.confirmed for p in placed),
            tuple(near_ids[z.name] for z in zones),
        )


@dataclass(frozen=True, slots=True)
class _Placed:
    """A person the judge places this instant."""

    id: int
    joints: F64
    reach: tuple[I64, F64] | None
    margin: F64
    """``(J,)`` each joint's margin (m)."""
    confirmed: bool
    ambiguous: bool
    speed_m_s: float


def _at_views(
    views: Iterable[F64], pid: int, margin: F64, ambiguous: bool, speed_m_s: float
) -> list[_Placed]:
    """Person ``pid`` placed by each of ``views`` on its own (:func:`view_placement`,
    with the degraded ``margin``): where a camera puts them, beside where they are
    placed."""
    out = []
    for view in views:
        at = view_placement(view)
        if at is not None:
            out.append(_Placed(pid, *at, margin, False, ambiguous, speed_m_s))
    return out


def _seen_beyond_stale(
    placed: _Placed,
    views: dict[str, F64],
    link_sources: Sequence[str],
    view_margin: F64,
    limit_m: float,
) -> _Placed:
    """A fused person whose skeleton only bounds some joints (beyond a link unmeasured for
    too long: balls round an anchor, :meth:`FusedFrame.reach`) with those joints placed
    where a fresh camera sees them: the ends of a link whose candidate the fusion took from
    that camera at its last tick (so its length and rate passed the gates: a joint read at
    the background's depth fails them), the camera sure of both, the link in its newest
    frame within :data:`SEEN_LINK_GATE` of the fused length, and the camera sure of the
    person's torso where they are placed (within ``limit_m``). Walking each chain out from
    the pelvis, such a joint inside its ball (round the last joint placed, as far as the
    links between reach, the anchor's margin added) stays where seen, with the view's margin
    (``view_margin``, never under the least of the person's fused margins: one camera knows
    a joint no better than the fusion its root); one unseen stays a ball, round the nearer
    of the joint placed before it and, where seen, the one after it. A ball holds the joint
    wherever the camera puts it, so no place is ever reported further away than the bound
    said."""
    if placed.reach is None or not link_sources:
        return placed
    anchor0, radius0 = placed.reach
    bounded = anchor0 != np.arange(N_JOINTS)
    if not bounded.any():
        return placed
    usable = {
        n: v
        for n, v in views.items()
        if np.isfinite(v[TORSO]).all(axis=1).any() and _torso_apart(v, placed.joints) <= limit_m
    }
    if not usable:
        return placed
    joints, margin = placed.joints.copy(), placed.margin.copy()
    anchor, radius = anchor0.copy(), radius0.copy()
    least = float(np.min(margin[~bounded])) if (~bounded).any() else 0.0
    seen_m = np.maximum(view_margin, least)
    step = np.zeros(N_JOINTS)  # the length of each bounded joint's link to its proximal
    for link in CHAIN_ORDER:
        p, d = LINK_PROXIMAL[link], LINK_DISTAL[link]
        if not bounded[d]:
            continue
        step[d] = radius0[d] - radius0[p]  # a bounded joint shares its proximal's anchor
        anchor[d], radius[d] = anchor[p], radius[p] + step[d]
        v = usable.get(link_sources[link])
        if v is None or not np.isfinite(v[[p, d]]).all():
            continue  # the fusion took no candidate of this camera's that it is sure of
        if abs(float(np.linalg.norm(v[d] - v[p])) - step[d]) > SEEN_LINK_GATE * step[d]:
            continue  # its newest frame's link is not the length the fusion took
        for end in (p, d):
            if anchor[end] == end:
                continue  # placed already
            centre, bound = joints[anchor[end]], margin[anchor[end]] + radius[end]
            if np.linalg.norm(v[end] - centre) > bound:
                break  # outside what the bound allows: the camera's link is not theirs
            joints[end], anchor[end], radius[end], margin[end] = v[end], end, 0.0, seen_m[end]
            if end == p:  # the distal joint now hangs from the seen proximal one
                anchor[d], radius[d] = p, step[d]
    for link in reversed(CHAIN_ORDER):  # a ball round the seen joint after it, if nearer
        p, d = LINK_PROXIMAL[link], LINK_DISTAL[link]
        seen_after = bounded[d] and anchor[d] == d
        if seen_after and anchor[p] != p and margin[d] + step[d] < margin[anchor[p]] + radius[p]:
            anchor[p], radius[p] = d, step[d]
    joints[anchor != np.arange(N_JOINTS)] = np.nan  # only bounded: no direction from them
    return replace(placed, joints=joints, reach=(anchor, radius), margin=margin)


def _on_host(host: _Placed, view: F64, margin: F64) -> _Placed:
    """A stray's view (``(J, 3)``, NaN where its camera is not sure) on the placement of
    the person it is: the joints the camera sees where it sees them, with the view's
    ``margin``; the others the host's, with the host's margins and bounds (the capsules
    from the host's joints to the stray's hold the links between)."""
    sure = np.isfinite(view).all(axis=1)
    joints = host.joints.copy()
    joints[sure] = view[sure]
    anchor, radius = (
        (host.reach[0].copy(), host.reach[1].copy())
        if host.reach is not None
        else (np.arange(N_JOINTS), np.zeros(N_JOINTS))
    )
    anchor[sure], radius[sure] = np.flatnonzero(sure), 0.0
    m = host.margin.copy()
    m[sure] = margin[sure]
    return _Placed(STRAY, joints, (anchor, radius), m, False, host.ambiguous, host.speed_m_s)


def _pelvis_gaps(views: dict[str, F64]) -> list[tuple[str, str, float]]:
    """Every two cameras (names in order) that both see the pelvis, and how far apart
    their views of it lie."""
    pelvis = {n: v[Joint.PELVIS] for n, v in views.items() if np.isfinite(v[Joint.PELVIS]).all()}
    names = sorted(pelvis)
    return [
        (m, n, float(np.linalg.norm(pelvis[m] - pelvis[n])))
        for i, m in enumerate(names)
        for n in names[i + 1 :]
    ]


def _torso_apart(view: F64, joints: F64) -> float:
    """How far one camera's view of a person's torso lies from where they are placed: the
    median distance over the torso joints given in both (0 where none is)."""
    with np.errstate(invalid="ignore"):
        d = np.linalg.norm(view[TORSO] - joints[TORSO], axis=1)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else 0.0


def _disagreement(views: dict[str, F64], limit_m: float) -> tuple[str, str, float] | None:
    """The first two cameras whose views of the pelvis lie more than ``limit_m`` apart."""
    return next((gap for gap in _pelvis_gaps(views) if gap[2] > limit_m), None)
