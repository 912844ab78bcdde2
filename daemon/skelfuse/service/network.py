"""A Zenoh session of the daemon or of a camera node: its publisher, what the process
declares on it (the daemon's control subscribers, a node's clock queryable), and reopening
it with back-off when it cannot open or is lost (fusion and the PLC line never wait on it)."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

from skelfuse.config import CellConfig
from skelfuse.fusion.crowd import FusedPerson
from skelfuse.jsonin import quote
from skelfuse.observation import FusedFrame, Observation
from skelfuse.outputs.zenoh_publisher import ZenohPublisher
from skelfuse.safety.chain import Verdict
from skelfuse.safety.states import NO_VALUE_U16
from skelfuse.service.clocks import Backoff
from skelfuse.service.control import ControlInbox, control_keys
from skelfuse.wire import open_session

log = logging.getLogger("skelfuse")


class Network:
    """One Zenoh session at a time; ``state`` is ``open``, ``retrying (why)`` or ``closed``.

    ``inbox``: the daemon's control messages are subscribed into it; ``node``: a camera
    node's name, in its publisher's attachment; ``declare``: more to declare on each session
    opened (returns what to undeclare on close)."""

    def __init__(
        self,
        clock: Callable[[], float],
        inbox: ControlInbox | None = None,
        node: str | None = None,
        declare: Callable[[Any], list[Any]] | None = None,
    ) -> None:
        self._inbox = inbox
        self._node = node
        self._declare = declare
        self._clock = clock
        self.session: Any = None
        self.publisher: ZenohPublisher | None = None
        self.state = "closed"
        self._retry = Backoff()
        self._subscribers: list[Any] = []
        self._frame_counts: dict[str, int] = {}
        """``seq`` per local camera published (kept across a reopened session)."""
        self.remote: frozenset[str] = frozenset()
        """Cameras whose node publishes their frames (not published again here)."""

    def remote_cameras(self, cfg: CellConfig) -> None:
        self.remote = frozenset(c.name for c in cfg.cameras if c.source == "zenoh")

    def open(self, cfg: CellConfig) -> bool:
        """Open the session, the publisher and what is declared on it; False (logged once,
        retried by :meth:`due`) when it cannot."""
        try:
            self.session = open_session(cfg.zenoh)
            self.publisher = ZenohPublisher(
                cfg.name, self.session, node=self._node, frame_counts=self._frame_counts
            )
            inbox = self._inbox
            if inbox is not None:
                self._subscribers = [
                    self.session.declare_subscriber(key, inbox.receiver(kind))
                    for kind, key in control_keys(cfg.name)
                ]
            if self._declare is not None:
                self._subscribers += self._declare(self.session)
        except Exception as e:
            why = quote(str(e))
            if not self.state.startswith("retrying"):
                log.error(
                    "zenoh session could not be opened (%s): no network output; "
                    "retrying with back-off",
                    why,
                )
            self.close()
            self.state = f"retrying ({why[:120]})"
            self._retry.failed(self._clock())
            return False
        if self.state.startswith("retrying"):
            log.warning("zenoh session open")
        self.state = "open"
        self._retry.succeeded()
        return True

    def due(self) -> bool:
        """The loop's Zenoh timer: True when a session should be opened now (none is open,
        or the open one was lost: then it is closed first, logged)."""
        if self.session is not None and self.session.is_closed():
            log.error("zenoh session lost; reopening")
            self.close()
            self.state = "retrying (session closed)"
        return self.session is None and self._retry.due(self._clock())

    def close(self) -> None:
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except Exception as e:
                log.debug("zenoh undeclare: %s", e)
        self._subscribers = []
        if self.publisher is not None:
            self.publisher.close()
        if self.session is not None:
            try:
                self.session.close()
            except Exception as e:
                log.debug("zenoh close: %s", e)
        self.session, self.publisher = None, None
        self.state = "closed"

    def publish_fused(
        self,
        frame: FusedFrame | None,
        persons: Sequence[FusedPerson],
        obs: Observation,
        verdict: Verdict,
        wall: float,
    ) -> None:
        """After one fused frame: the skeleton (when the frame fused), the zones, and the
        camera's frame unless its node published it already."""
        pub = self.publisher
        if pub is None:
            return
        a, report = verdict.assessment, verdict.report
        if frame is not None:
            age = None if a.data_age_ms == NO_VALUE_U16 else a.data_age_ms
            pub.publish_skeleton(frame, persons, age, report.zone_set)
        pub.publish_zones(wall, report.to_dict())
        if frame is not None and obs.camera not in self.remote:
            pub.publish_observation(obs)
