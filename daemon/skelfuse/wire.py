"""The Zenoh side of skelfuse in one place: key expressions, schema names, session config.

Sources (the ``zenoh`` camera source), outputs (the publisher) and tools (``watch``,
``camera-node``) all speak these, so a key is spelt once. ``<cell>`` is ``[cell] name``.
Versions live in the encoding (``application/json;skelfuse.skeleton/3``), never in keys.
"""

from __future__ import annotations

import json

import zenoh

from skelfuse.config import ZenohConfig

SKELETON_SCHEMA = "skelfuse.skeleton/3"
STATUS_SCHEMA = "skelfuse.status/1"
OBSERVATION_SCHEMA = "skelfuse.observation/1"
CLOCK_SCHEMA = "skelfuse.clock/1"
ZONES_SCHEMA = "skelfuse.zones/2"


def skeleton_key(cell: str) -> str:
    return f"skelfuse/{cell}/skeleton"


def status_key(cell: str) -> str:
    return f"skelfuse/{cell}/status"


def zones_key(cell: str) -> str:
    """Every fused frame: the state of each zone of the active set."""
    return f"skelfuse/{cell}/zones"


def zone_set_key(cell: str) -> str:
    """Put a zone set's name (UTF-8) here to make it the active one."""
    return f"skelfuse/{cell}/zone-set"


def reset_key(cell: str) -> str:
    """An operator's signed reset of a latched zone (:mod:`skelfuse.safety.reset`)."""
    return f"skelfuse/{cell}/reset"


def robot_state_key(cell: str) -> str:
    """The robot's link end points and radii (separation monitoring)."""
    return f"skelfuse/{cell}/robot/state"


def alive_key(cell: str) -> str:
    return f"skelfuse/{cell}/alive"


def observation_key(cell: str, camera: str = "*") -> str:
    """Every frame of one camera (``*``: of all cameras) in the observation format."""
    return f"skelfuse/{cell}/camera/{camera}/observation"


def camera_of_observation_key(key: str) -> str:
    """The camera name of an observation key (``skelfuse/<cell>/camera/<name>/observation``)."""
    parts = key.split("/")
    return parts[3] if len(parts) == 5 and parts[2] == "camera" else ""


def node_key(cell: str, node: str, what: str) -> str:
    """A camera node's own keys: ``clock`` (queryable), ``status``, ``alive``."""
    return f"skelfuse/{cell}/node/{node}/{what}"


def clock_key(cell: str, node: str = "*") -> str:
    """A camera node's clock queryable: replies ``{"t": Unix seconds}`` (its wall clock)."""
    return node_key(cell, node, "clock")


def node_of_clock_key(key: str) -> str:
    parts = key.split("/")
    return parts[3] if len(parts) == 5 and parts[2] == "node" else ""


def json_encoding(schema: str) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_JSON.with_schema(schema)


def session_config(z: ZenohConfig, listen: bool = True) -> zenoh.Config:
    """The Zenoh config: the JSON5 file as written when given (TLS, access control, its own
    mode and endpoints: nothing here overrides it), else mode and endpoints from
    ``[zenoh]`` with scouting off.

    ``listen=False`` (a watcher) connects to the configured endpoints instead of
    listening on them.
    """
    if z.config is not None:
        from skelfuse.credentials import load_zenoh_config

        return load_zenoh_config(z.config)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(z.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # Room for bursts (16 batches instead of 2) and up to 5 ms before a put on a full
    # queue drops, so a briefly starved machine does not lose skeletons; a put never
    # waits longer, and an absent peer has no queue to wait on.
    conf.insert_json5("transport/link/tx/queue/size/data", "16")
    conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", "5000")
    listen_at = z.listen if listen else ()
    connect_to = z.connect if listen else (z.connect or z.listen)
    if listen_at:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen_at)))
    if connect_to:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect_to)))
    return conf


def open_session(z: ZenohConfig, listen: bool = True) -> zenoh.Session:
    return zenoh.open(session_config(z, listen))
