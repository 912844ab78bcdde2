"""What one camera saw in one frame, and one fused frame: the values and their JSON lines.

The line formats are documented in ``docs/formats.md``. Parsing is strict: every problem
raises :class:`~skelfuse.errors.InputError` naming the source, the line and the field.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import IO, Any, TypeGuard

import numpy as np
from numpy.typing import NDArray

from skelfuse import jsonout
from skelfuse.errors import InputError
from skelfuse.fusion import kinematics
from skelfuse.jsonin import OBSERVATION_LIMIT, PayloadError, load_json, quote
from skelfuse.skeleton import JOINT_BY_KEY, JOINT_SPEED_M_S, N_JOINTS, N_LINKS, Joint, Link

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Observation:
    """One camera frame after tracking and lifting."""

    t: float
    """Capture time, seconds on the cell's shared clock (Unix time in daemon recordings)."""
    camera: str
    """Name of the camera in the cell config."""
    joints: F64
    """``(J, 3)`` float64, metres, camera frame (x right, y down, z forward); NaN = not seen."""
    depth_step: float | None = None
    """Sec. 2.6: largest depth step (m) along the hip and hip-shoulder lines; None = unknown."""
    confidence: F64 | None = None
    """``(J,)`` tracker confidence 0..1 per joint, NaN where not given; None = not given."""
    depth_valid: float | None = None
    """Share 0..1 of the frame's depth pixels with a depth (a covered or blinded camera has
    few); None = unknown."""
    persons: int | None = None
    """People the tracker found in the frame (the joints are of one of them); None = unknown."""
    seq: int | None = None
    """Frames published before this one for this camera since its writer started (the camera
    node counts from 0, +1 per frame); None = not published (a recording, a local camera)."""
    people: tuple[PersonView, ...] | None = None
    """The people form: every person the camera saw (``joints``, ``confidence`` and
    ``depth_step`` are the first of them, ``persons`` their number); None = single form."""


@dataclass(frozen=True, slots=True)
class FusedFrame:
    """The fused skeleton after one observation was consumed."""

    t: float
    """Time of the observation just consumed (s)."""
    valid: bool
    """False until link lengths are captured and whenever no skeleton can be vouched for."""
    joints: F64
    """``(J, 3)`` float64, metres, world frame; NaN for joints not produced."""
    q: F64
    """``(L, 4)`` link quaternions (w, x, y, z) rotating each link's reference axis onto it."""
    lengths: F64
    """``(L,)`` the link lengths the chain is built with, metres: captured, or an average
    adult's until then where ``[fusion] prior_lengths`` (NaN: neither)."""
    sources: tuple[str, ...]
    """Per link: the camera whose quaternion was used, or ``extrapolated``."""
    root_source: str
    """The camera whose pelvis placed the chain, ``joints`` (all cameras), or ``extrapolated``."""
    root_t: float = -math.inf
    """Tick time of the root's last measurement: an extrapolated root is this old, and the
    safety margin's data age runs from here at the latest (a prediction never resets it)."""
    stale_links: NDArray[np.bool_] | None = None
    """``(L,)`` links unmeasured for longer than ``[fusion] max_extrapolation_s``: the joints
    beyond them are not vouched for, only bounded (:meth:`reach`); None: none."""

    joint_err: F64 | None = None
    """``(J,)`` each joint's error bound (m) as of ``joint_t`` (None: not known)."""
    joint_t: F64 | None = None
    """``(J,)`` capture time of the oldest data behind each joint (its root's and links'
    last measurements, s)."""
    speed_m_s: float = math.inf
    """The fastest fused joint's mean speed over the last 0.2 s at the newest tick (m/s;
    inf: not known, :class:`~skelfuse.fusion.pace.PaceMeter`)."""

    def radius(self, now: float | None = None, speed_m_s: float = JOINT_SPEED_M_S) -> F64:
        """``(J,)`` how far each joint may be from its place at ``now`` (default: the
        frame's time): its error bound plus ``speed_m_s`` times its data's age (NaN where
        not known)."""
        if self.joint_err is None or self.joint_t is None:
            return np.full(N_JOINTS, np.nan)
        at = self.t if now is None else now
        out: F64 = self.joint_err + speed_m_s * np.maximum(at - self.joint_t, 0.0)
        return out

    def reach(self) -> tuple[NDArray[np.intp], F64]:
        """``(anchor, radius)``, each ``(J,)``: joint j lies within ``radius[j]`` of joint
        ``anchor[j]`` (itself, radius 0, where every link on its path was measured lately)."""
        stale = self.stale_links if self.stale_links is not None else np.zeros(N_LINKS, bool)
        return kinematics.reach_bounds(stale, self.lengths)

    def vouched(self) -> NDArray[np.bool_]:
        """``(J,)``: joints the fused frame vouches for (valid, seen and not beyond a stale
        link); the others are left out of every output."""
        anchor, _ = self.reach()
        out: NDArray[np.bool_] = (
            (anchor == np.arange(N_JOINTS)) & np.isfinite(self.joints).all(axis=1) & self.valid
        )
        return out


