"""The cell config: a strict TOML loader into frozen dataclasses.

Every mistake is collected before anything is raised, each with its dotted key, what was
expected and what was found; unknown keys are rejected with the nearest valid name.
Relative paths resolve from the config file's folder.
"""

from __future__ import annotations

import binascii
import glob as globmod
import json
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.configcheck import Problems as _Problems
from skelfuse.configcheck import is_number as _is_number
from skelfuse.configcheck import resolve as _resolve
from skelfuse.errors import ConfigError
from skelfuse.fusion.fuser import CameraModel
from skelfuse.fusion.lengths import LengthCaptureParams
from skelfuse.fusion.params import DEFAULT_MODE, MODES, FusionParams, preset
from skelfuse.geometry import transforms
from skelfuse.lifting import Intrinsics
from skelfuse.observation import MAX_PEOPLE_IN_LINE
from skelfuse.safety.settings import Bounds, SafetyConfig, parse_safety
from skelfuse.safety.zones import zone_corners

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """One ``[[cameras]]`` table."""

    name: str
    """Unique name, used in observations and outputs."""
    to_world: F64
    """``(4, 4)`` camera frame -> world frame, metres, world z up."""
    source: str = "sim"
    """Where frames come from (``sim``, ``oak``, ``replay``, ``zenoh``)."""
    intrinsics: Intrinsics | None = None
    """Pinhole intrinsics; None = read from the device (or the simulator's default)."""
    replay: Path | None = None
    """``source = "replay"``: the recording (observation format) this camera's frames
    come from; several cameras may name the same file."""
    serial: str | None = None
    """``source = "oak"``: the device's serial number (MXID), which picks the device."""
    rate_hz: float = 30.0
    """``source = "oak"``: frames per second asked of the device."""
    nn_archive: Path | None = None
    """``source = "oak"``: a depthai NN archive run on the camera; None = pose on the host."""
    video: str | None = None
    """``source = "video"``: a video file (relative to the config) or a V4L2 device
    (``/dev/video0``)."""
    frames: str | None = None
    """``source = "frames"``: a glob of image files (relative to the config), in name order."""
    distance_m: float = 2.0
    """``video``/``frames``: how far from the camera the person's hips are placed (RGB only:
    the model's own 3D landmarks are placed at this distance)."""
    node: str | None = None
    """``source = "zenoh"``: the camera node whose frames these are (its name travels as each
    put's attachment); frames from any other writer are refused. None = any one writer."""
    calibration_residual_m: float | None = None
    """The RMS residual ``skelfuse calibrate`` recorded when it fitted ``to_world``; None =
    no record (extrinsics the integrator measured and vouches for)."""

    def model(self) -> CameraModel:
        return CameraModel(self.name, self.to_world)


@dataclass(frozen=True, slots=True)
class SerialConfig:
    """``[serial]``: the line that carries the safety telegram to the PLC."""

    port: str = "pty"
    """A device path (``/dev/serial/by-id/...``), a pyserial URL, or ``pty``: a
    pseudo-terminal pair whose reader path is printed at start."""
    baudrate: int = 115200
    connection_id: int = 1
    """Telegram bytes 4-5: the PLC checks it, so a cable to the wrong cell shows."""
    telegram_version: int = 1
    """1 (default) or 2: version 2 carries the number of people in view in byte 25."""


DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """``[zenoh]``: the session that publishes to the factory network."""

    mode: str = "peer"
    """``peer`` or ``client``."""
    listen: tuple[str, ...] = DEFAULT_LISTEN
    """Endpoints to listen on (default: loopback only)."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (peers or routers)."""
    config: Path | None = None
    """A Zenoh JSON5 file for everything else (TLS, access control); its keys come first,
    ``mode``/``listen``/``connect`` given here override them. Multicast scouting is off
    unless that file turns it on."""


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    """``[daemon]``: timing of the long-running process."""

    heartbeat_ms: int = 50
    """A telegram at least this often, computed afresh when no new data came."""
    status_interval_s: float = 1.0
    start_timeout_s: float = 10.0
    """READY=1 after this long even when not every part is up (then as degraded)."""
    max_clock_offset_ms: float = 10.0
    """``zenoh`` cameras: a camera node whose clock is further off than this is logged
    and reported (``clock_ok`` false); its frames are still judged by their capture time."""
    node: str = ""
    """``skelfuse camera-node``: this node's name on the network (default: the host name)."""
    cpu_wakeup_latency_us: int | None = 0
    """Ask the kernel (PM QoS, ``/dev/cpu_dma_latency``) to keep the CPUs out of idle states
    slower than this to wake while the daemon runs: a frame then finds the loop's caches
    warm (about 2x less latency and CPU per frame, measured); None (``false``) asks nothing."""


