"""``skelfuse camera-node``: sources only, their observations published over Zenoh.

A cell that outgrows one box spreads its cameras over several: each camera box runs a
camera node (its cameras as ``sim``, ``replay`` or ``oak`` in its own config), the fusion
box names the same cameras with ``source = "zenoh"``. The node publishes every frame on
``skelfuse/<cell>/camera/<name>/observation`` (attachment: the node's name), answers clock
queries on ``skelfuse/<cell>/node/<node>/clock`` so the fusion box can measure the offset
between their clocks, and says how it is doing on ``skelfuse/<cell>/node/<node>/status``
(once a second) and to systemd (READY, WATCHDOG, STATUS, STOPPING).
"""

from __future__ import annotations

import json
import logging
import socket
import sys
import threading
import time
from typing import IO, Any

from skelfuse import __version__
from skelfuse.config import CellConfig
from skelfuse.errors import FatalError
from skelfuse.logs import setup_logging
from skelfuse.monitoring import CameraMonitor
from skelfuse.outputs.zenoh_publisher import ZenohPublisher
from skelfuse.service import Backoff, Every, Notifier, SteadyWall
from skelfuse.service.loop import install_signals, replay_done, take_frames
from skelfuse.sources.composite import AS_RECORDED, Playback, open_sources
from skelfuse.wire import CLOCK_SCHEMA, clock_key, json_encoding, open_session

log = logging.getLogger("skelfuse.node")


class CameraNode:
    """One camera box: its sources, published."""

    def __init__(
        self,
        cfg: CellConfig,
        playback: Playback = AS_RECORDED,
        status_out: IO[str] | None = None,
    ) -> None:
        remote = [c.name for c in cfg.cameras if c.source == "zenoh"]
        if remote:
            raise FatalError(
                f"cameras {', '.join(remote)}: a camera node runs its own cameras "
                "(source 'sim', 'replay' or 'oak'), not 'zenoh' ones"
            )
        self.cfg = cfg
        self.name = cfg.daemon.node or socket.gethostname()
        self._wakeup = threading.Event()
        self._stop = threading.Event()
        self._wall = SteadyWall()
        """Frames and clock replies on one clock that never steps (see SteadyWall)."""
        self.session: Any = None
        self.publisher: ZenohPublisher | None = None
        self._clock_q: Any = None
        self.zenoh_state = "closed"
        self._retry = Backoff()
        self.unpublished = 0
        """Frames that came while no Zenoh session was open (counted, not queued: a live
        camera's old frames are worth nothing to fusion)."""
        self._frame_counts: dict[str, int] = {}
        """Per camera, the ``seq`` of its next frame: from 0 at node start, kept across a
        reopened session (a reset without a gap would look like a second writer)."""
        self._open_zenoh()
        self.source = open_sources(cfg, self._wakeup, playback, self._wall)
        self.monitor = CameraMonitor([c.name for c in cfg.cameras], cfg.fusion.staleness_s)
        self.notifier = Notifier()
        self._out = status_out if status_out is not None else sys.stdout
        self.exit_at_end = playback.exit_at_end
        self.published = 0

    def _open_zenoh(self) -> bool:
        """Open the session, publisher and clock queryable; retried with back-off (0.5 s
        doubling to 10 s) by the loop while it fails (a port taken, no interface yet)."""
        try:
            self.session = open_session(self.cfg.zenoh)
            self.publisher = ZenohPublisher(
                self.cfg.name, self.session, node=self.name, frame_counts=self._frame_counts
            )
            self._clock_q = self.session.declare_queryable(
                clock_key(self.cfg.name, self.name), self._on_clock
            )
        except Exception as e:
            if not self.zenoh_state.startswith("retrying"):
                log.error("zenoh session could not be opened (%s); retrying with back-off", e)
            self._close_zenoh()
            self.zenoh_state = f"retrying ({str(e)[:120]})"
            self._retry.failed(time.monotonic())
            return False
        if self.zenoh_state.startswith("retrying"):
            log.warning("zenoh session open (%d frames came while it was not)", self.unpublished)
        self.zenoh_state = "open"
        self._retry.succeeded()
        return True

    def _close_zenoh(self) -> None:
        for part in (self._clock_q, self.publisher, self.session):
            if part is None:
                continue
            try:
                part.undeclare() if part is self._clock_q else part.close()
            except Exception as e:
                log.debug("zenoh close: %s", e)
        self.session, self.publisher, self._clock_q = None, None, None
        self.zenoh_state = "closed"

    def _on_clock(self, query: Any) -> None:
        """Reply with this node's clock (the fusion box times the round trip)."""
        query.reply(
            clock_key(self.cfg.name, self.name),
            json.dumps({"t": self._wall()}),
            encoding=json_encoding(CLOCK_SCHEMA),
        )

    def request_stop(self, *_: Any) -> None:
        self._stop.set()
        self._wakeup.set()

    def run(self) -> int:
        install_signals(self.request_stop)
        self.source.start()
        self.notifier.notify(f"READY=1\nSTATUS=camera node {self.name} publishing")
        started = time.monotonic()
        watchdog = Every(self.notifier.watchdog_interval_s)
        status = Every(self.cfg.daemon.status_interval_s)
        status.last = started  # the first status after one interval
        while not self._stop.is_set():
            self._wakeup.wait(0.05)
            self._wakeup.clear()
            if self.session is not None and self.session.is_closed():
                log.error("zenoh session lost; reopening")
                self._close_zenoh()
            if self.session is None and self._retry.due(time.monotonic()):
                self._open_zenoh()
            for arrived, obs in take_frames(self.source):
                self.monitor.frame(obs.camera, obs.t, self._wall() - (time.monotonic() - arrived))
                if self.publisher is None:
                    self.unpublished += 1
                    continue
                self.publisher.publish_observation(obs)
                self.published += 1
            now = time.monotonic()
            if watchdog.due(now):
                self.notifier.notify("WATCHDOG=1")
            if status.due(now):
                self._status(now - started)
            if replay_done(self.source, self.exit_at_end):
                break
        self.notifier.notify("STOPPING=1")
        self.source.stop()
        self._close_zenoh()
        return 0

    def _status(self, uptime: float) -> None:
        states = self.monitor.states(self._wall(), self.source.link_states())
        summary = self.monitor.summary(self._wall())
        cams = " ".join(f"{n}:{s}" for n, s in states.items())
        line = (
            f"node {self.name} up {uptime:6.1f} s  published {self.published}  "
            f"zenoh {self.zenoh_state}  cameras {cams}"
        )
        self.notifier.notify(f"STATUS={line}")
        if self.publisher is not None:
            self.publisher.publish_status(
                {
                    "t": round(self._wall(), 6),
                    "node": self.name,
                    "uptime_s": round(uptime, 3),
                    "version": __version__,
                    "published": self.published,
                    "unpublished": self.unpublished,
                    "zenoh": self.zenoh_state,
                    "cameras": {n: {"state": states[n], **summary[n]} for n in states},
                    "source": self.source.describe(),
                }
            )
        self._out.write(line + "\n")
        self._out.flush()


def run_camera_node(cfg: CellConfig, playback: Playback) -> int:
    """``skelfuse camera-node``."""
    setup_logging()
    return CameraNode(cfg, playback).run()
