"""The view's channels and what goes on them: one :class:`ViewWriter` per process logs to
a Foxglove context whose sinks are the live server, an MCAP file, or both.

Channels (all created at once, before any data):

- ``/skelfuse/scene`` (``foxglove.SceneUpdate``): people, zones, robot, cameras;
- ``/tf`` (``foxglove.FrameTransforms``): ``world`` -> ``camera/<name>``;
- ``/skelfuse/cameras/<name>`` (``foxglove.SceneUpdate``): that camera's raw joints;
- ``/skelfuse/status``, ``/skelfuse/zones``: the JSON messages as they are, schemas
  attached;
- ``/skelfuse/telegram`` (only with a serial tap): the checked telegram, decoded.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from importlib import resources
from typing import Any

import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import SceneEntity, SceneUpdate

from skelfuse.config import CellConfig
from skelfuse.configcheck import is_number
from skelfuse.observation import Observation
from skelfuse.safety.robot import RobotState, static_robot
from skelfuse.view import scene

SCENE_TOPIC = "/skelfuse/scene"
TF_TOPIC = "/tf"
STATUS_TOPIC = "/skelfuse/status"
ZONES_TOPIC = "/skelfuse/zones"
TELEGRAM_TOPIC = "/skelfuse/telegram"
TF_EVERY_S = 1.0
"""``/tf`` again this often (a client that joins late, a recording opened mid-way)."""


def camera_topic(name: str) -> str:
    return f"/skelfuse/cameras/{name}"


def json_schema(name: str) -> foxglove.Schema:
    """One of the package's JSON schemas (``schemas/<name>.json``), named by its ``$id``."""
    data = (resources.files("skelfuse") / "schemas" / f"{name}.json").read_bytes()
    return foxglove.Schema(name=str(json.loads(data)["$id"]), encoding="jsonschema", data=data)


def _json_channel(topic: str, schema: str, context: foxglove.Context) -> foxglove.Channel:
    return foxglove.Channel(
        topic, schema=json_schema(schema), message_encoding="json", context=context
    )


