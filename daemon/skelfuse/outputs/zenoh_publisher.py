"""Publishing to the factory network over Zenoh (JSON payloads, schema in the encoding).

Keys (``<cell>`` = ``[cell] name``): ``skelfuse/<cell>/skeleton`` every fused frame,
``skelfuse/<cell>/status`` once a second, a liveliness token ``skelfuse/<cell>/alive``.
Payloads are JSON with the schema name and version in the encoding
(``application/json;skelfuse.skeleton/1``); schemas in ``docs/schemas/``. Puts use
congestion control DROP, so a slow or absent subscriber never blocks the fusion loop.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import zenoh

from skelfuse.config import ZenohConfig
from skelfuse.observation import FusedFrame, fused_to_dict

log = logging.getLogger("skelfuse.zenoh")

SKELETON_SCHEMA = "skelfuse.skeleton/1"
STATUS_SCHEMA = "skelfuse.status/1"


def session_config(z: ZenohConfig) -> zenoh.Config:
    """The Zenoh config: the JSON5 file if given, then mode, endpoints, scouting off."""
    conf = zenoh.Config.from_file(str(z.config)) if z.config is not None else zenoh.Config()
    conf.insert_json5("mode", json.dumps(z.mode))
    if z.config is None:  # a deliberate file may turn scouting on; by default it is off
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
    if z.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(z.listen)))
    if z.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(z.connect)))
    return conf


def skeleton_message(frame: FusedFrame, seq: int, data_age_ms: int | None) -> dict[str, Any]:
    """The ``skelfuse.skeleton/1`` payload of one fused frame (one person until multi-person)."""
    body = fused_to_dict(frame)
    person = {"id": 0, "valid": body["valid"], "joints": body["joints"], "links": body["links"]}
    return {"seq": seq, "t": body["t"], "data_age_ms": data_age_ms, "persons": [person]}


class ZenohPublisher:
    """One session, its publishers and the liveliness token."""

    def __init__(self, cell: str, z: ZenohConfig) -> None:
        self.cell = cell
        self.session = zenoh.open(session_config(z))
        enc = zenoh.Encoding.APPLICATION_JSON
        drop = zenoh.CongestionControl.DROP
        self._skeleton = self.session.declare_publisher(
            f"skelfuse/{cell}/skeleton", encoding=enc.with_schema(SKELETON_SCHEMA),
            congestion_control=drop, express=True,
        )  # fmt: skip
        self._status = self.session.declare_publisher(
            f"skelfuse/{cell}/status", encoding=enc.with_schema(STATUS_SCHEMA),
            congestion_control=drop,
        )  # fmt: skip
        self._token = self.session.liveliness().declare_token(f"skelfuse/{cell}/alive")
        self.seq = 0
        self.errors = 0

    def _put(self, publisher: Any, payload: dict[str, Any]) -> None:
        try:
            publisher.put(json.dumps(payload, separators=(",", ":")))
        except Exception as e:  # the network must never stop fusion
            if self.errors == 0:
                log.warning("zenoh put failed: %s", e)
            self.errors += 1

    def publish_skeleton(self, frame: FusedFrame, data_age_ms: int | None) -> None:
        self._put(self._skeleton, skeleton_message(frame, self.seq, data_age_ms))
        self.seq += 1

    def publish_status(self, status: dict[str, Any]) -> None:
        self._put(self._status, status)

    def close(self) -> None:
        for thing in (self._token, self._skeleton, self._status):
            try:
                thing.undeclare()  # type: ignore[no-untyped-call]
            except Exception as e:
                log.debug("zenoh undeclare: %s", e)
        self.session.close()  # type: ignore[no-untyped-call]
