"""The flag state machine per zone: assert at once, release after a hold, latch, reset,
and what a person lost from view leaves behind. Pure: evidence and a clock in, states out.

Per frame each zone gets *evidence*: the state this frame's data alone says (``STOP`` or
``WARN`` entered, ``CLEAR``, or ``UNKNOWN`` when the daemon cannot vouch) and whether a
person is seen inside or near it. Then:

- **assert**: a state worse than the held one is taken in the same frame;
- **hold**: a better state is taken only once the evidence has stayed at it or better for
  ``hold_s`` (default 0.5 s; a zone's own ``hold_ms`` where set), measured from the last
  evidence of a violation, so a flicker in the data never releases a zone (a STOP, then
  a WARN during the hold, then CLEAR: WARN once ``hold_s`` has passed since the STOP, CLEAR
  once it has passed since the WARN);
- **lost inside**: a person last seen inside or near a zone (within the warning margin)
  and then not placed at all leaves that zone UNKNOWN until as many people as were placed
  when they went are placed again (the evidence then says where: a person hidden in a zone
  may come back under another id, and a track dropped or a fuser restarted leaves the
  memory as it is), or an operator resets it. Who is placed again counts only if they
  could be the person lost: those placed when they went, or one placed since who stands
  no farther from the zone than the warning margin plus the approach speed times the
  time since (somebody first placed farther off cannot have walked out of it: they are
  somebody else, and without them the zone would release while the lost person may
  still be inside). While someone in view cannot be placed (:data:`SOMEONE`), who was
  placed and near is kept, to be missed once people are placed again, and the doubt never
  counts as a person placed again;
- **start held**: a zone with no history (at start, a zone set switched in, a zone a
  reload adds) starts UNKNOWN and is released like any other: not CLEAR until its own
  evidence has been clear for ``hold_s``;
- **latch** (restart interlock, per zone): a STOP stays STOP until a reset is accepted;
- **reset**: accepted only for a zone that is latched or lost-inside *and* clear now.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field

from skelfuse.safety.states import SafetyState

SINGLE_FORM_ID = 0
"""The id of the one person of single-form lines."""
SOMEONE = -1
"""The id of a person in view whom the judge cannot place: they could be anyone, near
every zone."""
STRAY = -2
"""The id of a person placed by a camera's view that no track follows (no torso joint it
is sure of): judged where seen, never counted (one of the people placed, or somebody
else: nobody can say), so neither lost from view nor standing in for who was."""

People = bool | Collection[int]
"""Who: ids of people, or a bool for the one person of single-form lines (True: id 0)."""


def _count(placed: frozenset[int]) -> int:
    """People placed: the known ones, or one where only an unplaced one (:data:`SOMEONE`,
    who may be any of them) is."""
    known = len(placed - {SOMEONE})
    return max(known, int(SOMEONE in placed))


def _ids(who: People) -> frozenset[int]:
    """The people counted (a :data:`STRAY` never is)."""
    if isinstance(who, bool):
        return frozenset({SINGLE_FORM_ID}) if who else frozenset()
    return frozenset(who) - {STRAY}


@dataclass(frozen=True, slots=True)
class Evidence:
    """What one frame's data says about one zone."""

    state: SafetyState
    near: People = False
    """People seen inside the zone or within its warning margin."""


_LEVELS = (SafetyState.CLEAR, SafetyState.WARN, SafetyState.STOP)


