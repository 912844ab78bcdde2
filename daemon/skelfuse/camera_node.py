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
from skelfuse.service import Every, Notifier, SteadyWall
from skelfuse.service.loop import install_signals, replay_done, take_frames
from skelfuse.service.network import Network
from skelfuse.sources.composite import AS_RECORDED, Playback, open_sources
from skelfuse.wire import CLOCK_SCHEMA, clock_key, json_encoding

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
        self.net = Network(time.monotonic, node=self.name, declare=self._declare_clock)
        self.unpublished = 0
        """Frames that came while no Zenoh session was open (counted, not queued: a live
        camera's old frames are worth nothing to fusion)."""
        self.net.open(cfg)
        self.source = open_sources(cfg, self._wakeup, playback, self._wall)
        self.monitor = CameraMonitor([c.name for c in cfg.cameras], cfg.fusion.staleness_s)
        self.notifier = Notifier()
        self._out = status_out if status_out is not None else sys.stdout
        self.exit_at_end = playback.exit_at_end
        self.published = 0

    def _declare_clock(self, session: Any) -> list[Any]:
        """The clock queryable, declared on every session the node opens."""
        return [session.declare_queryable(clock_key(self.cfg.name, self.name), self._on_clock)]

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
            if self.net.due() and self.net.open(self.cfg) and self.unpublished:
                log.warning("%d frames came while no session was open", self.unpublished)
            for arrived, obs in take_frames(self.source):
                self.monitor.frame(obs.camera, obs.t, self._wall() - (time.monotonic() - arrived))
                if self.net.publisher is None:
                    self.unpublished += 1
                    continue
                self.net.publisher.publish_observation(obs)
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
        self.net.close()
        return 0

    def _status(self, uptime: float) -> None:
        states = self.monitor.states(self._wall(), self.source.link_states())
        summary = self.monitor.summary(self._wall())
        cams = " ".join(f"{n}:{s}" for n, s in states.items())
        line = (
            f"node {self.name} up {uptime:6.1f} s  published {self.published}  "
            f"zenoh {self.net.state}  cameras {cams}"
        )
        self.notifier.notify(f"STATUS={line}")
        if self.net.publisher is not None:
            self.net.publisher.publish_status(
                {
                    "t": round(self._wall(), 6),
                    "node": self.name,
                    "uptime_s": round(uptime, 3),
                    "version": __version__,
                    "published": self.published,
                    "unpublished": self.unpublished,
                    "zenoh": self.net.state,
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