@dataclass(frozen=True, slots=True)
class CellConfig:
    """A whole cell."""

    name: str
    """``[cell] name``: the cell's name in topics and logs."""
    cameras: tuple[CameraConfig, ...]
    fusion: FusionParams
    """``[fusion]``: ``mode`` picks the preset; every other key overrides one field."""
    path: Path | None = None
    """The file this was read from (None when built in code)."""
    sim: dict[str, Any] = field(default_factory=dict)
    """``[sim]``: options of the simulated cell (tasks, seed)."""
    serial: SerialConfig = field(default_factory=SerialConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    """``[[zones]]``, ``[safety]``, ``[robot]``."""
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    """The TOML document as parsed (the config digest and SIGHUP reload compare it)."""
    bounds: Bounds = field(default_factory=Bounds)
    """``[cell] bounds``: every joint and robot point must lie in this box (world, m)."""

    @property
    def future_limit_s(self) -> float:
        """A time from the network further ahead of this box's clock than this is refused:
        the clock offset allowed plus one fusion tick."""
        return self.daemon.max_clock_offset_ms / 1000.0 + 1.0 / self.fusion.tick_hz

    def camera_models(self) -> list[CameraModel]:
        return [c.model() for c in self.cameras]


_TOP_KEYS = {
    "cell",
    "cameras",
    "fusion",
    "sim",
    "serial",
    "daemon",
    "zenoh",
    "zones",
    "safety",
    "robot",
}
_CELL_KEYS = {"name", "bounds"}
_CAMERA_KEYS = {
    "name",
    "to_world",
    "source",
    "intrinsics",
    "serial",
    "replay",
    "rate_hz",
    "nn_archive",
    "video",
    "frames",
    "distance_m",
    "node",
    "calibration_residual_m",
}
_SOURCES = ("sim", "oak", "replay", "zenoh", "video", "frames")
_INTRINSICS_KEYS = {"width", "height", "fx", "fy", "cx", "cy"}
_FUSION_FIELDS = {f.name for f in fields(FusionParams)} - {"lengths"}
_LENGTH_FIELDS = {f.name for f in fields(LengthCaptureParams)}
_SIM_KEYS = {"seed", "trackers", "task", "touches_per_wrist", "speed", "people"}
MAX_SIM_PEOPLE = 4


def _matrix(value: Any, key: str, problems: _Problems) -> F64 | None:
    ok = (
        isinstance(value, list)
        and len(value) == 4
        and all(
            isinstance(r, list) and len(r) == 4 and all(_is_number(x) for x in r) for r in value
        )
    )
    if not ok:
        problems.add(key, "a 4x4 row-major nested list of numbers", value)
        return None
    T = np.array(value, dtype=np.float64)
    if not transforms.is_rigid(T, tol=1e-4):
        problems.add(
            key, "a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)", value
        )
        return None
    # Re-orthonormalise what passed the 1e-4 check so that downstream maths is exact.
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = U @ Vt
    return T


def _camera(i: int, table: Any, problems: _Problems, base: Path | None) -> CameraConfig | None:
    key = f"cameras[{i}]"
    if not isinstance(table, dict):
        problems.add(key, "a table", table)
        return None
    problems.unknown(f"{key}.", table, _CAMERA_KEYS)
    name = table.get("name")
    if not isinstance(name, str) or not name:
        problems.add(f"{key}.name", "a non-empty string", name)
    if "to_world" not in table:
        problems.add(f"{key}.to_world", "a 4x4 camera-to-world transform", None)
        T = None
    else:
        T = _matrix(table["to_world"], f"{key}.to_world", problems)
    source = table.get("source", "sim")
    if source not in _SOURCES:
        problems.add(f"{key}.source", f"one of {', '.join(_SOURCES)}", source)
    intr = None
    if "intrinsics" in table:
        raw = table["intrinsics"]
        if not isinstance(raw, dict):
            problems.add(f"{key}.intrinsics", "a table with width, height, fx, fy, cx, cy", raw)
        else:
            problems.unknown(f"{key}.intrinsics.", raw, _INTRINSICS_KEYS)
            vals: dict[str, float] = {}
            for k in sorted(_INTRINSICS_KEYS):
                v = raw.get(k)
                if not _is_number(v) or v <= 0:
                    problems.add(f"{key}.intrinsics.{k}", "a positive number", v)
                else:
                    vals[k] = v
            if len(vals) == len(_INTRINSICS_KEYS):
                intr = Intrinsics(
                    int(vals["width"]),
                    int(vals["height"]),
                    float(vals["fx"]),
                    float(vals["fy"]),
                    float(vals["cx"]),
                    float(vals["cy"]),
                )
    replay: Path | None = None
    if source == "replay" or "replay" in table:
        raw_path = table.get("replay")
        if not isinstance(raw_path, str) or not raw_path:
            problems.add(f"{key}.replay", "the path of a recording (observation format)", raw_path)
        else:
            replay = _resolve(raw_path, base)
            if source == "replay" and not replay.is_file():
                problems.add(f"{key}.replay", "an existing recording file", str(replay))
    mxid = table.get("serial")
    if source == "oak" and (not isinstance(mxid, str) or not mxid):
        problems.add(f"{key}.serial", "the OAK device's serial number (MXID) as a string", mxid)
    elif mxid is not None and not isinstance(mxid, str):
        problems.add(f"{key}.serial", "a string (the OAK device's MXID)", mxid)
    rate = table.get("rate_hz", 30.0)
    if not _is_number(rate) or not 1 <= rate <= 120:
        problems.add(f"{key}.rate_hz", "a frame rate 1..120 (Hz)", rate)
        rate = 30.0
    archive: Path | None = None
    if "nn_archive" in table:
        raw_archive = table["nn_archive"]
        if not isinstance(raw_archive, str) or not raw_archive:
            problems.add(f"{key}.nn_archive", "the path of a depthai NN archive", raw_archive)
        else:
            archive = _resolve(raw_archive, base)
            if not archive.is_file():
                problems.add(f"{key}.nn_archive", "an existing NN archive file", str(archive))
    video = frames = None
    if source == "video" or "video" in table:
        raw_video = table.get("video")
        if not isinstance(raw_video, str) or not raw_video:
            problems.add(
                f"{key}.video", "a video file or a V4L2 device like /dev/video0", raw_video
            )
        elif raw_video.startswith("/dev/"):
            video = raw_video
        else:
            video = str(_resolve(raw_video, base))
            if source == "video" and not Path(video).is_file():
                problems.add(f"{key}.video", "an existing video file", video)
    if source == "frames" or "frames" in table:
        raw_frames = table.get("frames")
        if not isinstance(raw_frames, str) or not raw_frames:
            problems.add(f"{key}.frames", "a glob of image files like 'frames/*.jpg'", raw_frames)
        else:
            frames = str(_resolve(raw_frames, base))
            if source == "frames" and not globmod.glob(frames):
                problems.add(f"{key}.frames", "a glob that matches image files", frames)
    dist = table.get("distance_m", 2.0)
    if not _is_number(dist) or not 0.3 <= dist <= 20.0:
        problems.add(f"{key}.distance_m", "a distance 0.3..20 (m)", dist)
        dist = 2.0
    node = table.get("node")
    if node is not None and (not isinstance(node, str) or not 0 < len(node) <= 64):
        problems.add(f"{key}.node", "the camera node's name (1..64 characters)", node)
        node = None
    elif node is not None and source != "zenoh":
        problems.add(f"{key}.node", "absent: only a 'zenoh' camera comes from a node", node)
    residual = table.get("calibration_residual_m")
    if residual is not None and (not _is_number(residual) or not 0.0 <= residual <= 10.0):
        problems.add(
            f"{key}.calibration_residual_m",
            "the calibration's RMS residual 0..10 (m), as skelfuse calibrate writes it",
            residual,
        )
        residual = None
    if not isinstance(name, str) or not name or T is None or source not in _SOURCES:
        return None
    serial_number = mxid if isinstance(mxid, str) else None
    return CameraConfig(
        name,
        T,
        str(source),
        intr,
        replay,
        serial_number,
        float(rate),
        archive,
        video,
        frames,
        float(dist),
        node,
        None if residual is None else float(residual),
    )


def _fusion(raw: Any, problems: _Problems) -> FusionParams:
    if not isinstance(raw, dict):
        problems.add("fusion", "a table", raw)
        return preset(DEFAULT_MODE)
    problems.unknown("fusion.", raw, _FUSION_FIELDS | {"lengths"})
    mode = raw.get("mode", DEFAULT_MODE)
    if mode not in MODES:
        problems.add("fusion.mode", f"one of {', '.join(MODES)}", mode)
        mode = DEFAULT_MODE
    base = preset(mode)
    overrides: dict[str, Any] = {}
    for f in fields(FusionParams):
        if f.name in ("mode", "lengths") or f.name not in raw:
            continue
        v = raw[f.name]
        default = getattr(base, f.name)
        if isinstance(default, bool):
            if not isinstance(v, bool):
                problems.add(f"fusion.{f.name}", "true or false", v)
                continue
        elif isinstance(default, int | float):
            if not _is_number(v) or v < 0:
                problems.add(f"fusion.{f.name}", "a non-negative number", v)
                continue
            v = type(default)(v)
        elif f.name == "axis_gate" and v not in ("vector_part", "axis_tip"):
            problems.add("fusion.axis_gate", "'vector_part' or 'axis_tip'", v)
            continue
        overrides[f.name] = v
    for name in ("tick_hz", "staleness_s"):
        if name in overrides and overrides[name] <= 0:
            problems.add(f"fusion.{name}", "a positive number", overrides[name])
            del overrides[name]
    for low, high in (
        ("radius_scale_slow", "radius_scale"),
        ("radius_slow_m_s", "radius_full_m_s"),
    ):
        lo_v = overrides.get(low, getattr(base, low))
        hi_v = overrides.get(high, getattr(base, high))
        if lo_v > hi_v:  # a still body's radii never wider than a moving one's
            problems.add(f"fusion.{low}", f"at most fusion.{high} ({hi_v:g})", lo_v)
            overrides.pop(low, None)
            overrides.pop(high, None)
    for name, top in (("max_people", MAX_PEOPLE_IN_LINE), ("confirm_frames", 100)):
        v = raw.get(name)
        if name in overrides and not (isinstance(v, int) and 1 <= v <= top):
            problems.add(f"fusion.{name}", f"a whole number 1..{top}", v)
            del overrides[name]
    lengths = base.lengths
    if "lengths" in raw:
        lt = raw["lengths"]
        if not isinstance(lt, dict):
            problems.add("fusion.lengths", "a table", lt)
        else:
            problems.unknown("fusion.lengths.", lt, _LENGTH_FIELDS | {"preset"})
            if lt.get("preset") == "paper":
                lengths = LengthCaptureParams.paper()
            elif "preset" in lt:
                problems.add("fusion.lengths.preset", "'paper' or absent", lt["preset"])
            lo: dict[str, Any] = {}
            for k in ("window",):
                if k in lt:
                    if not isinstance(lt[k], int) or isinstance(lt[k], bool) or lt[k] < 2:
                        problems.add(f"fusion.lengths.{k}", "an integer >= 2", lt[k])
                    else:
                        lo[k] = lt[k]
            for k in ("max_ratio_std_sum", "max_ratio"):
                if k in lt:
                    if not _is_number(lt[k]) or lt[k] <= 0:
                        problems.add(f"fusion.lengths.{k}", "a positive number", lt[k])
                    else:
                        lo[k] = float(lt[k])
            if "ratio_check" in lt:
                if lt["ratio_check"] not in ("mean", "every"):
                    problems.add(
                        "fusion.lengths.ratio_check", "'mean' or 'every'", lt["ratio_check"]
                    )
                else:
                    lo["ratio_check"] = lt["ratio_check"]
            if "robust" in lt:
                if not isinstance(lt["robust"], bool):
                    problems.add("fusion.lengths.robust", "true or false", lt["robust"])
                else:
                    lo["robust"] = lt["robust"]
            lengths = replace(lengths, **lo)
    return replace(base, lengths=lengths, **overrides)


def _serial(raw: Any, problems: _Problems, base: Path | None) -> SerialConfig:
    if not isinstance(raw, dict):
        problems.add("serial", "a table", raw)
        return SerialConfig()
    problems.unknown("serial.", raw, {"port", "baudrate", "connection_id", "telegram_version"})
    port = raw.get("port", "pty")
    if not isinstance(port, str) or not port:
        problems.add("serial.port", "a device path, a pyserial URL or 'pty'", port)
        port = "pty"
    elif port != "pty" and "://" not in port:
        port = str(_resolve(port, base))
    baud = raw.get("baudrate", 115200)
    if not isinstance(baud, int) or isinstance(baud, bool) or not 300 <= baud <= 4_000_000:
        problems.add("serial.baudrate", "an integer baud rate 300..4000000", baud)
        baud = 115200
    conn = raw.get("connection_id", 1)
    if not isinstance(conn, int) or isinstance(conn, bool) or not 0 <= conn <= 0xFFFF:
        problems.add("serial.connection_id", "an integer 0..65535", conn)
        conn = 1
    version = raw.get("telegram_version", 1)
    if not isinstance(version, int) or isinstance(version, bool) or version not in (1, 2):
        problems.add("serial.telegram_version", "1 or 2", version)
        version = 1
    return SerialConfig(port, baud, conn, version)


def _zenoh(raw: Any, problems: _Problems, base: Path | None) -> ZenohConfig:
    if not isinstance(raw, dict):
        problems.add("zenoh", "a table", raw)
        return ZenohConfig()
    problems.unknown("zenoh.", raw, {"mode", "listen", "connect", "config"})
    mode = raw.get("mode", "peer")
    if mode not in ("peer", "client"):
        problems.add("zenoh.mode", "'peer' or 'client'", mode)
        mode = "peer"
    lists: dict[str, tuple[str, ...]] = {}
    for key, default in (("listen", DEFAULT_LISTEN), ("connect", ())):
        value = raw.get(key, list(default))
        ok = isinstance(value, list) and all(isinstance(v, str) and "/" in v for v in value)
        if not ok:
            problems.add(f"zenoh.{key}", "a list of endpoints like 'tcp/127.0.0.1:7447'", value)
            value = list(default)
        lists[key] = tuple(value)
    conf: Path | None = None
    if "config" in raw:
        c = raw["config"]
        own = sorted(k for k in ("mode", "listen", "connect") if k in raw)
        if own:
            problems.add(
                "zenoh.config",
                "no zenoh." + "/".join(own) + " beside it (the JSON5 "
                "file is used as written: put them in the file)",
                f"zenoh.config and zenoh.{', zenoh.'.join(own)}",
            )
        if not isinstance(c, str) or not c:
            problems.add("zenoh.config", "a path to a Zenoh JSON5 file", c)
        else:
            conf = _resolve(c, base)
            why = zenoh_file_problem(conf)
            if why is not None:
                problems.add("zenoh.config", why, str(conf))
    return ZenohConfig(str(mode), lists["listen"], lists["connect"], conf)


def zenoh_file_problem(path: Path) -> str | None:
    """Why ``path`` is not a Zenoh JSON5 config file Zenoh accepts, or None."""
    if not path.is_file():
        return "an existing Zenoh JSON5 file"
    import zenoh

    from skelfuse.credentials import zenoh_keys_problem

    try:
        conf = zenoh.Config.from_file(str(path))
    except Exception as e:  # zenoh raises its own ZError with the key and the reason
        return f"a Zenoh JSON5 file Zenoh accepts ({str(e)[:300]})"
    why = zenoh_keys_problem(conf, path)
    return None if why is None else f"private keys only their owner reads ({why})"


def with_zenoh_file(cfg: CellConfig, path: Path) -> CellConfig:
    """``--zenoh-config FILE``: this process's Zenoh session from FILE, as written (the
    cell config's ``[zenoh]`` is not used): how a tool uses its own identity."""
    why = zenoh_file_problem(path)
    if why is not None:
        raise ConfigError(str(path), [f"--zenoh-config: expected {why}"])
    return replace(cfg, zenoh=ZenohConfig(config=path))


def _daemon(raw: Any, problems: _Problems) -> DaemonConfig:
    if not isinstance(raw, dict):
        problems.add("daemon", "a table", raw)
        return DaemonConfig()
    problems.unknown(
        "daemon.",
        raw,
        {
            "heartbeat_ms",
            "status_interval_s",
            "start_timeout_s",
            "max_clock_offset_ms",
            "node",
            "cpu_wakeup_latency_us",
        },
    )
    hb = raw.get("heartbeat_ms", 50)
    if not isinstance(hb, int) or isinstance(hb, bool) or not 5 <= hb <= 1000:
        problems.add("daemon.heartbeat_ms", "an integer 5..1000", hb)
        hb = 50
    si = raw.get("status_interval_s", 1.0)
    if not _is_number(si) or si <= 0:
        problems.add("daemon.status_interval_s", "a positive number of seconds", si)
        si = 1.0
    st = raw.get("start_timeout_s", 10.0)
    if not _is_number(st) or st <= 0:
        problems.add("daemon.start_timeout_s", "a positive number of seconds", st)
        st = 10.0
    mo = raw.get("max_clock_offset_ms", 10.0)
    if not _is_number(mo) or mo <= 0:
        problems.add("daemon.max_clock_offset_ms", "a positive number of milliseconds", mo)
        mo = 10.0
    node = raw.get("node", "")
    if not isinstance(node, str) or "/" in node or "*" in node:
        problems.add("daemon.node", "a node name without '/' or '*'", node)
        node = ""
    wake = raw.get("cpu_wakeup_latency_us", 0)
    if wake is False:
        wake = None
    elif not isinstance(wake, int) or isinstance(wake, bool) or not 0 <= wake <= 100_000:
        problems.add(
            "daemon.cpu_wakeup_latency_us", "an integer 0..100000 (microseconds) or false", wake
        )
        wake = 0
    return DaemonConfig(hb, float(si), float(st), float(mo), node, wake)


def _bounds(raw: Any, problems: _Problems) -> Bounds:
    if raw is None:
        return Bounds()
    if not isinstance(raw, dict) or set(raw) != {"min", "max"}:
        problems.add("cell.bounds", "{min = [x, y, z], max = [x, y, z]} (m)", raw)
        return Bounds()
    lo, hi = raw["min"], raw["max"]
    ok = all(
        isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v) for v in (lo, hi)
    )
    if not ok or any(h <= m for m, h in zip(lo, hi, strict=True)):
        problems.add("cell.bounds", "min and max as [x, y, z] with max above min", raw)
        return Bounds()
    return Bounds(
        (float(lo[0]), float(lo[1]), float(lo[2])), (float(hi[0]), float(hi[1]), float(hi[2]))
    )


