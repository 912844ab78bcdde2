"""``[[zones]]``, ``[safety]`` (with ``[safety.body]``) and ``[robot]`` of the cell config:
strict parsing into frozen values, every mistake named with its dotted key."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from skelfuse.configcheck import Problems, is_number, resolve
from skelfuse.credentials import located
from skelfuse.safety.body import BodyModel
from skelfuse.safety.states import MAX_ZONES
from skelfuse.safety.zones import LEVELS, Box, Cylinder, Level, Prism, Shape, polygon_problem

_SHAPE_KEYS = {
    "box": {"min", "max", "yaw_deg"},
    "cylinder": {"center", "radius", "z_min", "z_max"},
    "prism": {"polygon", "z_min", "z_max"},
}
_ZONE_KEYS = {"name", "set", "level", "shape", "restart_interlock", "hold_ms"}
_SAFETY_KEYS = {
    "zone_set",
    "hold_ms",
    "warning_margin_m",
    "reset_secret_file",
    "command_secret_file",
    "zone_set_switch",
    "disagreement_m",
    "body",
    "min_depth_valid",
    "max_calibration_residual_m",
}
_BODY_KEYS = {f.name for f in fields(BodyModel)}


MAX_ROBOT_SPEED_M_S = 10.0
"""A declared robot speed above this is not physical for a collaborative cell: refused."""
MAX_RADIUS_M = 2.0
"""A robot capsule radius above this is refused."""


@functools.lru_cache(maxsize=16)
def _box(lo: tuple[float, ...], hi: tuple[float, ...]) -> tuple[Any, Any]:
    return np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Bounds:
    """``[cell] bounds``: the box (world frame, m) every joint and robot point must lie in.

    Values from the network or a file outside it are refused: they are not physical in
    this cell, and unbounded values would make every distance check unbounded in cost.
    """

    min: tuple[float, float, float] = (-10.0, -10.0, -10.0)
    max: tuple[float, float, float] = (10.0, 10.0, 10.0)

    def outside(self, points: Any) -> Any:
        """Per point ``(N, 3)``: True where a finite point lies outside (NaN rows: False).
        Runs on every observation: NaN compares False, so finiteness is checked only
        when something lies outside."""
        p = np.asarray(points, dtype=np.float64)
        lo, hi = _box(self.min, self.max)
        out = ((p < lo) | (p > hi)).any(axis=1)
        if out.any():
            out &= np.isfinite(p).all(axis=1)
        return out

    def describe(self) -> str:
        return f"inside the cell bounds {list(self.min)}..{list(self.max)} m"


@dataclass(frozen=True, slots=True)
class ZoneConfig:
    """One ``[[zones]]`` table."""

    name: str
    set: str
    level: Level
    """``warning`` (its zone reads WARN when entered) or ``protective`` (STOP)."""
    shape: Shape
    restart_interlock: bool = False
    """A STOP of this zone latches until an operator's reset (the daemon's latch only)."""
    hold_s: float | None = None
    """``hold_ms``: this zone's hold after the last evidence of a violation (None: ``[safety]
    hold_ms``)."""


@dataclass(frozen=True, slots=True)
class RobotConfig:
    """``[robot]``: speed and separation monitoring (ISO/TS 15066); off unless configured."""

    source: str = "none"
    """``none`` (no separation monitoring), ``static`` (capsules from ``points``/``radii``)
    or ``zenoh`` (``skelfuse/<cell>/robot/state``)."""
    points: tuple[tuple[float, float, float], ...] = ()
    radii: tuple[float, ...] = ()
    speed_m_s: float = 1.0
    """v_r when the robot state gives none (the robot's top speed towards people)."""
    reaction_time_s: float = 0.25
    """T_r: this system's reaction time: camera latency, fusion, the telegram's line time,
    the PLC cycle and its watchdog."""
    stopping_time_s: float = 0.3
    """T_s: the robot's stopping time (its datasheet, at the configured speed and load)."""
    stopping_distance_m: float = 0.25
    """S_s: the robot's stopping distance."""
    intrusion_m: float = 0.1
    """C: intrusion distance (ISO 13855) beyond what the body capsules already cover."""
    robot_uncertainty_m: float = 0.02
    """Z_r: the robot position's uncertainty."""
    warning_margin_m: float = 0.5
    """WARN while the separation is under S_p plus this."""
    staleness_ms: float = 100.0
    """Robot state older than this counts as unknown."""
    secret_file: Path | None = None
    """When set, every robot state must carry its HMAC (``docs/safety.md``)."""

    @property
    def enabled(self) -> bool:
        return self.source != "none"


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    zones: tuple[ZoneConfig, ...] = ()
    zone_set: str = ""
    """The set active at start ('' when there are no zones)."""
    hold_s: float = 0.5
    warning_margin_m: float = 0.3
    """A person this near a zone counts as near it (lost-inside memory)."""
    reset_secret_file: Path | None = None
    """Deprecated name of ``command_secret_file`` (still read, with a warning)."""
    disagreement_m: float = 0.5
    """Cameras whose views of the person's pelvis are further apart than this disagree
    (two people, or a moved camera): UNKNOWN."""
    body: BodyModel = field(default_factory=BodyModel)
    robot: RobotConfig = field(default_factory=RobotConfig)
    min_depth_valid: float = 0.2
    """A camera whose depth image has a smaller share of valid pixels is blind (stale)."""
    command_secret_file: Path | None = None
    """The HMAC secret of signed commands (zone-set switches and resets)."""
    zone_set_switch: str = "signed"
    """``signed`` (a signed command), ``unsigned`` (a plain name: UNSAFE on a shared
    network) or ``off`` (no switches over the network)."""
    max_calibration_residual_m: float = 0.05
    """A camera whose recorded ``calibration_residual_m`` is larger is not calibrated: every
    zone UNKNOWN."""

    @property
    def secret_file(self) -> Path | None:
        """The command secret's file (the deprecated key as a fallback)."""
        return self.command_secret_file or self.reset_secret_file

    def sets(self) -> list[str]:
        """Zone set names in config order."""
        return list(dict.fromkeys(z.set for z in self.zones))

    def zones_of(self, zone_set: str) -> list[ZoneConfig]:
        return [z for z in self.zones if z.set == zone_set]

    def hold_of(self, zone: ZoneConfig) -> float:
        """The zone's hold (s): its own ``hold_ms``, else ``[safety] hold_ms``."""
        return self.hold_s if zone.hold_s is None else zone.hold_s


def _vector(p: Problems, key: str, raw: Any, n: int) -> tuple[float, ...] | None:
    if isinstance(raw, list) and len(raw) == n and all(is_number(v) for v in raw):
        return tuple(float(v) for v in raw)
    p.add(key, f"a list of {n} numbers", raw)
    return None


def _z_range(p: Problems, key: str, t: dict[str, Any]) -> tuple[float, float] | None:
    lo, hi = t.get("z_min"), t.get("z_max")
    if not is_number(lo) or not is_number(hi) or hi <= lo:
        p.add(f"{key}.z_min/z_max", "numbers with z_min < z_max (m)", [lo, hi])
        return None
    return float(lo), float(hi)


def _shape(p: Problems, key: str, t: dict[str, Any]) -> Shape | None:
    kind = t.get("shape")
    if kind not in _SHAPE_KEYS:
        p.add(f"{key}.shape", "'box', 'cylinder' or 'prism'", kind)
        return None
    p.unknown(f"{key}.", t, _ZONE_KEYS | _SHAPE_KEYS[kind])
    if kind == "box":
        lo, hi = (
            _vector(p, f"{key}.min", t.get("min"), 3),
            _vector(p, f"{key}.max", t.get("max"), 3),
        )
        yaw = p.number(f"{key}.yaw_deg", t.get("yaw_deg"), 0.0, -360, 360, "degrees -360..360")
        if lo is None or hi is None:
            return None
        if any(h <= m for m, h in zip(lo, hi, strict=True)):
            p.add(f"{key}.max", "every coordinate above min (a positive size)", list(hi))
            return None
        return Box((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]), yaw)
    z = _z_range(p, key, t)
    if kind == "cylinder":
        c = _vector(p, f"{key}.center", t.get("center"), 2)
        r = t.get("radius")
        if not is_number(r) or r <= 0:
            p.add(f"{key}.radius", "a positive radius (m)", r)
            return None
        return None if c is None or z is None else Cylinder((c[0], c[1]), float(r), *z)
    raw = t.get("polygon")
    if not isinstance(raw, list) or not all(
        isinstance(q, list) and len(q) == 2 and all(is_number(v) for v in q) for q in raw
    ):
        p.add(f"{key}.polygon", "a list of [x, y] points", raw)
        return None
    poly = [(float(q[0]), float(q[1])) for q in raw]
    why = polygon_problem(poly)
    if why is not None:
        p.add(f"{key}.polygon", why, raw)
        return None
    return None if z is None else Prism(tuple(poly), *z)