MAX_SEQ = 2**53
"""A frame count stays an exact JSON number (below 2**53: 9.5e6 years at 30 Hz)."""

_JOINT_KEYS = tuple(j.key for j in Joint)
_LINK_KEYS = tuple(link.key for link in Link)


def _number(v: Any) -> TypeGuard[int | float]:
    return isinstance(v, int | float) and not isinstance(v, bool)


_REAL = (int, float)


def _finite3(x: Any, y: Any, z: Any) -> bool:
    """Three finite JSON numbers (not booleans): the per-joint check of every observation
    line, written for speed (``v - v`` is 0 for a finite number, NaN for inf and NaN)."""
    return (
        type(x) in _REAL
        and type(y) in _REAL
        and type(z) in _REAL
        and x - x == 0
        and y - y == 0
        and z - z == 0
    )


MAX_PEOPLE_IN_LINE = 16
"""The most people one observation line may list (a camera sees far fewer)."""


@dataclass(frozen=True, slots=True)
class PersonView:
    """One person in one camera frame (the people form of an observation line)."""

    joints: F64
    """``(J, 3)`` float64, metres, camera frame; NaN = not seen."""
    confidence: F64 | None = None
    depth_step: float | None = None
    track: int | None = None
    """The camera's own tracker id: a hint that may switch, never an identity."""


