"""The daemon's status: the one-line summary (stdout, systemd's STATUS=) and the
``skelfuse.status/1`` message (``docs/schemas/status.json``), built from numbers the loop
hands over; the fusion rate is measured over the real interval between two statuses."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from skelfuse import __version__
from skelfuse.fusion.crowd import FusedPerson
from skelfuse.fusion.fuser import EXTRAPOLATED
from skelfuse.logs import fields
from skelfuse.monitoring import CameraState
from skelfuse.observation import FusedFrame
from skelfuse.safety.chain import Verdict

log = logging.getLogger("skelfuse")


@dataclass
class RateMeter:
    """Events per second up to a reading, over the real interval since an earlier one: at
    least ``min_span_s`` back where it can, so a status sent right after another (a camera
    changed state) does not divide a few frames by a few milliseconds."""

    count: int = 0
    min_span_s: float = 0.5
    _marks: list[tuple[float, int]] = field(default_factory=list)
    """(time, count) of the latest readings, newest last (two kept)."""

    def rate(self, now: float) -> float:
        if not self._marks:
            self._marks.append((now, self.count))
            return 0.0
        at, n0 = self._marks[-1]
        if now - at < self.min_span_s and len(self._marks) > 1:
            at, n0 = self._marks[0]  # too short: over the one before
        span = now - at
        if now - self._marks[-1][0] >= self.min_span_s:
            self._marks = [self._marks[-1], (now, self.count)]
        return (self.count - n0) / span if span > 1e-3 else 0.0


def link_letters(frame: FusedFrame | None) -> str:
    """One letter per link (Link order): its camera's first letter, x = extrapolated."""
    if frame is None or not frame.valid:
        return ""
    return "".join("x" if s == EXTRAPOLATED else s[:1] for s in frame.sources)


def status_line(
    uptime: float,
    rate: float,
    verdict: Verdict,
    states: dict[str, CameraState],
    serial: str,
    sent: int,
    refused: int,
    persons: Sequence[FusedPerson],
    note: Callable[[FusedFrame], str] | None = None,
) -> str:
    """The one-line summary; per person followed (not lost) their links and what the source
    adds (``note``: the simulator's wrist error); the single form's person unnamed."""
    report = verdict.report
    cams = " ".join(f"{n}:{s if s != 'streaming' else 'ok'}" for n, s in states.items())
    people = []
    for p in persons:
        if p.state == "lost":
            continue
        links = link_letters(p.frame)
        said = note(p.frame) if note is not None and p.frame.valid else ""
        body = f"{f'links {links}' if links else ''}{f'  {said}' if said else ''}"
        if p.id == 0:
            people.append(body)
        else:
            people.append(f"person {p.id} {p.state[0]}{f' {body}' if body else ''}")
    shown = "".join(f"  {x}" for x in people if x)
    return (
        f"up {uptime:6.1f} s  {rate:5.1f} fused/s  state {report.state.name}  "
        f"{report.reason}  cameras {cams}  serial {serial}  telegrams {sent}"
        f"{f'  refused {refused}' if refused else ''}{shown}"
    )


def camera_entries(
    states: dict[str, CameraState],
    summary: dict[str, dict[str, object]],
    dropped: dict[str, int],
    doubts: dict[str, str],
) -> dict[str, Any]:
    """The status's ``cameras``: state, drops, rates and latency, and any doubt."""
    out: dict[str, Any] = {}
    for n, d in dropped.items():
        out[n] = {"state": states.get(n, CameraState.STALE), "dropped": d, **summary[n]}
        if n in doubts:
            out[n]["doubt"] = doubts[n]
    return out


def status_message(
    t: float, uptime: float, digest: int, verdict: Verdict, **parts: Any
) -> dict[str, Any]:
    """The ``skelfuse.status/1`` payload; ``parts`` are its other fields as they are."""
    report = verdict.report
    return {
        "t": round(t, 6),
        "uptime_s": round(uptime, 3),
        "version": __version__,
        "config_digest": digest,
        "state": report.state.name.lower(),
        "reason": report.reason,
        "zone_set": report.zone_set,
        "latched": list(report.latched),
        **parts,
    }


def readiness(
    states: Mapping[str, CameraState], serial: str, zenoh: str, published: bool, timed_out: bool
) -> str | None:
    """READY=1's ``STATUS=`` once every camera streams, Zenoh publishes and the line is open,
    or once the start-up timeout is over (then it names what is missing); None: not yet."""
    missing = [n for n, s in states.items() if s != CameraState.STREAMING]
    if (missing or not published or serial != "open") and not timed_out:
        return None
    why = []
    if missing:
        why.append("not streaming: " + ", ".join(missing))
    if not published:
        why.append(f"Zenoh {zenoh}")
    if serial != "open":
        why.append(f"serial {serial}")
    return f"started (degraded: {'; '.join(why)})" if why else "started"


class CameraWatch:
    """Logs every change of a camera's state and every new frame drop (each once); a fresh
    watch after a source restart, so the new source's drops are logged again."""

    def __init__(self) -> None:
        self.states: dict[str, CameraState] = {}
        self._dropped: dict[str, int] = {}

    def changed(self, states: dict[str, CameraState]) -> bool:
        """Take the states now; True when one changed (the status goes out at once)."""
        if states == self.states:
            return False
        for n, s in states.items():
            before = self.states.get(n)
            if before is not None and before != s:
                level = logging.INFO if s == CameraState.STREAMING else logging.WARNING
                log.log(level, "camera %s: %s -> %s", n, before, s, extra=fields(camera=n))
        self.states = states
        return True

    def drops(self, dropped: Mapping[str, int]) -> None:
        """Log the cameras whose queue dropped frames since the last look."""
        for n, d in dropped.items():
            if d > self._dropped.get(n, 0):
                log.warning(
                    "camera %s: %d frames dropped so far (the fusion loop fell behind)",
                    n,
                    d,
                    extra=fields(camera=n),
                )
                self._dropped[n] = d