def _zones(p: Problems, raw: Any) -> list[ZoneConfig]:
    if raw is None:
        return []
    if not isinstance(raw, list):
        p.add("zones", "[[zones]] tables", raw)
        return []
    out = []
    for i, t in enumerate(raw):
        key = f"zones[{i}]"
        if not isinstance(t, dict):
            p.add(key, "a table", t)
            continue
        name, zset, level = t.get("name"), t.get("set", "default"), t.get("level")
        if not isinstance(name, str) or not name:
            p.add(f"{key}.name", "a non-empty string", name)
        if not isinstance(zset, str) or not zset:
            p.add(f"{key}.set", "a zone set name", zset)
        if level not in LEVELS:
            p.add(f"{key}.level", "'warning' or 'protective'", level)
        latch = t.get("restart_interlock", False)
        if not isinstance(latch, bool):
            p.add(f"{key}.restart_interlock", "true or false", latch)
        hold = (
            None
            if t.get("hold_ms") is None
            else p.number(
                f"{key}.hold_ms", t.get("hold_ms"), 500.0, 0.0, 60_000.0, "a hold time 0..60000 ms"
            )
        )
        shape = _shape(p, key, t)
        good = isinstance(name, str) and name and isinstance(zset, str) and level in LEVELS
        if shape is not None and good and isinstance(latch, bool):
            lvl: Level = "protective" if level == "protective" else "warning"
            hold_s = None if hold is None else hold / 1000.0
            out.append(ZoneConfig(str(name), str(zset), lvl, shape, latch, hold_s))
    for zset in dict.fromkeys(z.set for z in out):
        names = [z.name for z in out if z.set == zset]
        if len(names) > MAX_ZONES:
            p.add(f"zones (set {zset!r})", f"at most {MAX_ZONES} zones per set", len(names))
        for n in sorted({n for n in names if names.count(n) > 1}):
            p.add(f"zones (set {zset!r})", "unique zone names within a set", n)
    return out


