"""The daemon loop: sources -> fusion -> assessment -> telegram and Zenoh.

The loop owns all state. Camera threads only hand observations over (bounded queues); the
loop drains them, fuses each, sends a telegram after every fused frame and a heartbeat at
least every ``[daemon] heartbeat_ms``, publishes skeletons, camera frames and status over
Zenoh, talks to systemd (READY, WATCHDOG, STATUS, STOPPING), reloads its config on SIGHUP
and on SIGTERM sends a last UNKNOWN telegram and exits within 2 s.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from skelfuse import __version__
from skelfuse.config import CellConfig, config_digest, load_config, with_zenoh_file
from skelfuse.errors import ConfigError, FatalError
from skelfuse.fusion.fuser import EXTRAPOLATED
from skelfuse.jsonin import CONTROL_LIMIT, quote
from skelfuse.logs import fields, setup_logging
from skelfuse.monitoring import percentiles_ms
from skelfuse.observation import FusedFrame, Observation, observation_to_json
from skelfuse.outputs.serial_link import SerialLink
from skelfuse.outputs.telegram import (
    NO_VALUE_U16,
    SafetyState,
    StatusBit,
    Telegram,
    pack_zone_states,
)
from skelfuse.outputs.zenoh_publisher import ZenohPublisher
from skelfuse.safety.chain import SafetyChain, Verdict, reset_verifier, robot_secret
from skelfuse.skeleton import Joint
from skelfuse.sources.composite import CompositeSource, open_sources
from skelfuse.wire import open_session, reset_key, robot_state_key, zone_set_key

log = logging.getLogger("skelfuse")

INBOX_LIMIT = 256
"""Control messages of one kind waiting for the loop at most; more in one loop turn are a
flood (refused and counted), and never crowd out the other kinds."""
CONTROL_SOURCES = {"zone-set": "zone set", "reset": "reset", "robot": "robot state"}


class Notifier:
    """sd_notify(3), non-blocking: one datagram per message to ``NOTIFY_SOCKET``.

    Written here rather than through systemd-python's ``notify``, which blocks when the
    socket's reader is slow (seen in a test whose reader paused): the fusion loop must never
    wait on it. A message that does not fit is dropped and counted (``dropped``); a socket
    that fails is logged once per change, never raised into the loop. Without
    ``NOTIFY_SOCKET`` (not under systemd) every call is a no-op returning False.
    """

    def __init__(self, env: dict[str, str] | None = None) -> None:
        env = dict(os.environ) if env is None else env
        path = env.get("NOTIFY_SOCKET", "")
        self.enabled = bool(path)
        self._addr = "\0" + path[1:] if path.startswith("@") else path
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        mine = pid is None or pid == str(os.getpid())
        self.watchdog_interval_s = int(usec) / 2e6 if usec and usec.isdigit() and mine else 1.0
        self._failed = False
        self.dropped = 0
        self._sock: socket.socket | None = None

    def notify(self, message: str) -> bool:
        if not self.enabled:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.sendto(message.encode(), socket.MSG_DONTWAIT, self._addr)
            self._failed = False
            return True
        except BlockingIOError:
            self.dropped += 1  # the reader is behind: never wait for it
            return False
        except OSError as e:
            if not self._failed:  # logged once per change
                log.warning("NOTIFY_SOCKET: %s", e)
            self._failed = True
            return False


def _changed(old: CellConfig, new: CellConfig, *sections: str) -> bool:
    return any(old.raw.get(k) != new.raw.get(k) for k in sections)


class SteadyWall:
    """Unix seconds that never step: the wall time at start plus monotonic time since.

    Local sources stamp their frames with it and the loop judges ages by it, so a step of
    the box's wall clock (an NTP correction, an operator's ``date``) neither reorders
    frames nor shortens a hold. Remote nodes' frames keep their own clocks and are judged
    by the clock-offset rule (after a step here they count as stale until the offsets are
    back within ``[daemon] max_clock_offset_ms``, i.e. until a restart; the unit starts
    after ``time-sync.target`` so that boot-time corrections come first).
    """

    def __init__(
        self, wall: Callable[[], float] = time.time, mono: Callable[[], float] = time.monotonic
    ) -> None:
        self._mono = mono
        self._wall0, self._mono0 = wall(), mono()

    def __call__(self) -> float:
        return self._wall0 + (self._mono() - self._mono0)


class Backoff:
    """Retry times of a part that failed: 0.5 s, doubling to 10 s; reset once it works."""

    def __init__(self, first_s: float = 0.5, most_s: float = 10.0) -> None:
        self.first_s, self.most_s = first_s, most_s
        self.delay_s = first_s
        self.next_at = -np.inf

    def due(self, now: float) -> bool:
        return now >= self.next_at

    def failed(self, now: float) -> None:
        self.next_at = now + self.delay_s
        self.delay_s = min(2.0 * self.delay_s, self.most_s)

    def succeeded(self) -> None:
        self.delay_s, self.next_at = self.first_s, -np.inf


class Daemon:
    """``skelfuse run``: one instance per process."""

    def __init__(
        self,
        cfg: CellConfig,
        record: Path | None = None,
        speed: float = 1.0,
        status_out: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] | None = None,
        stall: dict[str, float] | None = None,
        exit_at_end: bool = False,
        zenoh_file: Path | None = None,
    ) -> None:
        self._zenoh_file = zenoh_file
        """``--zenoh-config``: replaces the config's ``[zenoh]``, reloads included."""
        if zenoh_file is not None:
            cfg = with_zenoh_file(cfg, zenoh_file)
        self.cfg = cfg
        self._zenoh_text = _zenoh_text(cfg)
        self._clock = clock
        self._wall = wall if wall is not None else SteadyWall(mono=clock)
        self._speed, self._stall = speed, stall
        self._wakeup = threading.Event()
        self._stop = threading.Event()
        self._reload = threading.Event()
        self.exit_at_end = exit_at_end
        self.session: Any = None
        self.zenoh: ZenohPublisher | None = None
        self._frame_counts: dict[str, int] = {}
        """``seq`` per local camera published (kept across a reopened session)."""
        self.zenoh_state = "closed"
        """``open``, ``retrying (why)`` or ``closed``."""
        self._zenoh_retry = Backoff()
        self._subscribers: list[Any] = []
        self._derive(cfg)
        self.chain = SafetyChain(cfg)
        self._open_zenoh()
        self.source: CompositeSource = open_sources(cfg, self._wakeup, speed, self._wall, stall,
                                                    self.session)  # fmt: skip
        self.serial = SerialLink(cfg.serial.port, cfg.serial.baudrate, clock)
        self.notifier = Notifier()
        self.record_path = record
        self.record_state = "off" if record is None else "on"
        self._record: IO[str] | None = record.open("w") if record is not None else None
        self._status_out = status_out if status_out is not None else sys.stdout
        self._digest = config_digest(cfg)
        self._verdict: Verdict | None = None
        self._inbox: deque[tuple[str, bytes]] = deque()
        """Control messages from Zenoh's threads (zone set, reset, robot state), handled
        by the loop, which owns all state; at most ``INBOX_LIMIT`` wait (more are refused)."""
        self._inbox_lock = threading.Lock()
        self._inbox_count: dict[str, int] = {}
        """Waiting messages per kind: a flood of one kind never pushes out another."""
        self._command_done = False
        """A command was handled: the status (with ``last_command``) goes out at once."""
        self._inbox_refused: dict[str, int] = {}
        self._camera_states: dict[str, str] = {}
        self._dropped_seen: dict[str, int] = {}
        self.telegrams = 0
        self.fuser_frames = 0
        self.reloads = 0
        self.on_published: Callable[[float, float], None] | None = None
        """Called with (arrival, monotonic time the Zenoh put returned) (the latency bench)."""
        self._frames_at_status = 0
        self._status_at = clock()
        self._started = clock()

    def _derive(self, cfg: CellConfig) -> None:
        """What the loop needs of the config on every frame, worked out once per config."""
        self._remote = {c.name for c in cfg.cameras if c.source == "zenoh"}
        """Cameras whose node publishes their frames (not published again here)."""

    # --- isolation -------------------------------------------------------------------------
    def _guard(self, handler: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Run one handler; an exception makes every zone UNKNOWN for the hold time (the
        chain's ``internal error: HANDLER``) and the loop goes on."""
        try:
            return fn(*args)
        except Exception as e:
            self.chain.failed(handler, self._clock(), e)
            return None

    # --- parts that a reload may replace ----------------------------------------------------
    def _open_zenoh(self, cfg: CellConfig | None = None) -> bool:
        """Open the session and publishers; on failure fusion and the PLC line go on and the
        loop retries with back-off (0.5 s doubling to 10 s)."""
        cfg = cfg or self.cfg
        try:
            self.session = open_session(cfg.zenoh)
            self.zenoh = ZenohPublisher(cfg.name, self.session, frame_counts=self._frame_counts)
            self._subscribers = [
                self.session.declare_subscriber(key, self._on_control(kind))
                for kind, key in (("zone-set", zone_set_key(cfg.name)),
                                  ("reset", reset_key(cfg.name)),
                                  ("robot", robot_state_key(cfg.name)))
            ]  # fmt: skip
        except Exception as e:
            why = quote(str(e))
            if not self.zenoh_state.startswith("retrying"):
                log.error("zenoh session could not be opened (%s): no network output; "
                          "retrying with back-off", why)  # fmt: skip
            self._close_zenoh()
            self.zenoh_state = f"retrying ({why[:120]})"
            self._zenoh_retry.failed(self._clock())
            return False
        if self.zenoh_state.startswith("retrying"):
            log.warning("zenoh session open")
        self.zenoh_state = "open"
        self._zenoh_retry.succeeded()
        return True

    def _retry_zenoh(self) -> None:
        """The loop's Zenoh timer: reopen a session that failed or closed."""
        lost = self.session is not None and self.session.is_closed()
        if lost:
            log.error("zenoh session lost; reopening")
            self._close_zenoh()
            self.zenoh_state = "retrying (session closed)"
        if self.session is not None or not self._zenoh_retry.due(self._clock()):
            return
        if self._open_zenoh() and self._remote:  # the zenoh cameras need the new session
            self._restart_sources(self.cfg)

    def _restart_sources(self, cfg: CellConfig) -> None:
        self.source.stop()
        self.source = open_sources(cfg, self._wakeup, self._speed, self._wall, self._stall,
                                   self.session)  # fmt: skip
        self.source.start()

    def _on_control(self, kind: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:  # Zenoh's thread: hand over only
            payload = sample.payload.to_bytes()
            with self._inbox_lock:
                waiting = self._inbox_count.get(kind, 0)
                if waiting >= INBOX_LIMIT:  # a flood of this kind: counted, never queued
                    self._inbox_refused[kind] = self._inbox_refused.get(kind, 0) + 1
                    return
                self._inbox_count[kind] = waiting + 1
                self._inbox.append((kind, payload[: CONTROL_LIMIT + 1]))
            self._wakeup.set()

        return on_sample

    def _handle_inbox(self) -> None:
        """Zone set switches, resets and robot states, in arrival order, each isolated."""
        with self._inbox_lock:
            items = list(self._inbox)
            self._inbox.clear()
            self._inbox_count.clear()
            flooded, self._inbox_refused = self._inbox_refused, {}
        for kind, n in flooded.items():
            self.chain.refused[(CONTROL_SOURCES[kind], "flood")] += n
            log.warning("%s: %d messages refused (more than %d waiting)", CONTROL_SOURCES[kind],
                        n, INBOX_LIMIT)  # fmt: skip
        for kind, payload in items:
            self._guard(f"control {kind}", self._control, kind, payload)

    def _control(self, kind: str, payload: bytes) -> None:
        if kind == "zone-set":
            before = self.chain.judge.zone_set
            out = self.chain.zone_set_message(payload, self._wall())
            if out.accepted and out.name != before:
                log.warning("zone set is now %r (switched over Zenoh)", out.name,
                            extra=fields(zone_set=out.name))  # fmt: skip
            self._command_done = True
        elif kind == "reset":
            out = self.chain.reset_message(payload, self._wall())
            if out.accepted:
                log.warning("zone %s: operator reset accepted (the daemon's latch only)",
                            out.name, extra=fields(zone=out.name))  # fmt: skip
            self._command_done = True
        elif kind == "robot":
            self.chain.robot_message(payload, self._wall())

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
        self.zenoh_state = "closed"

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
        cell name reopens the session. The safety memory (latches, people lost from view)
        is the chain's and survives; a reload that would drop a latched zone is refused.
        The telegram's config digest follows at once.
        """
        path = self.cfg.path
        if path is None:
            log.warning("SIGHUP: this config was not read from a file; nothing to reload")
            return False
        try:
            new = load_config(path)
            if self._zenoh_file is not None:
                new = with_zenoh_file(new, self._zenoh_file)
            reset_verifier(new)
            robot_secret(new)
        except (ConfigError, FatalError) as e:
            log.error("SIGHUP: %s; the running config stays (digest %04x)", e, self._digest)
            return False
        old = self.cfg
        changed = [
            k for k in sorted(set(old.raw) | set(new.raw)) if old.raw.get(k) != new.raw.get(k)
        ]
        zenoh_text = _zenoh_text(new)
        if zenoh_text != self._zenoh_text and "zenoh" not in changed:
            changed.append("zenoh (the JSON5 file)")
        zenoh_changed = _changed(old, new, "zenoh", "cell") or zenoh_text != self._zenoh_text
        if not changed:
            log.info("SIGHUP: %s unchanged", path)
            return True
        refused = self.chain.judge.reconfigured(new.safety)
        if isinstance(refused, str):
            log.error("SIGHUP refused: %s; the running config stays (digest %04x)", refused,
                      self._digest)  # fmt: skip
            self.chain.refuse("reload", "refused", refused)
            return False
        restart = zenoh_changed or _changed(old, new, "cameras", "fusion", "sim", "daemon")
        if restart:
            self.source.stop()
            if zenoh_changed:  # a zenoh source holds the session
                self._close_zenoh()
                self._open_zenoh(new)
            try:
                source = open_sources(new, self._wakeup, self._speed, self._wall, self._stall,
                                      self.session)  # fmt: skip
            except FatalError as e:  # e.g. an OAK camera this build cannot run
                log.error("SIGHUP: %s; the running config stays (digest %04x)", e, self._digest)
                if zenoh_changed:
                    self._close_zenoh()
                    self._open_zenoh(old)
                self._restart_sources(old)
                return False
            self.source = source
            self._camera_states = {}
            self._dropped_seen = {}
            self.source.start()
        why = self.chain.reconfigure(new, restart_fusion=restart)
        assert why is None, why  # checked above, before anything changed
        self.cfg = new
        self._zenoh_text = zenoh_text
        self._derive(new)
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
    def _judge(self) -> Verdict:
        """Assess and judge this instant afresh (advances the zone flags' clock)."""
        err = repr(self.source.error) if self.source.error is not None else None
        self._verdict = self.chain.verdict(self._wall(), self._clock(), self.source.link_states(),
                                           err, self.source.doubts())  # fmt: skip
        return self._verdict

    def _telegram(self, verdict: Verdict, state: SafetyState | None = None) -> Telegram:
        """A telegram computed afresh (the serial link stamps its sequence number)."""
        a, r = verdict.assessment, verdict.report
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

    def _last_verdict(self) -> Verdict:
        return self._verdict if self._verdict is not None else self._judge()

    def _heartbeat(self) -> bool:
        self.serial.offer(self._telegram(self._judge()))
        return True

    # --- the loop ----------------------------------------------------------------------
    def install_signals(self) -> None:
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        signal.signal(signal.SIGHUP, self.request_reload)

    def run(self) -> int:
        if threading.current_thread() is threading.main_thread():
            self.install_signals()
        if self.serial.reader_path is not None:
            print(f"telegram on pseudo-terminal: {self.serial.reader_path}", file=self._status_out,
                  flush=True)  # fmt: skip
        self.serial.start()
        self.source.start()
        self._started = self._clock()
        self._status_at = self._started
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
                self._guard("heartbeat", self._heartbeat)  # the newest state before it
                with self.serial.busy():  # UNKNOWN every 50 ms while parts restart
                    self._guard("reload", self.reload)
                last_telegram = -np.inf  # a fresh telegram right after
            if self._fuse_arrived():
                last_telegram = self._clock()
            now = self._clock()
            if now - last_telegram >= heartbeat:  # heartbeat: assessed afresh
                if self._guard("heartbeat", self._heartbeat) is None:
                    self._guard("heartbeat", self._heartbeat)  # the error is now in it
                last_telegram = now
            if now - last_watchdog >= self.notifier.watchdog_interval_s:
                self.notifier.notify("WATCHDOG=1")  # the loop runs: that is progress
                last_watchdog = now
            if self.session is None or self.zenoh_state != "open":
                self._guard("zenoh", self._retry_zenoh)
            if not ready:
                ready = bool(self._guard("readiness", self._maybe_ready, now))
            due = now - last_status >= d.status_interval_s or self._command_done
            if self._cameras_changed() or due:
                self._command_done = False
                self._guard("status", self._status, now)
                last_status = now
            done = self.exit_at_end and self.source.finished.is_set()
            if done and not any(q.size() for q in self.source.queues.values()):
                break
        return self._shutdown()

    def _fuse_arrived(self) -> bool:
        """Fuse everything queued, a telegram and a skeleton after each; True if any."""
        items = [item for q in self.source.queues.values() for item in q.drain()]
        return self.handle_arrivals(items)

    def handle_arrivals(self, items: list[tuple[float, Observation]]) -> bool:
        """Frames that arrived (monotonic arrival time, observation), in capture order: each
        through the chain, then a telegram, a skeleton and the zones; True if any."""
        items.sort(key=lambda item: item[1].t)  # capture order within what arrived together
        sent = False
        for arrived, obs in items:
            sent = bool(self._guard("fusion", self._arrival, arrived, obs)) or sent
        return sent

    def _arrival(self, arrived: float, obs: Observation) -> bool:
        arrived_wall = self._wall() - (self._clock() - arrived)
        frame = self.chain.observe(obs, self._wall(), arrived_wall)
        self.fuser_frames += 1
        if self._record is not None:
            self._write_record(obs)
        verdict = self._judge()
        self.serial.offer(self._telegram(verdict), tag=arrived)
        if self.zenoh is not None:
            self._guard("zenoh output", self._publish, frame, obs, verdict, arrived)
        self.chain.monitor.processing.append(self._clock() - arrived)
        return True

    def _publish(
        self, frame: FusedFrame | None, obs: Observation, verdict: Verdict, arrived: float
    ) -> None:
        assert self.zenoh is not None
        a, report = verdict.assessment, verdict.report
        if frame is not None:
            age = None if a.data_age_ms == NO_VALUE_U16 else a.data_age_ms
            self.zenoh.publish_skeleton(frame, age, report.zone_set)
        self.zenoh.publish_zones(self._wall(), report.to_dict())
        if frame is not None and obs.camera not in self._remote:  # a node publishes its own
            self.zenoh.publish_observation(obs)
        if self.on_published is not None:
            self.on_published(arrived, time.monotonic())

    def _write_record(self, obs: Observation) -> None:
        """One line of ``--record``; a failed write (disk full) stops recording, not fusion."""
        assert self._record is not None
        try:
            self._record.write(observation_to_json(obs) + "\n")
        except OSError as e:
            log.error("--record %s: %s; recording stopped, fusion goes on", self.record_path, e)
            self.record_state = f"stopped ({e.strerror or e})"
            with contextlib.suppress(OSError):
                self._record.close()
            self._record = None

    def _maybe_ready(self, now: float) -> bool:
        """READY=1 once cameras stream, Zenoh is open and the line is open (or timed out)."""
        states = self.chain.monitor.states(self._wall(), self.source.link_states())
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
            why.append(f"Zenoh {self.zenoh_state}")
        if self.serial.state != "open":
            why.append(f"serial {self.serial.state}")
        degraded = f" (degraded: {'; '.join(why)})" if why else ""
        self.notifier.notify(f"READY=1\nSTATUS=started{degraded}")
        log.info("ready%s", degraded)
        return True

    def _cameras_changed(self) -> bool:
        """Log every change of a camera's state; True when one changed (status goes out now)."""
        states = self.chain.monitor.states(self._wall(), self.source.link_states())
        if states == self._camera_states:
            return False
        for n, s in states.items():
            before = self._camera_states.get(n)
            if before is not None and before != s:
                level = logging.INFO if s == "streaming" else logging.WARNING
                log.log(level, "camera %s: %s -> %s", n, before, s, extra=fields(camera=n))
        self._camera_states = states
        return True

    def _status(self, now: float) -> None:
        verdict = self._last_verdict()
        report = verdict.report
        uptime = now - self._started
        states = self._camera_states or self.chain.monitor.states(self._wall())
        cams = " ".join(f"{n}:{s if s != 'streaming' else 'ok'}" for n, s in states.items())
        f = self.chain.frame
        fused = self.fuser_frames - self._frames_at_status
        self._frames_at_status = self.fuser_frames
        rate = fused / max(now - self._status_at, 1e-3)  # over the real interval
        self._status_at = now
        links = err = ""
        if f is not None and f.valid:
            # one letter per link (Link order): the first letter of its camera, x = extrapolated
            links = "  links " + "".join("x" if s == EXTRAPOLATED else s[:1] for s in f.sources)
            truth = self.source.truth_near(f.t)
            if truth is not None:
                w = [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
                e = np.linalg.norm(f.joints[w] - truth[w], axis=1) * 100
                err = f"  wrist err (sim) L {e[0]:.1f} R {e[1]:.1f} cm"
        refused = sum(self.chain.refused.values())
        line = (f"up {uptime:6.1f} s  {rate:5.1f} fused/s  state {report.state.name}  "
                f"{report.reason}  "
                f"cameras {cams}  serial {self.serial.state}  telegrams {self.serial.sent}"
                f"{f'  refused {refused}' if refused else ''}{links}{err}")  # fmt: skip
        self.notifier.notify(f"STATUS={line}")
        for n, q in self.source.queues.items():
            if q.dropped > self._dropped_seen.get(n, 0):
                log.warning("camera %s: %d frames dropped so far (the fusion loop fell behind)",
                            n, q.dropped, extra=fields(camera=n))  # fmt: skip
                self._dropped_seen[n] = q.dropped
        if self.zenoh is not None:
            self.zenoh.publish_status(self.status_message(uptime, verdict, states))
        out = self._status_out
        if out.isatty():
            out.write("\r" + line[:160].ljust(160))
        else:
            out.write(line + "\n")
        out.flush()

    def status_message(
        self, uptime: float, verdict: Verdict, states: dict[str, str]
    ) -> dict[str, Any]:
        """The ``skelfuse.status/1`` payload (``docs/schemas/status.json``)."""
        report = verdict.report
        summary = self.chain.monitor.summary(self._wall())
        cameras: dict[str, Any] = {}
        doubts = self.source.doubts()
        for n, q in self.source.queues.items():
            cameras[n] = {"state": states.get(n, "stale"), "dropped": q.dropped, **summary[n]}
            if n in doubts:
                cameras[n]["doubt"] = doubts[n]
        return {
            "t": round(self._wall(), 6), "uptime_s": round(uptime, 3), "version": __version__,
            "config_digest": self._digest, "state": report.state.name.lower(),
            "reason": report.reason, "zone_set": report.zone_set,
            "latched": list(report.latched),
            "serial": self.serial.state, "telegrams": self.serial.sent,
            "processing_ms": percentiles_ms(self.chain.monitor.processing),
            "cameras": cameras, "source": self.source.describe(), "reloads": self.reloads,
            "zenoh": self.zenoh_state, "record": self.record_state,
            "refused": self.chain.refused_by_source(),
            "internal_errors": dict(self.chain.errors),
            "last_command": None if self.chain.last_command is None
            else self.chain.last_command.to_dict(),
        }  # fmt: skip

    def _shutdown(self) -> int:
        self.notifier.notify("STOPPING=1")
        try:
            last = self._telegram(self._last_verdict(), SafetyState.UNKNOWN)  # doubt: last word
        except Exception as e:  # the last telegram must go out even so
            log.error("last telegram: %s", e)
            last = None
        self.serial.stop(last=last)
        self.source.stop()
        self._close_zenoh()
        if self._record is not None:
            with contextlib.suppress(OSError):
                self._record.close()
        if self._status_out.isatty():
            self._status_out.write("\n")
        return 0


def _zenoh_text(cfg: CellConfig) -> bytes:
    """The Zenoh JSON5 file's bytes (empty without one): a reload reopens the session
    when they change."""
    if cfg.zenoh.config is None:
        return b""
    try:
        return cfg.zenoh.config.read_bytes()
    except OSError:
        return b""


def run_daemon(
    cfg: CellConfig,
    record: Path | None,
    speed: float,
    stall: dict[str, float] | None = None,
    exit_at_end: bool = False,
    zenoh_file: Path | None = None,
) -> int:
    """``skelfuse run``."""
    where = setup_logging()
    log.info("skelfuse %s starting (%s, logging to %s)", __version__, cfg.path, where)
    return Daemon(cfg, record, speed, stall=stall, exit_at_end=exit_at_end,
                  zenoh_file=zenoh_file).run()  # fmt: skip