def _check_inside(
    bounds: Bounds, cams: list[CameraConfig], safety: SafetyConfig, problems: _Problems
) -> None:
    """Cameras, zones and static robot points must lie inside ``[cell] bounds``."""
    where = bounds.describe()
    for c in cams:
        if bounds.outside(c.to_world[:3, 3][None]).any():
            problems.add(
                f"cameras ({c.name}).to_world",
                f"a position {where}",
                c.to_world[:3, 3].round(3).tolist(),
            )
    for z in safety.zones:
        corners = zone_corners(z.shape)
        if bounds.outside(corners).any():
            problems.add(f"zones ({z.name}, set {z.set})", f"a zone {where}", z.name)
    pts = np.asarray(safety.robot.points, dtype=np.float64).reshape(-1, 3)
    for i in np.flatnonzero(bounds.outside(pts)):
        problems.add(f"robot.points[{i}]", f"a point {where}", pts[i].tolist())


def parse_config(data: dict[str, Any], source: str, path: Path | None = None) -> CellConfig:
    """Validate a parsed TOML document; raises :class:`ConfigError` listing every problem."""
    problems = _Problems()
    problems.unknown("", data, _TOP_KEYS)
    cell = data.get("cell", {})
    name = "cell"
    bounds = Bounds()
    if not isinstance(cell, dict):
        problems.add("cell", "a table", cell)
    else:
        problems.unknown("cell.", cell, _CELL_KEYS)
        name = cell.get("name", "cell")
        if not isinstance(name, str) or not name or "/" in name or "*" in name:
            problems.add("cell.name", "a non-empty string without '/' or '*'", name)
        bounds = _bounds(cell.get("bounds"), problems)
    raw_cams = data.get("cameras")
    cams: list[CameraConfig] = []
    if not isinstance(raw_cams, list) or not raw_cams:
        problems.add("cameras", "at least one [[cameras]] table", raw_cams)
    else:
        base_dir = path.parent if path is not None else None
        for i, t in enumerate(raw_cams):
            c = _camera(i, t, problems, base_dir)
            if c is not None:
                cams.append(c)
        names = [c.name for c in cams]
        for n in sorted({n for n in names if names.count(n) > 1}):
            problems.add("cameras", "unique camera names", n)
    fusion = _fusion(data.get("fusion", {}), problems)
    sim = data.get("sim", {})
    if not isinstance(sim, dict):
        problems.add("sim", "a table", sim)
        sim = {}
    else:
        problems.unknown("sim.", sim, _SIM_KEYS)
        people = sim.get("people", 1)
        if not (isinstance(people, int) and not isinstance(people, bool)) or not (
            1 <= people <= MAX_SIM_PEOPLE
        ):
            problems.add("sim.people", f"a whole number 1..{MAX_SIM_PEOPLE}", people)
    base = path.parent if path is not None else None
    serial_cfg = _serial(data.get("serial", {}), problems, base)
    daemon_cfg = _daemon(data.get("daemon", {}), problems)
    zenoh_cfg = _zenoh(data.get("zenoh", {}), problems, base)
    safety_cfg = parse_safety(data, problems, base)
    _check_inside(bounds, cams, safety_cfg, problems)
    if problems.items:
        raise ConfigError(source, problems.items)
    return CellConfig(
        str(name),
        tuple(cams),
        fusion,
        path,
        dict(sim),
        serial_cfg,
        daemon_cfg,
        zenoh_cfg,
        safety_cfg,
        data,
        bounds,
    )