def _robot(p: Problems, raw: Any, base: Path | None) -> RobotConfig:
    t = p.table("robot", raw)
    known = {f.name for f in fields(RobotConfig)}
    p.unknown("robot.", t, known)
    source = t.get("source", "none")
    if source not in ("none", "static", "zenoh"):
        p.add("robot.source", "'none', 'static' or 'zenoh'", source)
        source = "none"
    vals: dict[str, Any] = {}
    for f in fields(RobotConfig):
        if f.name in ("source", "points", "radii", "secret_file") or f.name not in t:
            continue
        vals[f.name] = p.number(
            f"robot.{f.name}",
            t[f.name],
            f.default,  # type: ignore[arg-type]
            0.0,
            1e4,
            "a non-negative number",
        )
    points: tuple[tuple[float, float, float], ...] = ()
    radii: tuple[float, ...] = ()
    if source == "static":
        raw_pts, raw_r = t.get("points"), t.get("radii")
        pts = (
            [_vector(p, f"robot.points[{i}]", q, 3) for i, q in enumerate(raw_pts)]
            if (isinstance(raw_pts, list) and len(raw_pts) >= 2)
            else None
        )
        if pts is None:
            p.add("robot.points", "at least 2 [x, y, z] points (the link ends)", raw_pts)
        n = len(pts) - 1 if pts else 1
        if not (
            isinstance(raw_r, list)
            and len(raw_r) == n
            and all(is_number(r) and r > 0 for r in raw_r)
        ):
            p.add("robot.radii", f"{n} positive radii (one per segment)", raw_r)
        elif pts and all(q is not None for q in pts):
            points = tuple((q[0], q[1], q[2]) for q in pts if q is not None)
            radii = tuple(float(r) for r in raw_r)
    secret: Path | None = None
    if "secret_file" in t:
        raw_secret = t["secret_file"]
        if not isinstance(raw_secret, str) or not raw_secret:
            p.add(
                "robot.secret_file", "the path of a file holding the robot state secret", raw_secret
            )
        else:
            secret = resolve(raw_secret, base)
            if not located(secret).is_file():
                p.add("robot.secret_file", "an existing file", str(secret))
    return RobotConfig(str(source), points, radii, **vals, secret_file=secret)


