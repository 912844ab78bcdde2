"""``skelfuse view``: the cell live in Foxglove, a process of its own beside the daemon.

It subscribes to the cell's Zenoh keys (skeleton, zones, status, camera observations,
robot state) and serves them on Foxglove's WebSocket protocol (``foxglove.sdk.v1``), and
with ``--record`` writes exactly what it serves to an MCAP file. It only reads: it
declares a subscriber and nothing else on the cell's keys, and its server offers no
client publishing, parameters or services. Every message from the network is parsed as
untrusted (size and depth limits, the daemon's own parsers); a message that fails is left
out and counted, and logged on its 1st, 10th and every 100th refusal. Samples wait in a
ring in Zenoh's own (Rust) handler, so a slow view never backs up the daemon's link: when
it overflows the oldest go, and the zones messages' ``seq`` shows how many were missed.
When no zones message came for ``STALE_S``, every zone is drawn grey ("no data") and the
people are taken away: the view never shows a state it has not been told.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, TextIO

import foxglove
import zenoh

from skelfuse.config import CellConfig
from skelfuse.errors import FatalError, InputError
from skelfuse.jsonin import PayloadError, load_json
from skelfuse.logs import worth_logging
from skelfuse.observation import parse_observation
from skelfuse.outputs.telegram import TelegramChecker
from skelfuse.plcmonitor import SerialTelegrams, telegram_to_dict
from skelfuse.safety.robot import parse_robot_state
from skelfuse.service.loop import install_signals
from skelfuse.view.writer import ViewWriter, t_of
from skelfuse.wire import (
    camera_of_observation_key,
    robot_state_key,
    session_config,
    skeleton_key,
    status_key,
    zones_key,
)

STALE_S = 1.0
"""No zones message for this long: the view shows every zone UNKNOWN (grey)."""
INBOX_LIMIT = 4096
"""Samples waiting between Zenoh and the view's loop at most (a flood is never held in
memory: the oldest go)."""
MESSAGE_LIMIT = 1024 * 1024
"""Bytes of one skeleton, zones or status message at most."""
TICK_S = 0.02
MAX_SKEW_S = 5.0
"""A zones message stamped further from this box's clock than this (ahead or behind) is
left out: the view never paints a state from the future or a replay of the past."""


class LiveView:
    """The loop of ``skelfuse view``: inbox -> parse -> :class:`ViewWriter`."""

    def __init__(self, cfg: CellConfig, writer: ViewWriter, err: TextIO) -> None:
        self.cfg, self.writer, self.err = cfg, writer, err
        self.refused: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self.last_zones_at = -math.inf
        self.last_stale_scene = -math.inf
        self.started = time.monotonic()
        self._cameras = [c.name for c in cfg.cameras]
        self.missed = 0
        """Zones messages not seen (gaps in their ``seq``)."""
        self._zones_seq: int | None = None
        cell = cfg.name
        self._skeleton, self._zones = skeleton_key(cell), zones_key(cell)
        self._status, self._robot = status_key(cell), robot_state_key(cell)

    def _refuse(self, key: str, why: str) -> None:
        self.refused[key] += 1
        n = self.refused[key]
        if worth_logging(n):
            self.err.write(f"skelfuse view: {key}: message left out ({n} so far): {why}\n")
            self.err.flush()

    def _object(self, key: str, payload: bytes) -> dict[str, Any] | None:
        try:
            msg = load_json(payload, key, MESSAGE_LIMIT)
        except PayloadError as e:
            self._refuse(key, str(e))
            return None
        if not isinstance(msg, dict):
            self._refuse(key, f"{key}: expected a JSON object, got {type(msg).__name__}")
            return None
        return msg

    def handle(self, key: str, payload: bytes, now: float) -> None:
        """One message of the cell (``now``: this box's monotonic clock)."""
        self.received[key] += 1
        if key == self._skeleton:
            msg = self._object(key, payload)
            if msg is not None:
                persons = msg.get("persons")
                if isinstance(persons, list):
                    self.writer.skeleton(persons)
                else:
                    self._refuse(key, "field 'persons': expected a list")
        elif key == self._zones:
            msg = self._object(key, payload)
            if msg is not None:
                t = t_of(msg)
                if math.isnan(t):
                    self._refuse(key, f"field 't': expected Unix seconds, got {msg.get('t')!r:.40}")
                    return
                skew = t - time.time()
                if abs(skew) > MAX_SKEW_S:
                    self._refuse(
                        key,
                        f"field 't': {skew:+.1f} s off this box's clock (limit {MAX_SKEW_S:g} s)",
                    )
                    return
                seq = msg.get("seq")
                if isinstance(seq, int) and self._zones_seq is not None and seq > self._zones_seq:
                    self.missed += seq - self._zones_seq - 1
                self._zones_seq = seq if isinstance(seq, int) else None
                self.writer.zones(msg, payload)
                self.writer.scene(t)
                self.last_zones_at = now
        elif key == self._status:
            msg = self._object(key, payload)
            if msg is not None:
                self.writer.status(payload, t_of(msg))
        elif key == self._robot:
            if self.cfg.safety.robot.source != "zenoh":
                return  # the daemon judges this cell by its static robot: so is it drawn
            try:
                state = parse_robot_state(payload, key, self.cfg.bounds)
            except ValueError as e:
                self._refuse(key, str(e))
                return
            self.writer.robot_state(state)
        elif camera := camera_of_observation_key(key):
            if camera not in self._cameras:
                return  # a camera this config does not have: nothing to draw it in
            try:
                obs = parse_observation(payload, key, 1, self._cameras)
            except InputError as e:
                self._refuse(key, str(e))
                return
            if obs.camera != camera:
                self._refuse(key, f"field 'camera': expected {camera!r}, got {obs.camera!r}")
                return
            self.writer.observation(obs)
        # other keys (liveliness, nodes' own keys, commands) are not drawn

    def tick(self, subscriber: Any, now: float) -> None:
        """Everything that arrived, then the staleness rule."""
        while (sample := subscriber.try_recv()) is not None:
            self.handle(str(sample.key_expr), sample.payload.to_bytes(), now)
        quiet = now - max(self.last_zones_at, self.started)
        if quiet > STALE_S and now - self.last_stale_scene >= 1.0:
            seen = "never" if math.isinf(self.last_zones_at) else f"for {quiet:.1f} s"
            self.writer.scene(time.time(), note=f"no data: no zones message {seen}")
            self.last_stale_scene = now


def _tap(line: SerialTelegrams, writer: ViewWriter, stop: threading.Event) -> None:
    """The serial tap's thread: every checked telegram onto ``/skelfuse/telegram``."""
    try:
        while not stop.is_set():
            for t in line.poll():
                writer.telegram(telegram_to_dict(t, line.checker.faults))
    finally:
        line.close()


def view(
    cfg: CellConfig,
    host: str = "127.0.0.1",
    port: int = 8765,
    record: Path | None = None,
    plc: str | None = None,
    baudrate: int = 115200,
    seconds: float = 0.0,
    out: TextIO = sys.stdout,
    err: TextIO = sys.stderr,
) -> int:
    """Serve the cell until SIGTERM or SIGINT (or ``seconds``, when above 0)."""
    if record is not None and record.exists():
        raise FatalError(f"--record {record}: exists; a recording is never overwritten")
    context = foxglove.Context()
    writer = ViewWriter(cfg, context, telegram=plc is not None)
    mcap = None
    if record is not None:
        try:
            mcap = foxglove.open_mcap(record, context=context)
        except Exception as e:  # the SDK raises its own error types
            raise FatalError(f"--record {record}: cannot write: {e}") from None
    try:
        # no capabilities: no client publishing, no parameters, no services
        server = foxglove.start_server(
            name=f"skelfuse {cfg.name}", host=host, port=port, context=context
        )
    except Exception as e:
        if mcap is not None:
            mcap.close()
        raise FatalError(f"--host {host} --port {port}: cannot serve: {e}") from None
    stop = threading.Event()
    install_signals(lambda *_: stop.set())  # relayed: a handler must not take the event's lock
    live = LiveView(cfg, writer, err)
    tap: threading.Thread | None = None
    try:
        with zenoh.open(session_config(cfg.zenoh, listen=False)) as session:
            sub = session.declare_subscriber(
                f"skelfuse/{cfg.name}/**", zenoh.handlers.RingChannel(INBOX_LIMIT)
            )
            if plc is not None:
                checker = TelegramChecker()
                line = SerialTelegrams(plc, baudrate, checker, err)
                tap = threading.Thread(target=_tap, args=(line, writer, stop), daemon=True)
                tap.start()
            out.write(
                f"skelfuse view: cell {cfg.name!r} on ws://{host}:{server.port} "
                f"(Foxglove: Open connection, Foxglove WebSocket)"
                + (f"; recording to {record}" if record else "")
                + "\n"
            )
            out.flush()
            writer.scene(time.time(), note="no data yet")
            end = time.monotonic() + seconds if seconds > 0 else math.inf
            while not stop.is_set() and time.monotonic() < end:
                live.tick(sub, time.monotonic())
                stop.wait(TICK_S)
            sub.undeclare()  # type: ignore[no-untyped-call]
    finally:
        stop.set()
        if tap is not None:
            tap.join(timeout=2.0)
        server.stop()
        if mcap is not None:
            mcap.close()
        shown = sum(live.received.values())
        left = sum(live.refused.values())
        err.write(
            f"skelfuse view: {shown} messages received, {left} left out, "
            f"{live.missed} zones messages missed\n"
        )
    return 0