@dataclass
class _Zone:
    held: SafetyState = SafetyState.UNKNOWN
    ok_since: dict[SafetyState, float | None] = field(
        default_factory=lambda: dict.fromkeys(_LEVELS, None)
    )
    """Per level: since when (seconds, monotonic) every evidence has been at it or better."""
    latched: bool = False
    lost_inside: bool = False
    near: frozenset[int] = frozenset()
    """The people placed inside or near this zone in the last frame."""
    expected: int = 0
    """While lost inside: people that must be placed again to release it."""
    lost_t: float = math.inf
    """While lost inside: when the first of the people it waits for was lost (monotonic s)."""
    present: frozenset[int] = frozenset()
    """While lost inside: the people placed when it was first lost (not the lost one)."""
    maybe: set[int] = field(default_factory=set)
    """While lost inside: people placed since whom the lost person could be."""
    others: set[int] = field(default_factory=set)
    """While lost inside: people first placed since too far off to be the lost person."""
    evidence: SafetyState = SafetyState.UNKNOWN

    def lose(self, now: float, expected: int, present: frozenset[int], anywhere: bool) -> None:
        """A person placed in or near it is no longer placed at all (``anywhere``: one who
        was in view but never placed, near it only because they could be anywhere)."""
        if not self.lost_inside:
            self.lost_t, self.present = now, present
            self.maybe, self.others = set(), set()
        if anywhere:  # whoever is placed next could be them, wherever
            self.lost_t = -math.inf
        self.lost_inside = True
        self.expected = max(self.expected, expected, 1)

    def found(self, ids: frozenset[int], distances: dict[int, float], reach_m: float) -> bool:
        """While lost inside: are as many people placed as it waits for, each of whom the
        lost person could be? ``distances``: how near each placed person comes to the zone
        (m, margins in), ``reach_m``: how far from it the lost person may be by now."""
        for k in ids - self.present - self.maybe - self.others - {SOMEONE}:
            d = distances.get(k)
            (self.maybe if d is None or d <= reach_m else self.others).add(k)
        could = ids & (self.present | self.maybe | {SOMEONE})
        if len(could) < self.expected:
            return False
        self.lost_inside = False  # as many placed again: the evidence says where
        self.expected = 0
        self.lost_t, self.present = math.inf, frozenset()
        self.maybe, self.others = set(), set()
        return True

    def advance(self, now: float, state: SafetyState, hold_s: float) -> None:
        """Assert at once; release to the best level the evidence has kept for ``hold_s``."""
        for level in _LEVELS:
            if state > level:
                self.ok_since[level] = None
            elif self.ok_since[level] is None:
                self.ok_since[level] = now
        held = SafetyState.UNKNOWN
        for level in reversed(_LEVELS):
            since = self.ok_since[level]
            if since is None:
                break
            if level < self.held and now - since < hold_s:
                break
            held = level
        self.held = held