class _Fields:
    """The field checks of one observation line; every refusal names the line and field."""

    def __init__(self, source: str, line: int) -> None:
        self.source, self.line = source, line

    def bad(self, field: str, expected: str, got: Any) -> InputError:
        return InputError(
            self.source, f"field {quote(field)}: expected {expected}, got {quote(got)}", self.line
        )

    def person(self, obj: dict[str, Any], prefix: str) -> PersonView:
        """``joints``, ``confidence``, ``depth_step`` of one person (``prefix`` names where;
        the single form's other fields are ignored, as every unknown field is)."""
        raw = obj.get("joints")
        if not isinstance(raw, dict):
            raise self.bad(f"{prefix}joints", "an object from joint name to [x, y, z] or null", raw)
        joints = np.full((N_JOINTS, 3), np.nan)
        for name, value in raw.items():
            joint = JOINT_BY_KEY.get(name)
            if joint is None:
                raise self.bad(
                    f"{prefix}joints.{name}", f"a joint name ({', '.join(JOINT_BY_KEY)})", name
                )
            if value is None:
                continue
            if not (isinstance(value, list) and len(value) == 3 and _finite3(*value)):
                raise self.bad(
                    f"{prefix}joints.{name}", "[x, y, z] of finite numbers (metres) or null", value
                )
            joints[joint] = value
        depth_step = obj.get("depth_step")
        if depth_step is not None and (
            not _number(depth_step) or not math.isfinite(depth_step) or depth_step < 0
        ):
            raise self.bad(
                f"{prefix}depth_step",
                "a non-negative finite number of metres or absent",
                depth_step,
            )
        conf_raw = obj.get("confidence")
        confidence = None
        if conf_raw is not None:
            if not isinstance(conf_raw, dict):
                raise self.bad(f"{prefix}confidence", "an object from joint name to 0..1", conf_raw)
            confidence = np.full(N_JOINTS, np.nan)
            for name, value in conf_raw.items():
                joint = JOINT_BY_KEY.get(name)
                if joint is None:
                    raise self.bad(f"{prefix}confidence.{name}", "a joint name", name)
                if not _number(value) or not 0.0 <= value <= 1.0:
                    raise self.bad(f"{prefix}confidence.{name}", "a number in [0, 1]", value)
                confidence[joint] = value
        return PersonView(joints, confidence, None if depth_step is None else float(depth_step))

    def people(self, obj: dict[str, Any]) -> tuple[PersonView, ...]:
        """The people form: ``people``, a list of persons, alone (no ``joints``, no
        ``persons``: the list is the count)."""
        for single in ("joints", "persons", "confidence", "depth_step"):
            if single in obj:
                raise self.bad(
                    single, "absent beside 'people' (one form or the other)", obj[single]
                )
        raw = obj["people"]
        if not isinstance(raw, list) or len(raw) > MAX_PEOPLE_IN_LINE:
            raise self.bad("people", f"a list of at most {MAX_PEOPLE_IN_LINE} persons", raw)
        out = []
        for i, person in enumerate(raw):
            if not isinstance(person, dict):
                raise self.bad(f"people[{i}]", "a person object with 'joints'", person)
            unknown = set(person) - {"joints", "confidence", "depth_step", "track"}
            if unknown:
                name = sorted(unknown)[0]
                raise self.bad(
                    f"people[{i}].{name}", "one of joints, confidence, depth_step, track", name
                )
            track = person.get("track")
            if track is not None and (
                not isinstance(track, int) or isinstance(track, bool) or not 0 <= track < MAX_SEQ
            ):
                raise self.bad(
                    f"people[{i}].track", "the camera's tracker id (a whole number >= 0)", track
                )
            out.append(replace(self.person(person, f"people[{i}]."), track=track))
        return tuple(out)


def parse_observation(
    text: str | bytes, source: str, line: int, cameras: Sequence[str] | None = None
) -> Observation:
    """Parse one observation line; ``cameras`` (if given) are the names the config knows.

    The single form (top-level ``joints``) is one person; the people form (``people``)
    lists every person the camera saw, the first of them also as the single-form fields
    and their number as ``persons`` (docs/formats.md)."""
    try:
        obj = load_json(text, "line", OBSERVATION_LIMIT)
    except PayloadError as e:
        raise InputError(source, str(e).removeprefix("line: "), line) from None
    if not isinstance(obj, dict):
        raise InputError(source, f"expected a JSON object, got {type(obj).__name__}", line)
    fields = _Fields(source, line)
    bad = fields.bad
    t = obj.get("t")
    if not _number(t) or not math.isfinite(t):
        raise bad("t", "a finite number of seconds", t)
    cam = obj.get("camera")
    if not isinstance(cam, str):
        raise bad("camera", "a camera name (string)", cam)
    if cameras is not None and cam not in cameras:
        raise bad("camera", f"one of the config's cameras ({', '.join(cameras)})", cam)
    people: tuple[PersonView, ...] | None = None
    if "people" in obj:
        people = fields.people(obj)
    else:
        first = fields.person(obj, "")
        persons = obj.get("persons")
        if persons is not None and (
            not isinstance(persons, int) or isinstance(persons, bool) or persons < 0
        ):
            raise bad("persons", "a count of people >= 0 or absent", persons)
    depth_valid = obj.get("depth_valid")
    if depth_valid is not None and (not _number(depth_valid) or not 0.0 <= depth_valid <= 1.0):
        raise bad("depth_valid", "a share in [0, 1] or absent", depth_valid)
    seq = obj.get("seq")
    if seq is not None and (
        not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < MAX_SEQ
    ):
        raise bad(
            "seq", f"the writer's frame count, a whole number 0..{MAX_SEQ - 1}, or absent", seq
        )
    depth = None if depth_valid is None else float(depth_valid)
    if people is not None:
        return people_observation(float(t), cam, people, depth, seq)
    return Observation(
        t=float(t),
        camera=cam,
        joints=first.joints,
        depth_step=first.depth_step,
        confidence=first.confidence,
        depth_valid=depth,
        persons=persons,
        seq=seq,
    )


