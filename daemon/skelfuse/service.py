"""The daemon loop: sources -> fusion -> assessment -> telegram and Zenoh.

The loop owns all state. Camera threads only hand observations over (bounded queues); the
loop drains them, fuses each, sends a telegram after every fused frame and a heartbeat at
least every ``[daemon] heartbeat_ms``, publishes skeletons, camera frames and status over
Zenoh, talks to systemd (READY, WATCHDOG, STATUS, STOPPING), reloads its config on SIGHUP
and on SIGTERM sends a last UNKNOWN telegram and exits within 2 s.
"""

from __future__ import annotations

import binascii
import json
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np
from systemd import daemon as systemd_daemon

from skelfuse import __version__
from skelfuse.config import CellConfig, load_config
from skelfuse.errors import ConfigError, FatalError
from skelfuse.fusion.fuser import EXTRAPOLATED, Fuser
from skelfuse.logs import fields, setup_logging
from skelfuse.monitoring import CameraMonitor, percentiles_ms
from skelfuse.observation import FusedFrame, observation_to_json
from skelfuse.outputs.serial_link import SerialLink
from skelfuse.outputs.telegram import (
    NO_VALUE_U16,
    SafetyState,
    StatusBit,
    Telegram,
    pack_zone_states,
)
from skelfuse.outputs.zenoh_publisher import ZenohPublisher
from skelfuse.safety.assessment import Assessment
from skelfuse.safety.judge import SafetyJudge, SafetyReport, fastest_joint_speed, gather_facts
from skelfuse.safety.reset import ResetVerifier, read_secret
from skelfuse.safety.robot import RobotState, parse_robot_state, static_robot
from skelfuse.skeleton import Joint
from skelfuse.sources.composite import CompositeSource, open_sources
from skelfuse.sources.rgb import NOT_A_SAFETY_SOURCE
from skelfuse.wire import open_session, reset_key, robot_state_key, zone_set_key

log = logging.getLogger("skelfuse")


class Notifier:
    """sd_notify(3) through systemd-python (``systemd.daemon.notify``).

    Without ``NOTIFY_SOCKET`` (not under systemd) every call is a no-op returning False; a
    socket that fails is logged once per change, never raised into the loop.
    """

    def __init__(self, env: dict[str, str] | None = None) -> None:
        env = dict(os.environ) if env is None else env
        self.enabled = bool(env.get("NOTIFY_SOCKET"))
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        mine = pid is None or pid == str(os.getpid())
        self.watchdog_interval_s = int(usec) / 2e6 if usec and usec.isdigit() and mine else 1.0
        self._failed = False

    def notify(self, message: str) -> bool:
        if not self.enabled:
            return False
        try:
            ok = bool(systemd_daemon.notify(message))
            self._failed = False
            return ok
        except OSError as e:
            if not self._failed:  # logged once per change
                log.warning("NOTIFY_SOCKET: %s", e)
            self._failed = True
            return False


def config_digest(cfg: CellConfig) -> int:
    """Low 16 bits of the CRC-32 of the config's canonical form (sorted-key JSON of the TOML)."""
    if not cfg.raw:
        return 0
    canonical = json.dumps(cfg.raw, sort_keys=True, separators=(",", ":"), default=str)
    return binascii.crc32(canonical.encode()) & 0xFFFF


