"""The daemon loop: sources -> fusion -> assessment -> telegram (and, later, Zenoh).

The loop owns all state. Camera threads only hand observations over (bounded queues); the
loop drains them, fuses each, sends a telegram after every fused frame and a heartbeat at
least every ``[daemon] heartbeat_ms``, talks to systemd (READY, WATCHDOG, STATUS,
STOPPING) and on SIGTERM sends a last UNKNOWN telegram and exits within 2 s.
"""

from __future__ import annotations

import binascii
import faulthandler
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from skelfuse import __version__
from skelfuse.config import CellConfig
from skelfuse.errors import FatalError
from skelfuse.fusion.fuser import EXTRAPOLATED, Fuser
from skelfuse.observation import FusedFrame, Observation, observation_to_json
from skelfuse.outputs.serial_link import SerialLink
from skelfuse.outputs.telegram import SafetyState, Telegram, pack_zone_states
from skelfuse.outputs.zenoh_publisher import ZenohPublisher
from skelfuse.safety.assessment import Assessment, assess
from skelfuse.skeleton import Joint
from skelfuse.sources import CameraSource
from skelfuse.sources.replay import ReplaySource
from skelfuse.sources.sim import SimSource

log = logging.getLogger("skelfuse")


class Notifier:
    """sd_notify(3): datagrams to ``$NOTIFY_SOCKET``, the protocol systemd.daemon.notify speaks.

    Without ``NOTIFY_SOCKET`` (not under systemd) every call is a no-op returning False.
    """

    def __init__(self, env: dict[str, str] | None = None) -> None:
        env = dict(os.environ) if env is None else env
        path = env.get("NOTIFY_SOCKET", "")
        self.address = "\0" + path[1:] if path.startswith("@") else path
        self._sock: socket.socket | None = None
        if self.address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        mine = pid is None or pid == str(os.getpid())
        self.watchdog_interval_s = int(usec) / 2e6 if usec and usec.isdigit() and mine else 1.0
        self._failed = False

    def notify(self, message: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto(message.encode(), self.address)
            self._failed = False
            return True
        except OSError as e:
            if not self._failed:  # logged once per change
                log.warning("NOTIFY_SOCKET %s: %s", self.address, e)
            self._failed = True
            return False


def config_digest(cfg: CellConfig) -> int:
    """Low 16 bits of the CRC-32 of the config's canonical form (sorted-key JSON of the TOML)."""
    if cfg.path is None:
        return 0
    data = tomllib.loads(cfg.path.read_text())
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return binascii.crc32(canonical.encode()) & 0xFFFF


def make_source(
    cfg: CellConfig,
    wakeup: threading.Event,
    speed: float,
    wall: Callable[[], float],
    stall: dict[str, float] | None,
) -> CameraSource:
    """The cameras' source; exit 2 (FatalError) for kinds this version cannot run yet."""
    kinds = {c.source for c in cfg.cameras}
    if kinds == {"sim"}:
        return SimSource(cfg, wakeup, speed, wall, stall)
    if kinds == {"replay"}:
        return ReplaySource(cfg, wakeup, speed, wall)
    which = ", ".join(f"cameras[{i}].source = {c.source!r}" for i, c in enumerate(cfg.cameras))
    raise FatalError(
        f"{which}: this version runs all cameras from 'sim' or all from 'replay'; "
        "the 'oak' and 'zenoh' sources are not available yet"
    )


class Daemon:
    """``skelfuse run``: one instance per process."""

    def __init__(
        self,
        cfg: CellConfig,
        record: Path | None = None,
        speed: float = 1.0,
        status_out: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        stall: dict[str, float] | None = None,
        exit_at_end: bool = False,
    ) -> None:
        self.cfg = cfg
        self._clock, self._wall = clock, wall
        self._wakeup = threading.Event()
        self._stop = threading.Event()
        self.source: CameraSource = make_source(cfg, self._wakeup, speed, wall, stall)
        self.exit_at_end = exit_at_end
        self.fuser = Fuser(cfg.camera_models(), cfg.fusion)
        self.serial = SerialLink(cfg.serial.port, cfg.serial.baudrate, clock)
        self.zenoh: ZenohPublisher | None = None
        self.notifier = Notifier()
        self._record: IO[str] | None = record.open("w") if record is not None else None
        self._status_out = status_out if status_out is not None else sys.stdout
        self._digest = config_digest(cfg)
        self._last_t = {c.name: -np.inf for c in cfg.cameras}
        self._frame: FusedFrame | None = None
        self._error: str | None = None
        self.telegrams = 0
        self.fuser_frames = 0
        self.on_published: Callable[[float, float], None] | None = None
        """Called with (arrival, monotonic time the Zenoh put returned) (the latency bench)."""
        self._frames_at_status = 0

    def request_stop(self, *_: Any) -> None:
        self._stop.set()
        self._wakeup.set()

    # --- one telegram ------------------------------------------------------------------
    def _assess(self) -> Assessment:
        f = self._frame
        return assess(
            now=self._wall(),
            camera_last_t=self._last_t,
            staleness_s=self.cfg.fusion.staleness_s,
            fused_valid=bool(f is not None and f.valid),
            calibrated=True,  # every camera of a valid config has a rigid to_world
            extrapolating=bool(f is not None and f.valid and EXTRAPOLATED in f.sources),
            internal_error=self._error or (repr(self.source.error) if self.source.error else None),
        )

    def _telegram(self, a: Assessment, state: SafetyState | None = None) -> Telegram:
        """A telegram computed afresh (the serial link stamps its sequence number)."""
        self.telegrams += 1
        return Telegram(
            connection_id=self.cfg.serial.connection_id,
            sequence=0,
            timestamp_ms=int(self._clock() * 1000.0) & 0xFFFFFFFF,
            data_age_ms=a.data_age_ms,
            state=a.state if state is None else state,
            status=a.status,
            zone_states=pack_zone_states([]),
            cameras_ok=a.cameras_ok,
            cameras_configured=a.cameras_configured,
            config_digest=self._digest,
        )

    # --- the loop ----------------------------------------------------------------------
    def run(self) -> int:
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        if self.serial.reader_path is not None:
            print(f"telegram on pseudo-terminal: {self.serial.reader_path}", file=self._status_out,
                  flush=True)  # fmt: skip
        try:
            self.zenoh = ZenohPublisher(self.cfg.name, self.cfg.zenoh)
        except Exception as e:  # no network output, but fusion and the PLC line go on
            log.error("zenoh session could not be opened: %s", e)
        self.serial.start()
        self.source.start()
        d = self.cfg.daemon
        heartbeat = d.heartbeat_ms / 1000.0
        started = self._clock()
        last_telegram = last_status = last_watchdog = -np.inf
        ready = False
        while not self._stop.is_set():
            now = self._clock()
            self._wakeup.wait(max(0.0, min(heartbeat - (now - last_telegram), 0.05)))
            self._wakeup.clear()
            try:
                for arrived, obs in self._drain():
                    self._frame = self.fuser.push(obs)
                    self.fuser_frames += 1
                    self._last_t[obs.camera] = obs.t
                    if self._record is not None:
                        self._record.write(observation_to_json(obs) + "\n")
                    a = self._assess()
                    self.serial.offer(self._telegram(a), tag=arrived)
                    last_telegram = self._clock()
                    if self.zenoh is not None:
                        age = None if a.data_age_ms == 0xFFFF else a.data_age_ms
                        self.zenoh.publish_skeleton(self._frame, age)
                        if self.on_published is not None:
                            self.on_published(arrived, time.monotonic())
                self._error = None
            except Exception as e:  # an internal error: say UNKNOWN, keep running
                log.exception("fusion loop")
                self._error = f"{type(e).__name__}: {e}"
            now = self._clock()
            if now - last_telegram >= heartbeat:  # heartbeat: assessed afresh
                self.serial.offer(self._telegram(self._assess()))
                last_telegram = now
            if now - last_watchdog >= self.notifier.watchdog_interval_s:
                self.notifier.notify("WATCHDOG=1")  # the loop runs: that is progress
                last_watchdog = now
            if not ready:
                streaming = all(np.isfinite(t) for t in self._last_t.values())
                timed_out = now - started > d.start_timeout_s
                if (streaming and self.serial.state == "open") or timed_out:
                    why = "" if streaming else " (degraded: not every camera streams)"
                    self.notifier.notify(f"READY=1\nSTATUS=started{why}")
                    ready = True
            if now - last_status >= d.status_interval_s:
                self._status(now - started)
                last_status = now
            done = self.exit_at_end and self.source.finished.is_set()
            if done and not any(q.size() for q in self.source.queues.values()):
                break
        return self._shutdown()

    def _drain(self) -> list[tuple[float, Observation]]:
        items = [item for q in self.source.queues.values() for item in q.drain()]
        items.sort(key=lambda item: item[1].t)  # capture order within what arrived together
        return items

    def _status(self, uptime: float) -> None:
        a = self._assess()
        cams = " ".join(f"{n}:{'ok' if n not in a.stale else 'STALE'}" for n in self._last_t)
        err = ""
        f = self._frame
        fused = self.fuser_frames - self._frames_at_status
        self._frames_at_status = self.fuser_frames
        rate = fused / max(self.cfg.daemon.status_interval_s, 1e-9)
        links = ""
        if f is not None and f.valid:
            # one letter per link (Link order): the first letter of its camera, x = extrapolated
            links = "  links " + "".join("x" if s == EXTRAPOLATED else s[:1] for s in f.sources)
        if f is not None and f.valid:
            truth = self.source.truth_near(f.t)
            if truth is not None:
                w = [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
                e = np.linalg.norm(f.joints[w] - truth[w], axis=1) * 100
                err = f"  wrist err (sim) L {e[0]:.1f} R {e[1]:.1f} cm"
        line = (f"up {uptime:6.1f} s  {rate:5.1f} fused/s  state {a.state.name}  {a.reason}  "
                f"cameras {cams}  serial {self.serial.state}  telegrams {self.telegrams}"
                f"{links}{err}")  # fmt: skip
        self.notifier.notify(f"STATUS={line}")
        if self.zenoh is not None:
            self.zenoh.publish_status({
                "uptime_s": round(uptime, 3), "version": __version__,
                "config_digest": self._digest, "state": a.state.name.lower(),
                "reason": a.reason, "serial": self.serial.state,
                "cameras": {
                    n: {"state": "stale" if n in a.stale else "streaming",
                        "frames": q.put_count, "dropped": q.dropped}
                    for n, q in self.source.queues.items()
                },
            })  # fmt: skip
        out = self._status_out
        if out.isatty():
            out.write("\r" + line[:160].ljust(160))
        else:
            out.write(line + "\n")
        out.flush()

    def _shutdown(self) -> int:
        self.notifier.notify("STOPPING=1")
        last = self._telegram(self._assess(), SafetyState.UNKNOWN)  # the PLC sees doubt last
        self.serial.stop(last=last)
        self.source.stop()
        if self.zenoh is not None:
            self.zenoh.close()
        if self._record is not None:
            self._record.close()
        if self._status_out.isatty():
            self._status_out.write("\n")
        return 0


def run_daemon(
    cfg: CellConfig,
    record: Path | None,
    speed: float,
    stall: dict[str, float] | None = None,
    exit_at_end: bool = False,
) -> int:
    """``skelfuse run``."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    faulthandler.enable()  # a watchdog abort leaves stack traces in the log
    return Daemon(cfg, record, speed, stall=stall, exit_at_end=exit_at_end).run()