def config_digest(cfg: CellConfig) -> int:
    """Low 16 bits of the CRC-32 of the config's canonical form (sorted-key JSON of the TOML):
    the telegram's ``config_digest``, which a PLC compares with the one it was set up for."""
    if not cfg.raw:
        return 0
    canonical = json.dumps(cfg.raw, sort_keys=True, separators=(",", ":"), default=str)
    return binascii.crc32(canonical.encode()) & 0xFFFF


def load_config(path: Path) -> CellConfig:
    """Read and validate a cell config file."""
    return loads_config(_read(path), str(path), path)


def tool_config(path: Path, zenoh_file: Path | None, ignore: tuple[str, ...] = ()) -> CellConfig:
    """The cell config as a tool that brings its own parts reads it (``camera-node``,
    ``watch``, ``command`` on another box than the fusion box): with ``--zenoh-config`` the
    file's ``[zenoh]`` is replaced and not checked, nor are the ``ignore`` keys (dotted,
    e.g. ``safety.command_secret_file`` when the tool has ``--secret-file``): the files
    they name are the fusion box's, not this box's."""
    skip = (*ignore, "zenoh") if zenoh_file is not None else ignore
    cfg = loads_config(_read(path), str(path), path, skip)
    return cfg if zenoh_file is None else with_zenoh_file(cfg, zenoh_file)


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(str(path), [f"cannot read the file: {e}"]) from None


def loads_config(
    text: str, source: str, path: Path | None = None, ignore: tuple[str, ...] = ()
) -> CellConfig:
    """Validate the TOML text of a cell config (less the dotted ``ignore`` keys); raises
    :class:`ConfigError`."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(source, [f"not valid TOML: {e}"]) from None
    except RecursionError:
        raise ConfigError(source, ["not valid TOML: nested too deeply"]) from None
    except ValueError as e:  # an integer of over 4300 digits: Python refuses to convert it
        raise ConfigError(source, [f"not valid TOML: {str(e)[:200]}"]) from None
    for dotted in ignore:
        *tables, key = dotted.split(".")
        table: Any = data
        for t in tables:
            table = table.get(t, {}) if isinstance(table, dict) else {}
        if isinstance(table, dict):
            table.pop(key, None)
    return parse_config(data, source, path)
