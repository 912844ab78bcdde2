"""``skelfuse run``: the loop, and the parts it owns.

The loop owns all state. Camera threads only hand observations over (bounded queues), Zenoh
threads only control messages (:mod:`~skelfuse.service.control`); each turn of the loop
(:meth:`Daemon.step`) takes them in capture order through the safety chain, sends a
telegram after every fused frame and a heartbeat at least every ``[daemon] heartbeat_ms``,
publishes skeletons, zones, camera frames and status (:mod:`~skelfuse.service.network`,
:mod:`~skelfuse.service.status`), talks to systemd, reloads on SIGHUP by a plan
(:mod:`~skelfuse.service.reload`) and on SIGTERM sends a last UNKNOWN telegram and exits
within 2 s. Every timer runs on the injected monotonic clock, so tests step it.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from skelfuse import __version__
from skelfuse.config import CellConfig, config_digest, with_zenoh_file
from skelfuse.errors import ConfigError, FatalError
from skelfuse.logs import setup_logging
from skelfuse.monitoring import CameraState, percentiles_ms
from skelfuse.observation import Observation
from skelfuse.outputs.serial_link import SerialLink
from skelfuse.outputs.telegram import Telegram, telegram_of
from skelfuse.safety.chain import SafetyChain, Verdict
from skelfuse.safety.states import SafetyState
from skelfuse.service import control
from skelfuse.service import reload as reload_plan
from skelfuse.service.clocks import Every, SteadyWall
from skelfuse.service.control import ControlInbox
from skelfuse.service.cpu import WakeupLatency
from skelfuse.service.loop import install_signals, replay_done, take_frames
from skelfuse.service.network import Network
from skelfuse.service.recorder import Recorder
from skelfuse.service.status import (
    CameraWatch,
    RateMeter,
    camera_entries,
    readiness,
    status_line,
    status_message,
)
from skelfuse.service.systemd import Notifier
from skelfuse.sources.composite import AS_RECORDED, CompositeSource, Playback, open_sources

log = logging.getLogger("skelfuse")


class Daemon:
    """``skelfuse run``: one instance per process (or per test, on injected clocks)."""

    def __init__(
        self,
        cfg: CellConfig,
        record: Path | None = None,
        playback: Playback = AS_RECORDED,
        status_out: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] | None = None,
        zenoh_file: Path | None = None,
        notifier: Notifier | None = None,
    ) -> None:
        self._zenoh_file = zenoh_file
        """``--zenoh-config``: replaces the config's ``[zenoh]``, reloads included."""
        self.cfg = cfg if zenoh_file is None else with_zenoh_file(cfg, zenoh_file)
        self._zenoh_bytes = reload_plan.zenoh_file_bytes(self.cfg)
        self._clock = clock
        self._wall = wall if wall is not None else SteadyWall(mono=clock)
        self.playback = playback
        """Simulator and replay knobs, handed to the sources (``--speed``, ``--sim-fault``,
        ``--exit-at-end``)."""
        self._wakeup = threading.Event()
        self._stop = threading.Event()
        self._reload = threading.Event()
        self.inbox = ControlInbox(self._wakeup)
        self.chain = SafetyChain(self.cfg)
        self.net = Network(clock, inbox=self.inbox)
        self.net.open(self.cfg)
        self.net.remote_cameras(self.cfg)
        self.source: CompositeSource = self._open_sources(self.cfg)
        self.serial = SerialLink(self.cfg.serial.port, self.cfg.serial.baudrate, clock)
        self.notifier = notifier if notifier is not None else Notifier()
        self.cpu = WakeupLatency()
        self.recorder = Recorder(record)
        self._status_out = status_out if status_out is not None else sys.stdout
        self._digest = config_digest(self.cfg)
        self._verdict: Verdict | None = None
        self._command_done = False
        """A command was handled: the status (with ``last_command``) goes out at once."""
        self._watch = CameraWatch()
        self._fused = RateMeter()
        self.reloads = 0
        self.ready = False
        self.on_published: Callable[[float, float], None] | None = None
        """Called with (arrival, monotonic time the Zenoh put returned) (the latency bench)."""
        self.stages: list[tuple[float, float, float, float, float]] | None = None
        """When a list (the latency bench): per fused frame, seconds in the queue, the push
        through the chain, the judgement, the telegram (built and offered) and the Zenoh
        outputs (JSON and puts)."""
        self._started = clock()
        self._heartbeat = Every(self.cfg.daemon.heartbeat_ms / 1000.0)
        self._status_timer = Every(self.cfg.daemon.status_interval_s)
        self._watchdog = Every(self.notifier.watchdog_interval_s)

    @property
    def fuser_frames(self) -> int:
        """Observations fused so far."""
        return self._fused.count

    def _open_sources(self, cfg: CellConfig) -> CompositeSource:
        return open_sources(cfg, self._wakeup, self.playback, self._wall, self.net.session)

    # --- isolation -------------------------------------------------------------------------
    def _guard(self, handler: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Run one handler; an exception makes every zone UNKNOWN for the hold time (the
        chain's ``internal error: HANDLER``) and the loop goes on."""
        try:
            return fn(*args)
        except Exception as e:
            self.chain.failed(handler, self._clock(), e)
            return None

    # --- network ---------------------------------------------------------------------------
    def _retry_zenoh(self) -> None:
        """The loop's Zenoh timer: reopen a session that failed or closed; the zenoh cameras
        need the new one."""
        if self.net.due() and self.net.open(self.cfg) and self.net.remote:
            self._restart_sources(self.cfg)

    def _restart_sources(self, cfg: CellConfig) -> None:
        self.source.stop()
        self._use_sources(self._open_sources(cfg))

    def _use_sources(self, source: CompositeSource) -> None:
        """Start ``source`` in place of the stopped one; its cameras' states and drop counts
        start afresh (new drops are logged again)."""
        self.source, self._watch = source, CameraWatch()
        self.source.start()

    def _handle_inbox(self) -> None:
        """Zone set switches, resets and robot states, in arrival order, each isolated."""
        items, flooded = self.inbox.take()
        control.flood_refused(self.chain, flooded)
        for kind, payload in items:
            done = self._guard(
                f"control {kind}", control.apply, self.chain, kind, payload, self._wall()
            )
            self._command_done = self._command_done or bool(done)

    # --- reload ----------------------------------------------------------------------------
    def request_stop(self, *_: Any) -> None:
        self._stop.set()
        self._wakeup.set()

    def request_reload(self, *_: Any) -> None:
        self._reload.set()
        self._wakeup.set()

    def reload(self) -> bool:
        """SIGHUP: re-read the config file; an invalid one is logged and the running one
        stays. What is rebuilt is :func:`~skelfuse.service.reload.plan`'s; the safety memory
        is the chain's and survives; a reload that would drop a latched zone is refused. The
        telegram's config digest follows at once."""
        path = self.cfg.path
        if path is None:
            log.warning("SIGHUP: this config was not read from a file; nothing to reload")
            return False
        try:
            new = reload_plan.read_new(path, self._zenoh_file)
        except (ConfigError, FatalError) as e:
            log.error("SIGHUP: %s; the running config stays (digest %04x)", e, self._digest)
            return False
        old, new_bytes = self.cfg, reload_plan.zenoh_file_bytes(new)
        p = reload_plan.plan(old, new, self._zenoh_bytes, new_bytes)
        if p.nothing:
            log.info("SIGHUP: %s unchanged", path)
            return True
        refused = self.chain.judge.reconfigured(new.safety)
        if isinstance(refused, str):
            log.error(
                "SIGHUP refused: %s; the running config stays (digest %04x)", refused, self._digest
            )
            self.chain.refuse("reload", "refused", refused)
            return False
        if p.sources and not self._rebuild_sources(old, new, p.zenoh):
            return False
        why = self.chain.reconfigure(new, restart_fusion=p.sources)
        assert why is None, why  # checked above, before anything changed
        self.cfg, self._zenoh_bytes, self._verdict = new, new_bytes, None
        self.net.remote_cameras(new)
        self._heartbeat.period_s = new.daemon.heartbeat_ms / 1000.0
        self._status_timer.period_s = new.daemon.status_interval_s
        self.cpu.hold(new.daemon.cpu_wakeup_latency_us)
        if p.serial:
            self.serial.stop(last=self._telegram(self._last_verdict(), SafetyState.UNKNOWN))
            self.serial = SerialLink(new.serial.port, new.serial.baudrate, self._clock)
            self._announce_pty()
            self.serial.start()
        digest = config_digest(new)
        log.info(
            "SIGHUP: config reloaded from %s (digest %04x -> %04x; changed: %s)",
            path,
            self._digest,
            digest,
            ", ".join(p.changed),
        )
        self._digest = digest
        self.reloads += 1
        return True

    def _rebuild_sources(self, old: CellConfig, new: CellConfig, reopen: bool) -> bool:
        """Stop the sources (and the session when ``reopen``) and start them for ``new``;
        on a failure the old ones come back and False."""
        self.source.stop()
        if reopen:  # a zenoh source holds the session
            self.net.close()
            self.net.open(new)
        try:
            source = self._open_sources(new)
        except FatalError as e:  # e.g. an OAK camera this build cannot run
            log.error("SIGHUP: %s; the running config stays (digest %04x)", e, self._digest)
            if reopen:
                self.net.close()
                self.net.open(old)
            self._restart_sources(old)
            return False
        self._use_sources(source)
        return True

    # --- one telegram ------------------------------------------------------------------
    def _judge(self) -> Verdict:
        """Assess and judge this instant afresh (advances the zone flags' clock)."""
        err = repr(self.source.error) if self.source.error is not None else None
        self._verdict = self.chain.verdict(
            self._wall(), self._clock(), self.source.link_states(), err, self.source.doubts()
        )
        return self._verdict

    def _telegram(self, verdict: Verdict, state: SafetyState | None = None) -> Telegram:
        """A telegram computed afresh (the serial link stamps its sequence number)."""
        return telegram_of(
            verdict.assessment,
            verdict.report,
            self.cfg.serial.connection_id,
            self._clock(),
            self._digest,
            state,
            self.cfg.serial.telegram_version,
        )

    def _last_verdict(self) -> Verdict:
        return self._verdict if self._verdict is not None else self._judge()

    def _send_heartbeat(self) -> bool:
        self.serial.offer(self._telegram(self._judge()))
        return True

    # --- the loop ----------------------------------------------------------------------
    def _announce_pty(self) -> None:
        if self.serial.reader_path is not None:
            print(
                f"telegram on pseudo-terminal: {self.serial.reader_path}",
                file=self._status_out,
                flush=True,
            )

    def start(self, sources: bool = True) -> None:
        """Open the line and start the sources (``run`` does; a test that hands frames over
        itself starts the line only)."""
        self._announce_pty()
        self.cpu.hold(self.cfg.daemon.cpu_wakeup_latency_us)
        self.serial.start()
        if sources:
            self.source.start()
        self._started = self._clock()
        self._fused.rate(self._started)  # the first status's rate counts from here

    def run(self) -> int:
        if threading.current_thread() is threading.main_thread():
            install_signals(self.request_stop, self.request_reload)
        self.start()
        while not self._stop.is_set():
            now = self._clock()
            self._wakeup.wait(min(self._heartbeat.left(now), 0.05))
            self._wakeup.clear()
            if not self.step():
                break
        return self._shutdown()

    def step(self) -> bool:
        """One turn of the loop at the clock's now: control messages, a pending reload,
        every frame queued, the heartbeat, the watchdog, Zenoh's retry, readiness and the
        status. False when a replay has ended (``--exit-at-end``)."""
        self._handle_inbox()
        if self._reload.is_set():
            self._reload.clear()
            self._guard("heartbeat", self._send_heartbeat)  # the newest state before it
            with self.serial.busy():  # UNKNOWN every 50 ms while parts restart
                self._guard("reload", self.reload)
            self._heartbeat.reset()  # a fresh telegram right after
        if self._fuse_arrived():
            self._heartbeat.last = self._clock()
        now = self._clock()
        heartbeat_due = self._heartbeat.due(now)  # heartbeat: assessed afresh
        if heartbeat_due and self._guard("heartbeat", self._send_heartbeat) is None:
            self._guard("heartbeat", self._send_heartbeat)  # the error is now in it
        if self._watchdog.due(now):
            self.notifier.notify("WATCHDOG=1")  # the loop runs: that is progress
        if self.net.session is None or self.net.state != "open":
            self._guard("zenoh", self._retry_zenoh)
        if not self.ready:
            self.ready = bool(self._guard("readiness", self._maybe_ready, now))
        changed = self._watch.changed(self._states())
        if self._status_timer.due(now) or changed or self._command_done:
            self._status_timer.last = now
            self._command_done = False
            self._guard("status", self._status, now)
        return not replay_done(self.source, self.playback.exit_at_end)

    def _fuse_arrived(self) -> bool:
        """Fuse everything queued, a telegram and a skeleton after each; True if any."""
        return self.handle_arrivals(take_frames(self.source))

    def handle_arrivals(self, items: list[tuple[float, Observation]]) -> bool:
        """Frames that arrived (monotonic arrival time, observation), in capture order
        (``take_frames``): each through the chain, then a telegram, a skeleton and the
        zones; True if any."""
        sent = False
        for arrived, obs in items:
            sent = bool(self._guard("fusion", self._arrival, arrived, obs)) or sent
        return sent

    def _arrival(self, arrived: float, obs: Observation) -> bool:
        clock = self._clock
        t_queue = clock()
        arrived_wall = self._wall() - (t_queue - arrived)
        frame = self.chain.observe(obs, self._wall(), arrived_wall)
        self._fused.count += 1
        self.recorder.write(obs)
        t_push = clock()
        verdict = self._judge()
        t_judge = clock()
        self.serial.offer(self._telegram(verdict), tag=arrived)
        t_telegram = clock()
        if self.net.publisher is not None:
            wall = self._wall()
            persons = self.chain.persons(wall) if frame is not None else ()
            self._guard("zenoh output", self.net.publish_fused, frame, persons, obs, verdict, wall)
            if self.on_published is not None:
                self.on_published(arrived, time.monotonic())
        t_out = clock()
        self.chain.monitor.processing.append(t_out - arrived)
        if self.stages is not None:
            self.stages.append(
                (
                    t_queue - arrived,
                    t_push - t_queue,
                    t_judge - t_push,
                    t_telegram - t_judge,
                    t_out - t_telegram,
                )
            )
        return True

    # --- readiness and status ------------------------------------------------------------
    def _states(self) -> dict[str, CameraState]:
        return self.chain.monitor.states(self._wall(), self.source.link_states())

    def _maybe_ready(self, now: float) -> bool:
        """READY=1 once cameras stream, Zenoh is open and the line is open (or timed out)."""
        timed_out = now - self._started > self.cfg.daemon.start_timeout_s
        said = readiness(
            self._states(),
            self.serial.state,
            self.net.state,
            self.net.publisher is not None,
            timed_out,
        )
        if said is None:
            return False
        self.notifier.notify(f"READY=1\nSTATUS={said}")
        log.info("ready%s", said.removeprefix("started"))
        return True

    def _status(self, now: float) -> None:
        verdict = self._last_verdict()
        uptime = now - self._started
        states = self._watch.states or self._states()
        line = status_line(
            uptime,
            self._fused.rate(now),
            verdict,
            states,
            self.serial.state,
            self.serial.sent,
            sum(self.chain.refused.values()),
            self.chain.persons(self._wall()),
            self.source.note,
        )
        self.notifier.notify(f"STATUS={line}")
        self._watch.drops({n: q.dropped for n, q in self.source.queues.items()})
        if self.net.publisher is not None:
            self.net.publisher.publish_status(self.status_message(uptime, verdict, states))
        out = self._status_out
        out.write("\r" + line[:160].ljust(160) if out.isatty() else line + "\n")
        out.flush()

    def status_message(
        self, uptime: float, verdict: Verdict, states: dict[str, CameraState]
    ) -> dict[str, Any]:
        """The ``skelfuse.status/1`` payload (``docs/schemas/status.json``)."""
        chain = self.chain
        cameras = camera_entries(
            states,
            chain.monitor.summary(self._wall()),
            {n: q.dropped for n, q in self.source.queues.items()},
            self.source.doubts(),
        )
        last = chain.last_command
        return status_message(
            self._wall(),
            uptime,
            self._digest,
            verdict,
            serial=self.serial.state,
            telegrams=self.serial.sent,
            processing_ms=percentiles_ms(chain.monitor.processing),
            cameras=cameras,
            source=self.source.describe(),
            reloads=self.reloads,
            zenoh=self.net.state,
            record=self.recorder.state,
            cpu_wakeup_latency=self.cpu.state,
            refused=chain.refused_by_source(),
            internal_errors=dict(chain.errors),
            last_command=None if last is None else last.to_dict(),
        )

    # --- shutdown --------------------------------------------------------------------------
    def _shutdown(self) -> int:
        self.notifier.notify("STOPPING=1")
        with contextlib.ExitStack() as parts:  # each closed even if one before it fails
            parts.callback(self.recorder.close)
            parts.callback(self.cpu.release)
            parts.callback(self.net.close)
            parts.callback(self.source.stop)
            try:
                last = self._telegram(self._last_verdict(), SafetyState.UNKNOWN)  # doubt: last
            except Exception as e:  # the last telegram must go out even so
                log.error("last telegram: %s", e)
                last = None
            self.serial.stop(last=last)
        if self._status_out.isatty():
            self._status_out.write("\n")
        self.notifier.close()
        return 0


def run_daemon(
    cfg: CellConfig,
    record: Path | None,
    playback: Playback,
    zenoh_file: Path | None = None,
) -> int:
    """``skelfuse run``."""
    where = setup_logging()
    log.info("skelfuse %s starting (%s, logging to %s)", __version__, cfg.path, where)
    return Daemon(cfg, record, playback, zenoh_file=zenoh_file).run()
