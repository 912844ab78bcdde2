"""Publishing to the factory network over Zenoh (JSON payloads, schema in the encoding).

Keys (``<cell>`` = ``[cell] name``, spelt in :mod:`skelfuse.wire`):
``skelfuse/<cell>/skeleton`` every fused frame, ``skelfuse/<cell>/camera/<name>/observation``
every camera frame, ``skelfuse/<cell>/status`` once a second and on every change of a
camera's state, a liveliness token ``skelfuse/<cell>/alive``. Schemas in ``docs/schemas/``.
Puts use congestion control DROP, so a slow or absent subscriber never blocks the fusion loop.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import zenoh

from skelfuse import jsonout
from skelfuse.fusion.crowd import FusedPerson, persons_to_list
from skelfuse.observation import FusedFrame, Observation, observation_to_json
from skelfuse.wire import (
    OBSERVATION_SCHEMA,
    SKELETON_SCHEMA,
    STATUS_SCHEMA,
    ZONES_SCHEMA,
    alive_key,
    json_encoding,
    node_key,
    observation_key,
    skeleton_key,
    status_key,
    zones_key,
)

log = logging.getLogger("skelfuse.zenoh")


def skeleton_message(
    frame: FusedFrame,
    persons: Sequence[FusedPerson],
    seq: int,
    data_age_ms: int | None,
    zone_set: str = "",
) -> dict[str, Any]:
    """The ``skelfuse.skeleton/3`` payload after one fused frame: every person followed."""
    return {
        "seq": seq,
        "t": round(frame.t, 6),
        "data_age_ms": data_age_ms,
        "zone_set": zone_set,
        "persons": persons_to_list(persons),
    }


class ZenohPublisher:
    """The publishers of one cell on an open session, and its liveliness token."""

    def __init__(
        self,
        cell: str,
        session: zenoh.Session,
        node: str | None = None,
        frame_counts: dict[str, int] | None = None,
    ) -> None:
        """``node`` (a camera node): observations only, each put carrying the node's name as
        its attachment; status and liveliness under ``skelfuse/<cell>/node/<node>/``."""
        self.cell = cell
        self.session = session
        self._drop = zenoh.CongestionControl.DROP
        self.node = node
        self._attachment = node.encode() if node else None
        self._skeleton: Any = None
        if node is None:
            self._skeleton = session.declare_publisher(
                skeleton_key(cell),
                encoding=json_encoding(SKELETON_SCHEMA),
                congestion_control=self._drop,
                express=True,
            )
        self._status = session.declare_publisher(
            status_key(cell) if node is None else node_key(cell, node, "status"),
            encoding=json_encoding(STATUS_SCHEMA),
            congestion_control=self._drop,
        )
        self._zones: Any = None
        if node is None:
            self._zones = session.declare_publisher(
                zones_key(cell),
                encoding=json_encoding(ZONES_SCHEMA),
                congestion_control=self._drop,
                express=True,
            )
        self._zones_seq = 0
        self._observations: dict[str, Any] = {}
        self.observation_seq: dict[str, int] = {} if frame_counts is None else frame_counts
        """Per camera, frames published by this writer (the ``seq`` of the next one); the
        owner passes its own so that a reopened session goes on counting."""
        alive = alive_key(cell) if node is None else node_key(cell, node, "alive")
        self._token = session.liveliness().declare_token(alive)
        self.seq = 0
        self.errors = 0

    def _put(self, publisher: Any, payload: str | bytes, attachment: bytes | None = None) -> None:
        try:
            publisher.put(payload, attachment=attachment)
        except Exception as e:  # the network must never stop fusion
            if self.errors == 0:
                log.warning("zenoh put failed: %s", e)
            self.errors += 1

    @staticmethod
    def _json(payload: dict[str, Any]) -> bytes:
        return jsonout.dumpb(payload)

    def publish_skeleton(
        self,
        frame: FusedFrame,
        persons: Sequence[FusedPerson],
        data_age_ms: int | None,
        zone_set: str,
    ) -> None:
        if self._skeleton is not None:
            msg = skeleton_message(frame, persons, self.seq, data_age_ms, zone_set)
            self._put(self._skeleton, self._json(msg))
            self.seq += 1

    def publish_zones(self, t: float, body: dict[str, Any]) -> None:
        """The ``skelfuse.zones/2`` message (``docs/schemas/zones.json``)."""
        if self._zones is not None:
            self._put(self._zones, self._json({"seq": self._zones_seq, "t": round(t, 6), **body}))
            self._zones_seq += 1

    def publish_observation(self, obs: Observation) -> None:
        """One camera frame, in the observation format (one JSON line, no newline), with
        ``seq`` counting this writer's frames of the camera from 0 (the receiver tells two
        writers of one camera apart by it)."""
        pub = self._observations.get(obs.camera)
        if pub is None:
            pub = self.session.declare_publisher(
                observation_key(self.cell, obs.camera),
                encoding=json_encoding(OBSERVATION_SCHEMA),
                congestion_control=self._drop,
                express=True,
            )
            self._observations[obs.camera] = pub
        seq = self.observation_seq.get(obs.camera, 0)
        self.observation_seq[obs.camera] = seq + 1
        self._put(pub, observation_to_json(replace(obs, seq=seq)), self._attachment)

    def publish_status(self, status: dict[str, Any]) -> None:
        self._put(self._status, self._json(status))

    def close(self) -> None:
        """Undeclare everything (the session stays open: its owner closes it)."""
        # Any: zenoh's stubs leave undeclare() untyped on every declared entity.
        things: list[Any] = [self._token, self._status, *self._observations.values()]
        things += [p for p in (self._skeleton, self._zones) if p is not None]
        for thing in things:
            try:
                thing.undeclare()
            except Exception as e:
                log.debug("zenoh undeclare: %s", e)