@dataclass
class ZoneFlags:
    """All zones of the active set (and the separation flag). ``latching``: names of zones
    with a restart interlock. Clocks are monotonic seconds."""

    names: list[str]
    hold_s: float = 0.5
    latching: frozenset[str] = frozenset()
    holds: dict[str, float] = field(default_factory=dict)
    """Per zone its own hold (s), where it differs from ``hold_s``."""
    near_m: float = 0.3
    """``[safety] warning_margin_m``: within this of a zone a person counts as near it."""
    approach_m_s: float = 2.0
    """How fast a lost person may walk from where they were (the body model's approach
    speed, ISO 13855's 2 m/s)."""
    _zones: dict[str, _Zone] = field(default_factory=dict)
    lost_unplaced: int = 0
    """A person was lost from view near a zone that a reload removed: every zone stays
    UNKNOWN until this many people are placed again (0: none lost so)."""
    _placed: frozenset[int] = frozenset()
    """The people placed in the last frame."""

    def __post_init__(self) -> None:
        self._zones = {n: _Zone() for n in self.names}

    def carried(
        self,
        names: list[str],
        hold_s: float,
        latching: frozenset[str],
        keep: set[str],
        holds: dict[str, float] | None = None,
        near_m: float | None = None,
        approach_m_s: float | None = None,
    ) -> ZoneFlags:
        """New flags for ``names`` where the zones named in ``keep`` keep their memory
        (held state, hold, latch, lost-inside); the others start held. A person lost near a
        zone that is not kept leaves every zone UNKNOWN until seen again."""
        out = ZoneFlags(
            names,
            hold_s,
            latching,
            dict(holds or {}),
            self.near_m if near_m is None else near_m,
            self.approach_m_s if approach_m_s is None else approach_m_s,
        )
        out.lost_unplaced = self.lost_unplaced
        out._placed = self._placed
        for name, z in self._zones.items():
            if name in keep and name in out._zones:
                out._zones[name] = z
            elif z.lost_inside:
                out.lost_unplaced = max(out.lost_unplaced, z.expected)
        return out

    def update(
        self,
        now: float,
        evidence: dict[str, Evidence],
        placed: People,
        distances: dict[str, dict[int, float]] | None = None,
    ) -> dict[str, SafetyState]:
        """Advance every zone to ``now`` (seconds, monotonic); returns each zone's state.
        ``placed``: the people placed in this frame (:data:`SOMEONE` for one in view but
        not placed, who could be any of them); ``distances``: per zone, how near each
        placed person's capsules (margins in) come to it (m, 0 inside; a person without
        one could be anywhere)."""
        ids = _ids(placed)
        # An unplaced person in view may be whoever was near, and while one is, nobody
        # is placed: who was placed and near each zone before is kept (with SOMEONE) until
        # people are placed again, so that a person hidden meanwhile is missed then;
        # nor does SOMEONE count as a person placed again.
        anyone = SOMEONE in ids
        before = _count(self._placed)
        self._placed = self._placed | ids if anyone else ids
        if self.lost_unplaced and not anyone and len(ids) >= self.lost_unplaced:
            self.lost_unplaced = 0
        out = {}
        for name, z in self._zones.items():
            ev = evidence.get(name, Evidence(SafetyState.UNKNOWN))
            left = z.near - ids  # placed near it last frame, not placed now
            gone = not anyone and bool(left) and (left != {SOMEONE} or not ids)
            if gone:  # last placed in or near it, now not placed at all
                z.lose(now, before, ids, SOMEONE in left)
            elif z.lost_inside and not anyone:
                reach = self.near_m + self.approach_m_s * max(now - z.lost_t, 0.0)  # inf: anywhere
                z.found(ids, (distances or {}).get(name, {}), reach)
            if anyone:
                z.near = z.near | _ids(ev.near)
            else:
                z.near = _ids(ev.near) if ids else frozenset()
            z.evidence = ev.state  # what the data says now (a reset needs it CLEAR)
            doubt = z.lost_inside or self.lost_unplaced
            state = max(ev.state, SafetyState.UNKNOWN) if doubt else ev.state
            z.advance(now, state, self.holds.get(name, self.hold_s))
            if z.held is SafetyState.STOP and name in self.latching:
                z.latched = True
            out[name] = max(z.held, SafetyState.STOP) if z.latched else z.held
        return out

    def latched(self) -> list[str]:
        return [n for n, z in self._zones.items() if z.latched]

    def lost_inside(self) -> list[str]:
        return [n for n, z in self._zones.items() if z.lost_inside]

    def reset(self, name: str) -> str | None:
        """An operator's reset of ``name``: None when accepted, else why it was refused."""
        z = self._zones.get(name)
        if z is None:
            return f"no zone {name!r} in the active set (zones: {', '.join(self._zones)})"
        if not (z.latched or z.lost_inside):
            return f"zone {name!r} is neither latched nor waiting for a lost person"
        if z.evidence is not SafetyState.CLEAR:
            return (
                f"zone {name!r} is not clear now ({z.evidence.name}): a reset only "
                "clears a zone that is clear"
            )
        z.latched = z.lost_inside = False
        z.near = frozenset()
        z.expected = 0
        z.lost_t, z.present = math.inf, frozenset()
        z.maybe, z.others = set(), set()
        z.held = SafetyState.CLEAR
        z.ok_since = dict.fromkeys(_LEVELS, -math.inf)  # clear now, by the operator's word
        return None
