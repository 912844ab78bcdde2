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
  could be the person lost: those placed before and when they went, or one placed since
  whom the judge finds within walking reach of the lost person's last placement
  (somebody first placed farther off is somebody else, and without this the zone would
  release while the lost person may still be inside). While someone in view cannot be
  placed (:data:`SOMEONE`), who was placed and near is kept, to be missed once people
  are placed again, and the doubt never counts as a person placed again;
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
    lost: frozenset[int] = frozenset()
    """While lost inside: the people it waits for (:data:`SOMEONE`: one who could be
    anywhere)."""
    present: frozenset[int] = frozenset()
    """While lost inside: the other people placed just before it was first lost."""
    maybe: set[int] = field(default_factory=set)
    """While lost inside: people placed since whom a lost person could be."""
    others: set[int] = field(default_factory=set)
    """While lost inside: people placed since whom no lost person can be."""
    evidence: SafetyState = SafetyState.UNKNOWN

    def lose(self, expected: int, present: frozenset[int], left: frozenset[int]) -> None:
        """People placed in or near it (``left``) are no longer placed at all."""
        if not self.lost_inside:
            self.present = present
            self.maybe, self.others = set(), set()
        self.lost = self.lost | left
        self.lost_inside = True
        self.expected = max(self.expected, expected, 1)

    def found(self, ids: frozenset[int], could_be: dict[int, frozenset[int]]) -> bool:
        """While lost inside: are as many people placed as it waits for, each of whom a
        person lost, or one placed when it was lost and not now (placed anew under another
        id: a fusion restarted), could be? ``could_be``: for people newly placed, whom of
        those they could be (one not in it: anyone)."""
        missing = self.lost | (self.present - ids)  # a person placed before may be anew
        for k in ids - self.present - self.maybe - self.others - {SOMEONE}:
            whom = could_be.get(k)
            if whom is None or SOMEONE in self.lost or whom & missing:
                self.maybe.add(k)
            else:
                self.others.add(k)
        could = ids & (self.present | self.maybe | {SOMEONE})
        if len(could) < self.expected:
            return False
        self.forget()  # as many placed again: the evidence says where
        return True

    def forget(self) -> None:
        """Nobody is waited for any more."""
        self.lost_inside = False
        self.expected = 0
        self.lost, self.present = frozenset(), frozenset()
        self.maybe, self.others = set(), set()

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
    _zones: dict[str, _Zone] = field(default_factory=dict)
    _orphans: list[_Zone] = field(default_factory=list)
    """The memory of zones a reload removed while they waited for a person lost near
    them: every zone stays UNKNOWN until each is released as a zone would be."""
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
    ) -> ZoneFlags:
        """New flags for ``names`` where the zones named in ``keep`` keep their memory
        (held state, hold, latch, lost-inside); the others start held. A person lost near a
        zone that is not kept leaves every zone UNKNOWN until that zone's memory would have
        been released."""
        out = ZoneFlags(names, hold_s, latching, dict(holds or {}))
        out._orphans = list(self._orphans)
        out._placed = self._placed
        for name, z in self._zones.items():
            if name in keep and name in out._zones:
                out._zones[name] = z
            elif z.lost_inside:
                out._orphans.append(z)
        return out

    @property
    def lost_unplaced(self) -> int:
        """People lost from view near zones a reload removed, that every zone waits for
        (0: none)."""
        return max((z.expected for z in self._orphans), default=0)

    def update(
        self,
        now: float,
        evidence: dict[str, Evidence],
        placed: People,
        could_be: dict[int, frozenset[int]] | None = None,
    ) -> dict[str, SafetyState]:
        """Advance every zone to ``now`` (seconds, monotonic); returns each zone's state.
        ``placed``: the people placed in this frame (:data:`SOMEONE` for one in view but
        not placed, who could be any of them); ``could_be``: for people newly placed,
        which of the people lost (:meth:`lost_people`, and those placed last frame and
        not now) they could be, by where they stand (one not in it could be anyone)."""
        ids = _ids(placed)
        # An unplaced person in view may be whoever was near, and while one is, nobody
        # is placed: who was placed and near each zone before is kept (with SOMEONE) until
        # people are placed again, so that a person hidden meanwhile is missed then;
        # nor does SOMEONE count as a person placed again.
        anyone = SOMEONE in ids
        before = _count(self._placed)
        previous = self._placed - {SOMEONE}
        self._placed = self._placed | ids if anyone else ids
        if not anyone:  # a removed zone's memory is released as the zone's would be
            self._orphans = [z for z in self._orphans if not z.found(ids, could_be or {})]
        out = {}
        for name, z in self._zones.items():
            ev = evidence.get(name, Evidence(SafetyState.UNKNOWN))
            left = z.near - ids  # placed near it last frame, not placed now
            gone = not anyone and bool(left) and (left != {SOMEONE} or not ids)
            if gone:  # last placed in or near it, now not placed at all
                z.lose(before, previous - left, left)
                z.found(ids, could_be or {})  # one placed anew: who they could be
            elif z.lost_inside and not anyone:
                z.found(ids, could_be or {})
            if anyone:
                z.near = z.near | _ids(ev.near)
            else:
                z.near = _ids(ev.near) if ids else frozenset()
            z.evidence = ev.state  # what the data says now (a reset needs it CLEAR)
            doubt = z.lost_inside or bool(self._orphans)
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

    def lost_people(self) -> frozenset[int]:
        """Everybody some zone waits for."""
        out: frozenset[int] = frozenset()
        for z in [*self._zones.values(), *self._orphans]:
            out |= z.lost
        return out

    @property
    def placed(self) -> frozenset[int]:
        """The people placed in the last frame (during a doubt: before it, and SOMEONE)."""
        return self._placed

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
        z.latched = False
        z.forget()
        z.near = frozenset()
        z.held = SafetyState.CLEAR
        z.ok_since = dict.fromkeys(_LEVELS, -math.inf)  # clear now, by the operator's word
        return None
