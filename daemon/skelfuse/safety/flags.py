"""The flag state machine per zone: assert at once, release after a hold, latch, reset,
and what a person lost from view leaves behind. Pure: evidence and a clock in, states out.

Per frame each zone gets *evidence*: the state this frame's data alone says (``STOP`` or
``WARN`` entered, ``CLEAR``, or ``UNKNOWN`` when the daemon cannot vouch) and whether a
person is seen inside or near it. Then:

- **assert**: a state worse than the held one is taken in the same frame;
- **hold**: a better state is taken only once the evidence has stayed at it or better for
  ``hold_s`` (default 0.5 s), so a flicker in the data never releases a zone;
- **lost inside**: a person last seen inside or near a zone (within the warning margin)
  and then not seen at all leaves that zone UNKNOWN until the person is seen again (the
  evidence then says where), or an operator resets it;
- **fresh**: a zone's first evidence is taken as it is (a zone set switched in has no
  history; at start the first evidence is UNKNOWN anyway);
- **latch** (restart interlock, per zone): a STOP stays STOP until a reset is accepted;
- **reset**: accepted only for a zone that is latched or lost-inside *and* clear now.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from skelfuse.outputs.telegram import SafetyState


@dataclass(frozen=True, slots=True)
class Evidence:
    """What one frame's data says about one zone."""

    state: SafetyState
    near: bool = False
    """A person seen inside the zone or within its warning margin."""


@dataclass
class _Zone:
    held: SafetyState = SafetyState.UNKNOWN
    better_since: float | None = None
    latched: bool = False
    lost_inside: bool = False
    near: bool = False
    """Last time the person was seen: inside or near this zone."""
    evidence: SafetyState = SafetyState.UNKNOWN
    fresh: bool = True
    """Not updated yet: the first evidence is taken as it is (a zone set just switched in
    has no history to hold)."""


@dataclass
class ZoneFlags:
    """All zones of the active set. ``latching``: names of zones with a restart interlock."""

    names: list[str]
    hold_s: float = 0.5
    latching: frozenset[str] = frozenset()
    _zones: dict[str, _Zone] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._zones = {n: _Zone() for n in self.names}

    def update(
        self, now: float, evidence: dict[str, Evidence], person_seen: bool
    ) -> dict[str, SafetyState]:
        """Advance every zone to ``now`` (seconds, monotonic); returns each zone's state."""
        out = {}
        for name, z in self._zones.items():
            ev = evidence.get(name, Evidence(SafetyState.UNKNOWN))
            if person_seen:
                z.lost_inside = False  # seen again: the evidence says where
                z.near = ev.near
            elif z.near:
                z.lost_inside = True  # last seen in or near it, now not seen at all
            z.evidence = ev.state  # what the data says now (a reset needs it CLEAR)
            state = max(ev.state, SafetyState.UNKNOWN) if z.lost_inside else ev.state
            if state >= z.held or z.fresh:  # assert at once (and refresh)
                z.fresh = False
                z.held, z.better_since = state, None
            else:
                if z.better_since is None:
                    z.better_since = now
                if now - z.better_since >= self.hold_s:
                    z.held, z.better_since = state, None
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
            return (f"zone {name!r} is not clear now ({z.evidence.name}): a reset only "
                    "clears a zone that is clear")  # fmt: skip
        z.latched = z.lost_inside = z.near = False
        z.held, z.better_since = SafetyState.CLEAR, None
        return None
