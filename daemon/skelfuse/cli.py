"""The ``skelfuse`` command: one subcommand per user task, each calling one function.

Exit codes: 0 success, 1 an unexpected internal error, 2 bad input (config, recording,
arguments), 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from skelfuse import __version__
from skelfuse.errors import FatalError, SkelfuseError

if TYPE_CHECKING:
    from skelfuse.sources.composite import Playback

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def _cmd_fuse(a: argparse.Namespace) -> int:
    from skelfuse.config import load_config
    from skelfuse.offline import fuse_file

    cfg = load_config(a.config)
    stats = fuse_file(cfg, a.input, a.out, a.mode, a.mcap)
    print(
        f"fused {stats.lines} observations ({stats.valid} valid) in {stats.seconds:.2f} s: "
        f"{stats.frames_per_second:.0f} frames/s",
        file=sys.stderr,
    )
    return EXIT_OK


def _nodes(items: list[str] | None) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for item in items or []:
        name, eq, cams = item.partition("=")
        if not eq or not name or not cams:
            raise FatalError(f"--node: expected NAME=CAM[,CAM...], got {item!r}")
        out[name] = [c for c in cams.split(",") if c]
    return out


def _cmd_keys(a: argparse.Namespace) -> int:
    from skelfuse import keys

    if a.keys_command == "init":
        written = keys.init(a.cell, a.out, a.listen, a.connect, a.host, _nodes(a.node), a.days)
    elif a.keys_command == "install":
        written = keys.install(a.folder, a.identity, a.to, a.root)
        for path in written:
            print(path)
        to = a.to
        print(
            f"installed identity {a.identity!r}; in the cell config: [zenoh] config = "
            f'"{to / (a.identity + ".json5")}" and [safety] command_secret_file = '
            f'"{to / "command.key"}"; then systemctl daemon-reload',
            file=sys.stderr,
        )
        return EXIT_OK
    else:
        cams = [c for c in (a.cameras or "").split(",") if c]
        written = keys.add(a.ca, a.name, a.role, cams, a.days)
    for path in written:
        print(path)
    print(f"{len(written)} files; keep ca.key offline (it makes more identities)", file=sys.stderr)
    return EXIT_OK


def _cmd_command(a: argparse.Namespace) -> int:
    from skelfuse.command import send
    from skelfuse.config import tool_config

    ignore = ("safety.command_secret_file", "safety.reset_secret_file") if a.secret_file else ()
    cfg = tool_config(a.config, a.zenoh_config, ignore)
    return send(cfg, a.kind, a.name, a.secret_file)


def _cmd_check_config(a: argparse.Namespace) -> int:
    from skelfuse.config import config_digest, load_config

    cfg = load_config(a.file)
    print(f"{a.file}: valid; cell {cfg.name!r}, cameras {', '.join(c.name for c in cfg.cameras)}")
    print(
        f"  config digest 0x{config_digest(cfg):04x} (telegram bytes 26-27); cell bounds "
        f"{list(cfg.bounds.min)}..{list(cfg.bounds.max)} m"
    )
    sf = cfg.safety
    for zset in sf.sets():
        active = " (active at start)" if zset == sf.zone_set else ""
        zones = ", ".join(f"{i}:{z.name} ({z.level})" for i, z in enumerate(sf.zones_of(zset)))
        print(f"  zone set {zset!r}{active}: {zones}")
    if sf.robot.enabled:
        print(f"  separation monitoring: robot from {sf.robot.source}")
    if sf.secret_file is None and (
        len(sf.sets()) > 1 or any(z.restart_interlock for z in sf.zones)
    ):
        print(
            "  warning: no [safety] command_secret_file: zone-set switches and resets are "
            "refused (make one with `skelfuse keys init`, or any 32 random hex characters)",
            file=sys.stderr,
        )
    if sf.zone_set_switch == "unsigned":
        print(
            '  warning: [safety] zone_set_switch = "unsigned": any peer can switch the zone set',
            file=sys.stderr,
        )
    unbound = [c.name for c in cfg.cameras if c.source == "zenoh" and c.node is None]
    if unbound:
        print(
            f"  warning: zenoh cameras {', '.join(unbound)} have no node: frames from any "
            "one writer are taken (set [[cameras]] node)",
            file=sys.stderr,
        )
    return EXIT_OK


def _cmd_sim(a: argparse.Namespace) -> int:
    from skelfuse.simrecord import record

    record(
        a.out,
        a.task,
        a.tracker,
        a.lifting,
        a.touches,
        a.seed,
        a.cameras,
        a.truth,
        a.config,
        a.people,
    )
    return EXIT_OK


def _cmd_calibrate(a: argparse.Namespace) -> int:
    from skelfuse.calibrate import calibrate_recording

    calibrate_recording(a.config, a.input, a.out, a.method, a.reference, a.robot_points)
    return EXIT_OK


def _positive_int(text: str) -> int:
    """An argument that must be a whole number of at least 1."""
    value = int(text) if text.strip().isdigit() else 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of at least 1, got {text!r}")
    return value


def _sim_cameras(text: str) -> int:
    """A number of simulated cameras: 1 to 8 (the simulated cell's mounting spots)."""
    value = int(text) if text.strip().isdigit() else 0
    if not 1 <= value <= 8:
        raise argparse.ArgumentTypeError(f"expected 1 to 8 simulated cameras, got {text!r}")
    return value


def _jobs(a: argparse.Namespace) -> int:
    from skelfuse.bench._report import default_jobs

    return int(a.jobs) if a.jobs is not None else default_jobs()


def _cmd_bench(a: argparse.Namespace) -> int:
    if a.which == "accuracy":
        from skelfuse.bench import accuracy

        mocap = None if a.no_mocap else (a.mocap or accuracy.DEFAULT_MOCAP)
        data = accuracy.run(
            a.out,
            quick=a.quick,
            touches=a.touches,
            cycles=(a.cycles_131, a.cycles_14631),
            mocap=mocap,
            seed=a.seed,
            cameras=a.cameras,
            ablation=a.ablation,
        )
        ok = all(
            r["improved_no_worse_than_paper"]
            for task, per in data["summary"].items()
            if task != "ablation"
            for r in per.values()
        )
        return EXIT_OK if ok or a.quick else EXIT_INTERNAL
    if a.which == "pose":
        from skelfuse.bench import pose

        pose.run(a.out, quick=a.quick)
        return EXIT_OK
    if a.which == "safety":
        from skelfuse.bench import safety

        data = safety.run(
            a.out,
            quick=a.quick,
            seed=a.seed,
            frames=a.frames or 100_000,
            jobs=_jobs(a),
            cameras=a.cameras,
        )
        return EXIT_OK if data["false_clear"] == 0 else EXIT_INTERNAL
    if a.which == "radii":
        from skelfuse.bench import radii

        data = radii.run(a.out, quick=a.quick, seed=a.seed or radii.SEED, jobs=_jobs(a))
        covered = data["coverage_configured"]["all"] >= radii.COVERAGE_GOAL
        return EXIT_OK if covered or a.quick else EXIT_INTERNAL
    if a.which == "soak":
        from skelfuse.bench import soak

        minutes = a.minutes if a.minutes is not None else (0.3 if a.quick else 30.0)
        interval = a.interval_s or (4.0 if a.quick else 60.0)
        data = soak.run(a.out, minutes, interval, reload_every_s=2.0 if a.quick else 10.0)
        return EXIT_OK if data["flat"] or a.quick else EXIT_INTERNAL
    if a.which == "people":
        from skelfuse.bench import people

        people.run(a.out, quick=a.quick, seed=a.seed, jobs=_jobs(a))
        return EXIT_OK
    if a.which == "latency":
        from skelfuse.bench import latency

        latency.run(a.out, frames=a.frames or 10_000, quick=a.quick)
        return EXIT_OK
    from skelfuse.bench import speed

    speed.run(a.out, quick=a.quick)
    return EXIT_OK


def _cmd_watch(a: argparse.Namespace) -> int:
    from skelfuse.config import tool_config
    from skelfuse.watch import watch

    return watch(tool_config(a.config, a.zenoh_config), a.seconds)


def _cmd_view(a: argparse.Namespace) -> int:
    from skelfuse.config import tool_config
    from skelfuse.view.live import view

    cfg = tool_config(a.config, a.zenoh_config)
    if a.layout is not None:
        from skelfuse.view.layout import layout_json

        a.layout.write_text(layout_json(cfg))
        print(f"wrote the Foxglove layout of cell {cfg.name!r} to {a.layout}", file=sys.stderr)
        return EXIT_OK
    return view(cfg, a.host, a.port, a.record, a.plc, a.baudrate, a.seconds)


def _cmd_plc_monitor(a: argparse.Namespace) -> int:
    from skelfuse.plcmonitor import monitor

    return monitor(
        a.port,
        a.baudrate,
        a.connection_id,
        a.watchdog_ms,
        a.max_age_ms,
        a.count,
        zone_set=a.zone_set,
        config_digest=a.config_digest,
    )


def _hex16(text: str) -> int:
    try:
        value = int(text, 16)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 0xHHHH (16-bit hex), got {text!r}") from None
    if not 0 <= value <= 0xFFFF:
        raise argparse.ArgumentTypeError(f"expected 0x0000..0xFFFF, got {text!r}")
    return value


SIM_FAULTS = ("stall", "freeze", "blind")


def _playback(a: argparse.Namespace) -> Playback:
    """``--speed``, ``--sim-stall``, ``--sim-fault`` and ``--exit-at-end``."""
    from skelfuse.sources.composite import Playback

    return Playback(a.speed, _stalls(a.sim_stall, a.sim_fault), a.exit_at_end)


def _stalls(items: list[str] | None, faults: list[str] | None = None) -> dict[str, float]:
    """``--sim-stall CAMERA:SECONDS`` and ``--sim-fault CAMERA:KIND:SECONDS`` as the sim
    source's drill table (``CAMERA`` for a stall, ``CAMERA@KIND`` for the others)."""
    stall: dict[str, float] = {}
    for item in items or []:
        name, _, seconds = item.partition(":")
        try:
            stall[name] = float(seconds)
        except ValueError:
            raise FatalError(f"--sim-stall: expected CAMERA:SECONDS, got {item!r}") from None
    for item in faults or []:
        parts = item.split(":")
        try:
            after_s = float(parts[2]) if len(parts) == 3 else math.nan
        except ValueError:
            after_s = math.nan
        name, kind = (parts[0], parts[1]) if len(parts) == 3 else ("", "")
        if not name or kind not in SIM_FAULTS or not math.isfinite(after_s):
            raise FatalError(
                f"--sim-fault: expected CAMERA:{'|'.join(SIM_FAULTS)}:SECONDS, got {item!r}"
            )
        stall[name if kind == "stall" else f"{name}@{kind}"] = after_s
    return stall


def _cmd_build_models(a: argparse.Namespace) -> int:
    from skelfuse.pose.build import build

    build(a.out, a.photos or None)
    return EXIT_OK


def _cmd_pose(a: argparse.Namespace) -> int:
    from skelfuse.pose.build import models_dir
    from skelfuse.pose.images import run

    models = a.models or models_dir()
    try:
        return run(a.images, models, a.json, a.draw)
    except FileNotFoundError as e:
        raise FatalError(str(e)) from None


def _exit_now(code: int) -> int:
    """Leave a long-running process at once once everything is closed.

    The daemon closes its serial line, sources, Zenoh session and files itself; what is
    left is the interpreter's finalisation, during which native runtimes (Zenoh's
    threads) were seen to abort the process about once in 15 stops ("terminate called
    without an active exception", exit -6), which systemd would record as a failure.
    """
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _cmd_run(a: argparse.Namespace) -> int:
    from skelfuse.config import load_config
    from skelfuse.service import run_daemon

    cfg = load_config(a.config)
    return _exit_now(run_daemon(cfg, a.record, _playback(a), a.zenoh_config))


def _cmd_camera_node(a: argparse.Namespace) -> int:
    from skelfuse.camera_node import run_camera_node
    from skelfuse.config import tool_config

    cfg = tool_config(a.config, a.zenoh_config)
    return _exit_now(run_camera_node(cfg, _playback(a)))


def _zenoh_option(r: argparse.ArgumentParser) -> None:
    r.add_argument(
        "--zenoh-config",
        type=Path,
        metavar="FILE",
        help="a Zenoh JSON5 file for this process's session, used as written "
        "(replaces the cell config's [zenoh]: this tool's own identity)",
    )


def _source_options(r: argparse.ArgumentParser) -> None:
    r.add_argument("--config", type=Path, required=True, help="cell config (TOML)")
    _zenoh_option(r)
    r.add_argument("--speed", type=float, default=1.0, help="sim/replay: playback speed")
    r.add_argument("--exit-at-end", action="store_true", help="replay: exit when it ends")
    r.add_argument(
        "--sim-stall",
        action="append",
        metavar="CAMERA:SECONDS",
        help="sim source: this camera stops delivering after SECONDS (fault drills)",
    )
    r.add_argument(
        "--sim-fault",
        action="append",
        metavar="CAMERA:KIND:SECONDS",
        help="sim source: from SECONDS on this camera stalls, freezes (repeats one frame) "
        "or goes blind (empty depth) (fault drills)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="skelfuse",
        description="Fuse several depth cameras' views of a person into one skeleton.",
    )
    p.add_argument("--version", action="version", version=f"skelfuse {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = sub.add_parser("command", help="the operator's signed zone-set switch or reset")
    c.add_argument("kind", choices=["zone-set", "reset"])
    c.add_argument("name", help="the zone set (zone-set) or the zone (reset)")
    c.add_argument("--config", type=Path, required=True, help="cell config (TOML)")
    c.add_argument("--secret-file", type=Path, help="default: [safety] command_secret_file")
    _zenoh_option(c)
    c.set_defaults(func=_cmd_command)

    k = sub.add_parser("keys", help="a cell's CA, certificates, Zenoh configs and secrets")
    ks = k.add_subparsers(dest="keys_command", required=True, metavar="init|add|install")
    ki = ks.add_parser("init", help="everything a cell needs, in a new folder")
    ki.add_argument("--cell", required=True, help="[cell] name")
    ki.add_argument("--out", type=Path, required=True, help="a new or empty folder")
    ki.add_argument("--listen", default="tls/0.0.0.0:7447", help="the fusion box's endpoint")
    ki.add_argument("--connect", help="where clients dial (default tls/<first IP --host>:PORT)")
    ki.add_argument(
        "--host",
        action="append",
        help="a name or address of the fusion box (SAN; repeat; default localhost and 127.0.0.1)",
    )
    ki.add_argument(
        "--node",
        action="append",
        metavar="NAME=CAM[,CAM...]",
        help="a camera node and its cameras (repeat)",
    )
    ki.add_argument("--days", type=int, default=3650, help="certificate validity (3650)")
    ka = ks.add_parser("add", help="one more identity; fusion.json5's ACL is rewritten")
    ka.add_argument("name")
    ka.add_argument("--ca", type=Path, required=True, help="the folder of keys init")
    ka.add_argument("--role", required=True, choices=["node", "operator", "robot", "viewer"])
    ka.add_argument("--cameras", help="--role node: CAM[,CAM...]")
    ka.add_argument("--days", type=int, default=3650)
    kn = ks.add_parser(
        "install",
        help="one identity's keys onto this box, with the "
        "unit drop-in that hands them over (make install KEYS=DIR)",
    )
    kn.add_argument("folder", type=Path, help="the folder of keys init")
    kn.add_argument("--identity", default="fusion", help="whose keys (default fusion)")
    kn.add_argument(
        "--to",
        type=Path,
        default=Path("/etc/skelfuse/keys"),
        help="where they go (default /etc/skelfuse/keys)",
    )
    kn.add_argument("--root", type=Path, help="a scratch root to install under (DESTDIR)")
    k.set_defaults(func=_cmd_keys)

    r = sub.add_parser("run", help="the daemon: cameras -> fusion -> telegram, until SIGTERM")
    _source_options(r)
    r.add_argument("--record", type=Path, help="write every observation used, in fusion order")
    r.set_defaults(func=_cmd_run)

    n = sub.add_parser("camera-node", help="run cameras only and publish them over Zenoh")
    _source_options(n)
    n.set_defaults(func=_cmd_camera_node)

    f = sub.add_parser("fuse", help="fuse a recording of observations offline")
    f.add_argument("--config", type=Path, required=True, help="cell config (TOML)")
    f.add_argument("--in", dest="input", type=Path, required=True, help="observations (JSONL)")
    f.add_argument("--out", type=Path, help="fused frames (JSONL); default standard output")
    f.add_argument("--mode", choices=["paper", "improved"], help="default: the config's mode")
    f.add_argument(
        "--mcap",
        type=Path,
        metavar="OUT.mcap",
        help="also write the view's channels (scene, cameras, zones, /tf) for Foxglove",
    )
    f.set_defaults(func=_cmd_fuse)

    c = sub.add_parser("check-config", help="validate a cell config and list every problem")
    c.add_argument("file", type=Path)
    c.set_defaults(func=_cmd_check_config)

    s = sub.add_parser("sim", help="record observations and ground truth from the simulated cell")
    s.add_argument("--out", type=Path, required=True, help="observations (JSONL)")
    s.add_argument("--truth", type=Path, help="ground truth per observation (JSONL)")
    s.add_argument("--task", default="static", help="static, dynamic or a BVH file")
    s.add_argument(
        "--tracker", default="mediapipe_2d", choices=["mediapipe_2d", "mediapipe_3d", "openpose"]
    )
    s.add_argument("--lifting", default="improved", choices=["paper", "improved"])
    s.add_argument("--touches", type=int, default=2, help="static task: touches per wrist")
    s.add_argument("--cameras", type=int, default=2, help="number of cameras (1-8)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--people",
        type=int,
        default=1,
        help="1-4: the task's person and passers-by behind them (people-form lines)",
    )
    s.add_argument("--config", type=Path, help="also write the matching cell config here")
    s.set_defaults(func=_cmd_sim)

    k = sub.add_parser("calibrate", help="estimate camera extrinsics from a recording")
    k.add_argument("--config", type=Path, required=True, help="cell config to start from")
    k.add_argument("--in", dest="input", type=Path, required=True, help="observations (JSONL)")
    k.add_argument("--out", type=Path, required=True, help="where to write the updated config")
    k.add_argument("--method", choices=["least-squares", "three-point"], default="least-squares")
    k.add_argument("--reference", help="camera whose to_world is trusted (default: the first)")
    k.add_argument(
        "--robot-points",
        type=Path,
        help="JSON with 'world' and 'camera' (3 robot points each) for the reference camera",
    )
    k.set_defaults(func=_cmd_calibrate)

    b = sub.add_parser(
        "bench", help="benchmarks: accuracy, speed, latency, safety, people, pose, radii, soak"
    )
    b.add_argument(
        "which",
        choices=["accuracy", "speed", "latency", "safety", "people", "pose", "radii", "soak"],
    )
    b.add_argument("--minutes", type=float, help="soak: how long (30)")
    b.add_argument("--interval-s", type=float, help="soak: seconds between samples (60)")
    b.add_argument(
        "--frames",
        type=int,
        help="latency: observations to time (10,000); safety: fused frames at least (100,000)",
    )
    b.add_argument("--out", type=Path, default=Path("bench-results"), help="folder for JSON/PNG")
    b.add_argument("--quick", action="store_true", help="a small smoke run")
    b.add_argument(
        "--touches", type=int, default=5, help="static task: touches per wrist per position"
    )
    b.add_argument("--cycles-131", type=int, default=3, help="dynamic task: 1-3-1 cycles per wrist")
    b.add_argument(
        "--cycles-14631", type=int, default=2, help="dynamic: 1-4-6-3-1 cycles per wrist"
    )
    b.add_argument(
        "--mocap", type=Path, help="folder of BVH clips (default ../shared/data/mocap/cmu)"
    )
    b.add_argument("--no-mocap", action="store_true", help="skip the real-motion clips")
    b.add_argument(
        "--cameras",
        type=_sim_cameras,
        default=2,
        help="accuracy, safety: simulated cameras, 1-8 (2: the two beside the robot; more go "
        "round the cell)",
    )
    b.add_argument(
        "--ablation",
        action="store_true",
        help="accuracy: also score improved with each of its parts taken out",
    )
    b.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the motions' seed (radii: 0 = the calibration motions' own; another draws "
        "the same motions anew, to check that the calibrated scale holds)",
    )
    b.add_argument(
        "--jobs",
        type=_positive_int,
        help="safety, radii, people: worker processes for the scenarios, motions or "
        "simulations (default: this machine's cores; the figures do not depend on it)",
    )
    b.set_defaults(func=_cmd_bench)

    ps = sub.add_parser("pose", help="find the person in image files (BlazePose, onnxruntime)")
    ps.add_argument("images", type=Path, nargs="+")
    ps.add_argument("--json", action="store_true", help="one JSON line per image on stdout")
    ps.add_argument("--draw", type=Path, metavar="OUT.png", help="write the skeleton over it")
    ps.add_argument("--models", type=Path, help="folder of the ONNX files (default models/build)")
    ps.set_defaults(func=_cmd_pose)

    bm = sub.add_parser("build-models", help="build the BlazePose ONNX files (make models)")
    bm.add_argument("--out", type=Path, help="folder for the ONNX files (default models/build)")
    bm.add_argument("--photos", type=Path, nargs="*", help="real photos for the TFLite check")
    bm.set_defaults(func=_cmd_build_models)

    w = sub.add_parser("watch", help="show a cell's Zenoh messages live with their rates")
    w.add_argument("--config", type=Path, default=Path("config/skelfuse.toml"))
    w.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0 = never)")
    _zenoh_option(w)
    w.set_defaults(func=_cmd_watch)

    v = sub.add_parser(
        "view", help="serve the cell live to Foxglove (3D scene, zones, status), record MCAP"
    )
    v.add_argument("--config", type=Path, default=Path("config/skelfuse.toml"))
    _zenoh_option(v)
    v.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback)")
    v.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free one)")
    v.add_argument("--record", type=Path, metavar="OUT.mcap", help="also record what is served")
    v.add_argument("--plc", metavar="PORT", help="a spare tap of the telegram's serial line")
    v.add_argument("--baudrate", type=int, default=115200, help="of --plc")
    v.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0 = never)")
    v.add_argument(
        "--layout", type=Path, metavar="OUT.json", help="write this cell's Foxglove layout, exit"
    )
    v.set_defaults(func=_cmd_view)

    m = sub.add_parser("plc-monitor", help="receive and check safety telegrams as a PLC would")
    m.add_argument("port", help="serial port path or pyserial URL (e.g. /dev/ttyUSB0)")
    m.add_argument("--baudrate", type=int, default=115200)
    m.add_argument("--connection-id", type=int, help="expected connection id (default: any)")
    m.add_argument("--watchdog-ms", type=int, help="exit 3 when no good telegram comes this long")
    m.add_argument("--max-age-ms", type=int, default=200, help="data older than this is a fault")
    m.add_argument("--count", type=int, help="stop after this many good telegrams")
    m.add_argument("--zone-set", type=int, help="expected zone set index (fault zone_set)")
    m.add_argument(
        "--config-digest", type=_hex16, help="expected config digest, 0xHHHH (fault config_digest)"
    )
    m.set_defaults(func=_cmd_plc_monitor)

    return p


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("DEPTHAI_TELEMETRY", "0")
    os.environ.setdefault("ORT_DISABLE_TELEMETRY", "1")
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
        return code
    except FatalError as e:
        print(f"skelfuse: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except SkelfuseError as e:  # a step of long work failed (a model build): exit 1
        print(f"skelfuse: error: {e}", file=sys.stderr)
        return EXIT_INTERNAL
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