def people_observation(
    t: float,
    camera: str,
    people: Sequence[PersonView],
    depth_valid: float | None = None,
    seq: int | None = None,
) -> Observation:
    """A people-form observation: the first person also as the single-form fields and
    their number as ``persons`` (what the camera monitor and the recorder read)."""
    first = people[0] if people else PersonView(np.full((N_JOINTS, 3), np.nan))
    return Observation(
        t=t,
        camera=camera,
        joints=first.joints,
        depth_step=first.depth_step,
        confidence=first.confidence,
        depth_valid=depth_valid,
        persons=len(people),
        seq=seq,
        people=tuple(people),
    )


def _vec(p: F64) -> list[float] | None:
    return None if not np.all(np.isfinite(p)) else [float(x) for x in p]


def _person_dict(person: PersonView) -> dict[str, Any]:
    out: dict[str, Any] = {"joints": {j.key: _vec(person.joints[j]) for j in Joint}}
    if person.depth_step is not None:
        out["depth_step"] = person.depth_step
    if person.confidence is not None:
        c = person.confidence
        out["confidence"] = {j.key: float(c[j]) for j in Joint if np.isfinite(c[j])}
    if person.track is not None:
        out["track"] = person.track
    return out


def observation_to_json(obs: Observation) -> str:
    """One observation as a JSON line (no newline).

    Floats are written in full (Python's shortest round-trip form), so a recording
    replays to exactly the fused output the daemon produced from it.
    """
    obj: dict[str, Any] = {"t": obs.t, "camera": obs.camera}
    if obs.people is None:
        obj.update(_person_dict(PersonView(obs.joints, obs.confidence, obs.depth_step)))
        if obs.persons is not None:
            obj["persons"] = obs.persons
    else:
        obj["people"] = [_person_dict(person) for person in obs.people]
    if obs.depth_valid is not None:
        obj["depth_valid"] = obs.depth_valid
    if obs.seq is not None:
        obj["seq"] = obs.seq
    return jsonout.dumps(obj)


def fused_to_dict(frame: FusedFrame) -> dict[str, Any]:
    """A fused frame as the JSON object of ``docs/formats.md``."""
    joints: dict[str, list[float]] = {}
    radii: dict[str, float] = {}
    links: dict[str, Any] = {}
    if frame.valid:
        seen = frame.vouched().tolist()
        rows = np.round(frame.joints, 6).tolist()
        joints = {k: row for k, ok, row in zip(_JOINT_KEYS, seen, rows, strict=True) if ok}
        radius = np.round(frame.radius(), 4).tolist()
        radii = {k: r for k, ok, r in zip(_JOINT_KEYS, seen, radius, strict=True) if ok and r == r}
        qs = np.round(frame.q, 7).tolist()
        lengths = np.round(frame.lengths, 6).tolist()
        for key, q, length, src in zip(_LINK_KEYS, qs, lengths, frame.sources, strict=True):
            links[key] = {"q": q, "length": length, "source": src}
    return {
        "t": round(frame.t, 6),
        "valid": frame.valid,
        "joints": joints,
        "radius": radii,
        "links": links,
    }


def read_observations(
    stream: IO[str], source: str, cameras: Sequence[str] | None = None
) -> Iterator[Observation]:
    """Observations of a JSON-lines stream in file order; a camera's time must not go back."""
    last_t: dict[str, float] = {}
    for n, text in enumerate(stream, start=1):
        if not text.strip():
            raise InputError(source, "empty line: expected one JSON object per line", n)
        obs = parse_observation(text, source, n, cameras)
        prev = last_t.get(obs.camera)
        if prev is not None and obs.t < prev:
            raise InputError(
                source,
                f"field 't': camera {obs.camera!r} went back in time ({obs.t} after {prev})",
                n,
            )
        last_t[obs.camera] = obs.t
        yield obs