def parse_safety(data: dict[str, Any], p: Problems, base: Path | None) -> SafetyConfig:
    """The safety part of a parsed config document."""
    zones = _zones(p, data.get("zones"))
    t = p.table("safety", data.get("safety", {}))
    p.unknown("safety.", t, _SAFETY_KEYS)
    raw_zones = data.get("zones")
    raw_zones = raw_zones if isinstance(raw_zones, list) else []
    sets = list(
        dict.fromkeys(  # as written, so a set whose zones have mistakes still counts
            str(t.get("set", "default")) for t in raw_zones if isinstance(t, dict)
        )
    )
    zone_set = t.get("zone_set", sets[0] if sets else "")
    if sets and zone_set not in sets:
        p.add("safety.zone_set", f"one of the zone sets {sets}", zone_set)
    hold = p.number(
        "safety.hold_ms", t.get("hold_ms"), 500.0, 0.0, 60_000.0, "a hold time 0..60000 ms"
    )
    margin = p.number(
        "safety.warning_margin_m", t.get("warning_margin_m"), 0.3, 0.0, 10.0, "a margin 0..10 m"
    )
    disagree = p.number(
        "safety.disagreement_m", t.get("disagreement_m"), 0.5, 0.05, 10.0, "a distance 0.05..10 m"
    )
    depth_valid = p.number(
        "safety.min_depth_valid", t.get("min_depth_valid"), 0.2, 0.0, 1.0, "a share 0..1"
    )
    max_residual = p.number(
        "safety.max_calibration_residual_m",
        t.get("max_calibration_residual_m"),
        0.05,
        0.001,
        1.0,
        "a residual 0.001..1 m",
    )
    files: dict[str, Path | None] = {}
    for key in ("reset_secret_file", "command_secret_file"):
        files[key] = None
        if key not in t:
            continue
        raw = t[key]
        if not isinstance(raw, str) or not raw:
            p.add(f"safety.{key}", "the path of a file holding the command secret", raw)
        else:
            files[key] = resolve(raw, base)
            if not located(files[key]).is_file():  # type: ignore[arg-type]
                p.add(f"safety.{key}", "an existing file", str(files[key]))
    switch = t.get("zone_set_switch", "signed")
    if switch not in ("signed", "unsigned", "off"):
        p.add("safety.zone_set_switch", "'signed', 'unsigned' (unsafe) or 'off'", switch)
        switch = "signed"
    bt = p.table("safety.body", t.get("body", {}))
    p.unknown("safety.body.", bt, _BODY_KEYS)
    body_vals = {
        k: p.number(f"safety.body.{k}", bt[k], 0.0, 0.0, 10.0, "a non-negative number")
        for k in _BODY_KEYS
        if k in bt
    }
    body = BodyModel(**body_vals)
    if body.hand_length_m < body.hand_radius_m:
        p.add(
            "safety.body.hand_length_m",
            f"at least hand_radius_m ({body.hand_radius_m:g}): it runs from the wrist to the "
            "fingertips, the capsule's round end included",
            body.hand_length_m,
        )
    robot = _robot(p, data.get("robot", {}), base)
    return SafetyConfig(
        tuple(zones),
        str(zone_set) if isinstance(zone_set, str) else "",
        hold / 1000.0,
        margin,
        files["reset_secret_file"],
        disagree,
        body,
        robot,
        depth_valid,
        files["command_secret_file"],
        str(switch),
        max_residual,
    )