class ViewWriter:
    """What the cell looks like, logged on the view's channels.

    ``recording_time``: log times are the running maximum of the messages' own ``t``
    (offline, so a replay runs on capture time); otherwise the SDK stamps the moment of
    logging (live). Each entity's timestamp is the ``t`` of the message it comes from.
    """

    def __init__(
        self,
        cfg: CellConfig,
        context: foxglove.Context,
        telegram: bool = False,
        recording_time: bool = False,
    ) -> None:
        self.cfg = cfg
        self.recording_time = recording_time
        self.scene_channel = SceneUpdateChannel(SCENE_TOPIC, context=context)
        self.tf_channel = FrameTransformsChannel(TF_TOPIC, context=context)
        self.camera_channels = {
            c.name: SceneUpdateChannel(camera_topic(c.name), context=context) for c in cfg.cameras
        }
        self.status_channel = _json_channel(STATUS_TOPIC, "status", context)
        self.zones_channel = _json_channel(ZONES_TOPIC, "zones", context)
        self.telegram_channel = (
            _json_channel(TELEGRAM_TOPIC, "telegram", context) if telegram else None
        )
        self.persons: list[Mapping[str, Any]] = []
        self.zones_message: Mapping[str, Any] | None = None
        robot = cfg.safety.robot
        self.robot: RobotState | None = (
            static_robot(robot, 0.0) if robot.source == "static" else None
        )
        self.shown: set[str] = set()
        self.scenes = 0
        self._log_ns = 0
        self._tf_at = -math.inf

    # --- time -----------------------------------------------------------------------------
    def _log_time(self, t: float) -> int | None:
        if not self.recording_time:
            return None
        if math.isfinite(t) and t > 0:
            self._log_ns = max(self._log_ns, round(t * 1e9))
        return self._log_ns

    def _transforms(self, t: float) -> None:
        if t - self._tf_at >= TF_EVERY_S or t < self._tf_at:
            self.tf_channel.log(
                scene.camera_transforms(self.cfg.cameras, t), log_time=self._log_time(t)
            )
            self._tf_at = t

    # --- inputs ---------------------------------------------------------------------------
    def skeleton(self, persons: Sequence[Mapping[str, Any]]) -> None:
        """The people of a skeleton message or fused line (drawn with the next scene)."""
        self.persons = [p for p in persons if isinstance(p, Mapping)]

    def zones(self, message: Mapping[str, Any], payload: bytes | None = None) -> None:
        """A zones message: logged as it is (``payload``, else re-encoded), kept for the
        zones' colours."""
        self.zones_message = message
        t = t_of(message)
        data = payload if payload is not None else json.dumps(message).encode()
        self.zones_channel.log(data, log_time=self._log_time(t))

    def status(self, payload: bytes, t: float) -> None:
        self.status_channel.log(payload, log_time=self._log_time(t))

    def observation(self, obs: Observation) -> None:
        channel = self.camera_channels.get(obs.camera)
        if channel is not None:
            channel.log(scene.observation_update(obs, obs.t), log_time=self._log_time(obs.t))

    def robot_state(self, state: RobotState) -> None:
        self.robot = state

    def telegram(self, decoded: Mapping[str, Any]) -> None:
        if self.telegram_channel is not None:
            self.telegram_channel.log(json.dumps(decoded).encode())

    # --- the scene ------------------------------------------------------------------------
    def _zone_entities(self, t: float, note: str) -> list[tuple[str, SceneEntity]]:
        safety = self.cfg.safety
        msg = self.zones_message or {}
        name = msg.get("zone_set")
        if not isinstance(name, str) or name not in safety.sets():
            if isinstance(name, str) and name:
                note = note or f"the daemon's zone set {name!r} is not in this config"
            name = safety.zone_set
        raw = msg.get("zones")
        items: list[Any] = raw if isinstance(raw, list) else []
        out = []
        for k, zone in enumerate(safety.zones_of(name)):
            item = items[k] if k < len(items) and isinstance(items[k], Mapping) else {}
            state, dist = "unknown", None
            if not note and item.get("name") == zone.name:
                if item.get("state") in scene.STATE_COLOURS:
                    state = str(item["state"])
                d = item.get("distance_m")
                dist = float(d) if is_number(d) else None
            out.append((zone.name, scene.zone_entity(zone, state, dist, t, note)))
        return out

    def scene(self, t: float, note: str = "") -> SceneUpdate:
        """Log one scene at ``t``: every person with joints, the active set's zones in
        their states (all grey, with ``note``, when the view cannot vouch for them), the
        robot, the cameras; entities shown before and gone now are deleted."""
        entities: dict[str, SceneEntity] = {}
        if not note:
            for person in self.persons:
                e = scene.person_entity(person, t)
                if e is not None:
                    entities[scene.person_id(person)] = e
                    radius = scene.radius_entity(person, t)
                    if radius is not None:
                        entities[f"{scene.person_id(person)}/radius"] = radius
        for zone, e in self._zone_entities(t, note):
            entities[f"zone/{zone}"] = e
        if self.robot is not None and len(self.robot.points) >= 2:
            entities["robot"] = scene.robot_entity(self.robot.points, self.robot.radii, t)
        for c in self.cfg.cameras:
            entities[f"camera/{c.name}"] = scene.camera_entity(c, t)
        ids = set(entities)
        update = SceneUpdate(
            deletions=scene.deletions(sorted(self.shown - ids), t), entities=list(entities.values())
        )
        self._transforms(t)
        self.scene_channel.log(update, log_time=self._log_time(t))
        self.shown = ids
        self.scenes += 1
        return update

    def fused_line(self, line: Mapping[str, Any]) -> None:
        """One line of ``skelfuse fuse``: its people (a heartbeat line keeps the last
        ones), its zones message, and one scene at its ``t``."""
        persons = line.get("persons")
        if isinstance(persons, list):
            self.skeleton(persons)
        zones = line.get("zones")
        if isinstance(zones, Mapping):
            self.zones(zones)
        self.scene(t_of(line))


def t_of(message: Mapping[str, Any]) -> float:
    """A message's ``t`` (Unix seconds), NaN when it has none that is a number."""
    t = message.get("t")
    return float(t) if is_number(t) else math.nan