def _changed(old: CellConfig, new: CellConfig, *sections: str) -> bool:
    return any(old.raw.get(k) != new.raw.get(k) for k in sections)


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
        self._speed, self._stall = speed, stall
        self._wakeup = threading.Event()
        self._stop = threading.Event()
        self._reload = threading.Event()
        self.exit_at_end = exit_at_end
        self.session: Any = None
        self.zenoh: ZenohPublisher | None = None
        self._subscribers: list[Any] = []
        self._robot_errors = 0
        self._derive(cfg)
        self._open_zenoh()
        self.source: CompositeSource = open_sources(cfg, self._wakeup, speed, wall, stall,
                                                    self.session)  # fmt: skip
        self.fuser = Fuser(cfg.camera_models(), cfg.fusion)
        self.monitor = self._monitor(cfg)
        self.serial = SerialLink(cfg.serial.port, cfg.serial.baudrate, clock)
        self.notifier = Notifier()
        self._record: IO[str] | None = record.open("w") if record is not None else None
        self._status_out = status_out if status_out is not None else sys.stdout
        self._digest = config_digest(cfg)
        self._frame: FusedFrame | None = None
        self.judge = SafetyJudge(cfg.safety)
        self._verdict: tuple[Assessment, SafetyReport] | None = None
        self._resets = self._reset_verifier(cfg)
        self._inbox: deque[tuple[str, str]] = deque(maxlen=1000)
        """Control messages from Zenoh's threads (zone set, reset, robot state), handled
        by the loop, which owns all state."""
        self._robot: RobotState | None = None
        self._prev_fused: tuple[float, Any] | None = None
        self._human_speed = 0.0
        self._error: str | None = None
        self._camera_states: dict[str, str] = {}
        self._dropped_seen: dict[str, int] = {}
        self.telegrams = 0
        self.fuser_frames = 0
        self.reloads = 0
        self.on_published: Callable[[float, float], None] | None = None
        """Called with (arrival, monotonic time the Zenoh put returned) (the latency bench)."""
        self._frames_at_status = 0
        self._started = clock()

    def _derive(self, cfg: CellConfig) -> None:
        """What the loop needs of the config on every frame, worked out once per config."""
        self._remote = {c.name for c in cfg.cameras if c.source == "zenoh"}
        """Cameras whose node publishes their frames (not published again here)."""
        rgb_only = any(c.source in ("video", "frames") for c in cfg.cameras)
        self._cannot_vouch = NOT_A_SAFETY_SOURCE if rgb_only else None

    @staticmethod
    def _monitor(cfg: CellConfig) -> CameraMonitor:
        return CameraMonitor([c.name for c in cfg.cameras], cfg.fusion.staleness_s,
                             min_depth_valid=cfg.safety.min_depth_valid)  # fmt: skip

    # --- parts that a reload may replace ----------------------------------------------------
    def _open_zenoh(self, cfg: CellConfig | None = None) -> None:
        """Open the session and publishers; on failure fusion and the PLC line go on."""
        cfg = cfg or self.cfg
        try:
            self.session = open_session(cfg.zenoh)
            self.zenoh = ZenohPublisher(cfg.name, self.session)
            self._subscribers = [
                self.session.declare_subscriber(key, self._on_control(kind))
                for kind, key in (("zone-set", zone_set_key(cfg.name)),
                                  ("reset", reset_key(cfg.name)),
                                  ("robot", robot_state_key(cfg.name)))
            ]  # fmt: skip
        except Exception as e:
            log.error("zenoh session could not be opened (%s): no network output", e)
            self.session, self.zenoh = None, None

    def _on_control(self, kind: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:  # Zenoh's thread: hand over only
            try:
                self._inbox.append((kind, sample.payload.to_string()))
            except UnicodeDecodeError:
                self._inbox.append((kind, "\ufffd"))  # refused (not UTF-8) in the loop
            self._wakeup.set()

        return on_sample

    @staticmethod
    def _reset_verifier(cfg: CellConfig) -> ResetVerifier:
        path = cfg.safety.reset_secret_file
        if path is None:
            return ResetVerifier(None)
        try:
            return ResetVerifier(read_secret(path))
        except (OSError, ValueError) as e:
            raise FatalError(f"safety.reset_secret_file: {e}") from e

    def _handle_inbox(self) -> None:
        """Zone set switches, resets and robot states, in arrival order."""
        while self._inbox:
            kind, text = self._inbox.popleft()
            if kind == "zone-set":
                why = self.judge.set_zone_set(text.strip())
                if why is None:
                    log.warning("zone set is now %r (switched over Zenoh)", text.strip(),
                                extra=fields(zone_set=text.strip()))  # fmt: skip
                else:
                    log.error("zone set switch refused: %s", why)
            elif kind == "reset":
                zone, why = self._resets.check(text, self._wall())
                if why is None:
                    why = self.judge.reset(zone)
                if why is None:
                    log.warning("zone %s: operator reset accepted (the daemon's latch only)",
                                zone, extra=fields(zone=zone))  # fmt: skip
                else:
                    log.error("reset of zone %r refused: %s", zone, why, extra=fields(zone=zone))
            elif kind == "robot":
                try:
                    self._robot = parse_robot_state(text, "robot state")
                    self._robot_errors = 0
                except ValueError as e:
                    self._robot_errors += 1
                    log.warning("%s (%d so far)", e, self._robot_errors)

    def _close_zenoh(self) -> None:
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except Exception as e:
                log.debug("zenoh undeclare: %s", e)
        self._subscribers = []
        if self.zenoh is not None:
            self.zenoh.close()
        if self.session is not None:
            try:
                self.session.close()
            except Exception as e:
                log.debug("zenoh close: %s", e)
        self.session, self.zenoh = None, None

    def request_stop(self, *_: Any) -> None:
        self._stop.set()
        self._wakeup.set()

    def request_reload(self, *_: Any) -> None:
        self._reload.set()
        self._wakeup.set()

    def reload(self) -> bool:
        """SIGHUP: re-read the config file; an invalid one is logged and the running one stays.

        Only what changed is rebuilt. New cameras or fusion settings restart the sources
        and the fuser (the cameras must stream again before the outputs can vouch: UNKNOWN
        meanwhile); a new port or baud rate reopens the serial line; a new ``[zenoh]`` or
        cell name reopens the session. The telegram's config digest follows at once.
        """
        path = self.cfg.path
        if path is None:
            log.warning("SIGHUP: this config was not read from a file; nothing to reload")
            return False
        try:
            new = load_config(path)
            resets = self._reset_verifier(new)
        except (ConfigError, FatalError) as e:
            log.error("SIGHUP: %s; the running config stays (digest %04x)", e, self._digest)
            return False
        old = self.cfg
        changed = [
            k for k in sorted(set(old.raw) | set(new.raw)) if old.raw.get(k) != new.raw.get(k)
        ]
        if not changed:
            log.info("SIGHUP: %s unchanged", path)
            return True
        restart = _changed(old, new, "cameras", "fusion", "sim", "cell", "zenoh", "daemon")
        if restart:
            self.source.stop()
            if _changed(old, new, "zenoh", "cell"):  # a zenoh source holds the session
                self._close_zenoh()
                self._open_zenoh(new)
            try:
                source = open_sources(new, self._wakeup, self._speed, self._wall, self._stall,
                                      self.session)  # fmt: skip
            except FatalError as e:  # e.g. an OAK camera this build cannot run
                log.error("SIGHUP: %s; the running config stays (digest %04x)", e, self._digest)
                if _changed(old, new, "zenoh", "cell"):
                    self._close_zenoh()
                    self._open_zenoh(old)
                self.source = open_sources(old, self._wakeup, self._speed, self._wall,
                                           self._stall, self.session)  # fmt: skip
                self.source.start()
                return False
            self.source = source
            self.fuser = Fuser(new.camera_models(), new.fusion)
            self.monitor = self._monitor(new)
            self._frame = None
            self._camera_states = {}
            self.source.start()
        self.cfg = new
        self._derive(new)
        if restart or _changed(old, new, "zones", "safety", "robot"):
            self._resets = resets
            self.judge = SafetyJudge(new.safety)
            self._verdict = None
        if (old.serial.port, old.serial.baudrate) != (new.serial.port, new.serial.baudrate):
            self.serial.stop(last=self._telegram(self._last_verdict(), SafetyState.UNKNOWN))
            self.serial = SerialLink(new.serial.port, new.serial.baudrate, self._clock)
            if self.serial.reader_path is not None:
                print(f"telegram on pseudo-terminal: {self.serial.reader_path}",
                      file=self._status_out, flush=True)  # fmt: skip
            self.serial.start()
        digest = config_digest(new)
        log.info("SIGHUP: config reloaded from %s (digest %04x -> %04x; changed: %s)", path,
                 self._digest, digest, ", ".join(changed))  # fmt: skip
        self._digest = digest
        self.reloads += 1
        return True

    # --- one telegram ------------------------------------------------------------------
    def _judge(self) -> tuple[Assessment, SafetyReport]:
        """Assess and judge this instant afresh (advances the zone flags' clock)."""
        now = self._wall()
        robot = self.cfg.safety.robot
        err = self._error or (repr(self.source.error) if self.source.error is not None else None)
        facts = gather_facts(
            now, self.fuser, self._frame, self.monitor.last_t(self.source.link_states()),
            self.cfg.fusion.staleness_s,
            static_robot(robot, now) if robot.source == "static" else self._robot,
            self._human_speed, err, self.monitor.crowded(now),
            self._cannot_vouch,
        )  # fmt: skip
        self._verdict = (facts.assessment, self.judge.judge(facts))
        return self._verdict

    def _telegram(
        self, verdict: tuple[Assessment, SafetyReport], state: SafetyState | None = None
    ) -> Telegram:
        """A telegram computed afresh (the serial link stamps its sequence number)."""
        a, r = verdict
        self.telegrams += 1
        status = a.status
        if r.latched:
            status |= StatusBit.LATCHED
        if r.fail_safe:
            status |= StatusBit.FAIL_SAFE

        def mm(m: float | None) -> int:
            return NO_VALUE_U16 if m is None else min(int(m * 1000.0), NO_VALUE_U16 - 1)

        return Telegram(
            connection_id=self.cfg.serial.connection_id,
            sequence=0,
            timestamp_ms=int(self._clock() * 1000.0) & 0xFFFFFFFF,
            data_age_ms=a.data_age_ms,
            state=r.state if state is None else state,
            status=status,
            zone_states=pack_zone_states([s for _, s, _ in r.zones]),
            min_separation_mm=mm(r.separation_m),
            required_separation_mm=mm(r.required_m),
            cameras_ok=a.cameras_ok,
            cameras_configured=a.cameras_configured,
            zone_set=r.zone_set_index,
            config_digest=self._digest,
        )

    def _last_verdict(self) -> tuple[Assessment, SafetyReport]:
        return self._verdict if self._verdict is not None else self._judge()

    # --- the loop ----------------------------------------------------------------------
    def run(self) -> int:
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        signal.signal(signal.SIGHUP, self.request_reload)
        if self.serial.reader_path is not None:
            print(f"telegram on pseudo-terminal: {self.serial.reader_path}", file=self._status_out,
                  flush=True)  # fmt: skip
        self.serial.start()
        self.source.start()
        self._started = self._clock()
        last_telegram = last_status = last_watchdog = -np.inf
        ready = False
        while not self._stop.is_set():
            d = self.cfg.daemon
            heartbeat = d.heartbeat_ms / 1000.0
            now = self._clock()
            self._wakeup.wait(max(0.0, min(heartbeat - (now - last_telegram), 0.05)))
            self._wakeup.clear()
            self._handle_inbox()
            if self._reload.is_set():
                self._reload.clear()
                try:
                    self.reload()
                except Exception:  # a reload must never take the daemon down
                    log.exception("SIGHUP reload")
            try:
                if self._fuse_arrived():
                    last_telegram = self._clock()
                self._error = None
            except Exception as e:  # an internal error: say UNKNOWN, keep running
                log.exception("fusion loop")
                self._error = f"{type(e).__name__}: {e}"
            now = self._clock()
            if now - last_telegram >= heartbeat:  # heartbeat: assessed afresh
                self.serial.offer(self._telegram(self._judge()))
                last_telegram = now
            if now - last_watchdog >= self.notifier.watchdog_interval_s:
                self.notifier.notify("WATCHDOG=1")  # the loop runs: that is progress
                last_watchdog = now
            if not ready:
                ready = self._maybe_ready(now)
            if self._cameras_changed() or now - last_status >= d.status_interval_s:
                self._status(now - self._started)
                last_status = now
            done = self.exit_at_end and self.source.finished.is_set()
            if done and not any(q.size() for q in self.source.queues.values()):
                break
        return self._shutdown()

    def _fuse_arrived(self) -> bool:
        """Fuse everything queued, a telegram and a skeleton after each; True if any."""
        items = [item for q in self.source.queues.values() for item in q.drain()]
        items.sort(key=lambda item: item[1].t)  # capture order within what arrived together
        for arrived, obs in items:
            self._frame = f = self.fuser.push(obs)
            self.fuser_frames += 1
            if f.valid:
                self._human_speed = fastest_joint_speed(self._prev_fused, f.t, f.joints)
                self._prev_fused = (f.t, f.joints)
            arrived_wall = self._wall() - (time.monotonic() - arrived)
            self.monitor.frame(obs.camera, obs.t, arrived_wall, obs.joints, obs.depth_valid,
                               obs.persons)  # fmt: skip
            if self._record is not None:
                self._record.write(observation_to_json(obs) + "\n")
            verdict = self._judge()
            self.serial.offer(self._telegram(verdict), tag=arrived)
            if self.zenoh is not None:
                a, report = verdict
                age = None if a.data_age_ms == NO_VALUE_U16 else a.data_age_ms
                self.zenoh.publish_skeleton(f, age, report.zone_set)
                self.zenoh.publish_zones(self._wall(), report.to_dict())
                if obs.camera not in self._remote:  # a remote camera's node publishes its own
                    self.zenoh.publish_observation(obs)
                if self.on_published is not None:
                    self.on_published(arrived, time.monotonic())
            self.monitor.processing.append(time.monotonic() - arrived)
        return bool(items)

    def _maybe_ready(self, now: float) -> bool:
        """READY=1 once cameras stream, Zenoh is open and the line is open (or timed out)."""
        states = self.monitor.states(self._wall(), self.source.link_states())
        streaming = all(s == "streaming" for s in states.values())
        parts_ok = self.serial.state == "open" and self.zenoh is not None
        timed_out = now - self._started > self.cfg.daemon.start_timeout_s
        if not ((streaming and parts_ok) or timed_out):
            return False
        missing = [n for n, s in states.items() if s != "streaming"]
        why = []
        if missing:
            why.append("not streaming: " + ", ".join(missing))
        if self.zenoh is None:
            why.append("no Zenoh session")
        if self.serial.state != "open":
            why.append(f"serial {self.serial.state}")
        degraded = f" (degraded: {'; '.join(why)})" if why else ""
        self.notifier.notify(f"READY=1\nSTATUS=started{degraded}")
        log.info("ready%s", degraded)
        return True

    def _cameras_changed(self) -> bool:
        """Log every change of a camera's state; True when one changed (status goes out now)."""
        states = self.monitor.states(self._wall(), self.source.link_states())
        if states == self._camera_states:
            return False
        for n, s in states.items():
            before = self._camera_states.get(n)
            if before is not None and before != s:
                level = logging.INFO if s == "streaming" else logging.WARNING
                log.log(level, "camera %s: %s -> %s", n, before, s, extra=fields(camera=n))
        self._camera_states = states
        return True

    def _status(self, uptime: float) -> None:
        a, report = self._last_verdict()
        states = self._camera_states or self.monitor.states(self._wall())
        cams = " ".join(f"{n}:{s if s != 'streaming' else 'ok'}" for n, s in states.items())
        f = self._frame
        fused = self.fuser_frames - self._frames_at_status
        self._frames_at_status = self.fuser_frames
        rate = fused / max(self.cfg.daemon.status_interval_s, 1e-9)
        links = err = ""
        if f is not None and f.valid:
            # one letter per link (Link order): the first letter of its camera, x = extrapolated
            links = "  links " + "".join("x" if s == EXTRAPOLATED else s[:1] for s in f.sources)
            truth = self.source.truth_near(f.t)
            if truth is not None:
                w = [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
                e = np.linalg.norm(f.joints[w] - truth[w], axis=1) * 100
                err = f"  wrist err (sim) L {e[0]:.1f} R {e[1]:.1f} cm"
        line = (f"up {uptime:6.1f} s  {rate:5.1f} fused/s  state {report.state.name}  "
                f"{report.reason}  "
                f"cameras {cams}  serial {self.serial.state}  telegrams {self.telegrams}"
                f"{links}{err}")  # fmt: skip
        self.notifier.notify(f"STATUS={line}")
        for n, q in self.source.queues.items():
            if q.dropped > self._dropped_seen.get(n, 0):
                log.warning("camera %s: %d frames dropped so far (the fusion loop fell behind)",
                            n, q.dropped, extra=fields(camera=n))  # fmt: skip
                self._dropped_seen[n] = q.dropped
        if self.zenoh is not None:
            self.zenoh.publish_status(self.status_message(uptime, a, report, states))
        out = self._status_out
        if out.isatty():
            out.write("\r" + line[:160].ljust(160))
        else:
            out.write(line + "\n")
        out.flush()

    def status_message(
        self, uptime: float, a: Assessment, report: SafetyReport, states: dict[str, str]
    ) -> dict[str, Any]:
        """The ``skelfuse.status/1`` payload (``docs/schemas/status.json``)."""
        summary = self.monitor.summary(self._wall())
        cameras: dict[str, Any] = {}
        for n, q in self.source.queues.items():
            cameras[n] = {"state": states.get(n, "stale"), "dropped": q.dropped, **summary[n]}
        return {
            "t": round(self._wall(), 6), "uptime_s": round(uptime, 3), "version": __version__,
            "config_digest": self._digest, "state": report.state.name.lower(),
            "reason": report.reason, "zone_set": report.zone_set,
            "latched": list(report.latched),
            "serial": self.serial.state, "telegrams": self.serial.sent,
            "processing_ms": percentiles_ms(self.monitor.processing),
            "cameras": cameras, "source": self.source.describe(), "reloads": self.reloads,
        }  # fmt: skip

    def _shutdown(self) -> int:
        self.notifier.notify("STOPPING=1")
        last = self._telegram(self._last_verdict(), SafetyState.UNKNOWN)  # doubt is the last word
        self.serial.stop(last=last)
        self.source.stop()
        self._close_zenoh()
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
    where = setup_logging()
    log.info("skelfuse %s starting (%s, logging to %s)", __version__, cfg.path, where)
    return Daemon(cfg, record, speed, stall=stall, exit_at_end=exit_at_end).run()
