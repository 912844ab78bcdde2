"""A Foxglove layout for a cell (``skelfuse view --layout OUT.json``): the 3D panel on the
world frame with the scene and every camera's channel, the zones' states over time, the
daemon's status as a table and the cameras' data age as a plot.

Written in the layout file format that both the Foxglove app and Lichtblick import
(``configById`` plus a ``layout`` tree of splits); every path is on log (receive) time,
so the same layout serves the live view and a recording.
"""

from __future__ import annotations

import json
from typing import Any

from skelfuse.config import CellConfig
from skelfuse.view.writer import SCENE_TOPIC, STATUS_TOPIC, ZONES_TOPIC, camera_topic

THREE_D, STATES, STATUS, AGE = "3D!skelfuse", "StateTransitions!zones", "Table!status", "Plot!age"


def _series(value: str, label: str) -> dict[str, Any]:
    return {"value": value, "label": label, "enabled": True, "timestampMethod": "receiveTime"}


def layout(cfg: CellConfig) -> dict[str, Any]:
    """The layout of ``cfg``'s cell (its cameras, its start zone set's slots)."""
    topics = [SCENE_TOPIC, *(camera_topic(c.name) for c in cfg.cameras)]
    zones = cfg.safety.zones_of(cfg.safety.zone_set)
    three_d = {
        "cameraState": {
            "distance": 6.0,
            "perspective": True,
            "phi": 55.0,
            "thetaOffset": 200.0,
            "target": [0.0, 0.0, 0.0],
            "targetOffset": [0.0, 0.5, 1.0],
            "targetOrientation": [0.0, 0.0, 0.0, 1.0],
            "fovy": 45.0,
            "near": 0.05,
            "far": 100.0,
        },
        "followMode": "follow-none",
        "followTf": "world",
        "scene": {"transforms": {"showLabel": True}},
        "transforms": {},
        "topics": {t: {"visible": True} for t in topics},
        "layers": {
            "grid": {
                "layerId": "foxglove.Grid",
                "instanceId": "grid",
                "label": "Floor (1 m)",
                "visible": True,
                "frameLocked": True,
                "frameId": "world",
                "size": 10,
                "divisions": 10,
                "lineWidth": 1,
                "color": "#248eff66",
                "position": [0.0, 0.0, 0.0],
                "rotation": [0.0, 0.0, 0.0],
                "order": 1,
            }
        },
    }
    states = {
        "paths": [
            _series(f"{ZONES_TOPIC}.state", "cell"),
            *(_series(f"{ZONES_TOPIC}.zones[{k}].state", z.name) for k, z in enumerate(zones)),
        ],
        "isSynced": True,
    }
    age = {
        "paths": [
            _series(f"{STATUS_TOPIC}.cameras.{c.name}.age_ms", f"{c.name} data age (ms)")
            for c in cfg.cameras
        ],
        "showLegend": True,
        "legendDisplay": "floating",
        "isSynced": True,
        "xAxisVal": "timestamp",
        "minYValue": 0,
    }
    return {
        "configById": {
            THREE_D: three_d,
            STATES: states,
            STATUS: {"topicPath": STATUS_TOPIC},
            AGE: age,
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "direction": "row",
            "splitPercentage": 65,
            "first": THREE_D,
            "second": {
                "direction": "column",
                "splitPercentage": 30,
                "first": STATES,
                "second": {
                    "direction": "column",
                    "splitPercentage": 60,
                    "first": STATUS,
                    "second": AGE,
                },
            },
        },
    }


def layout_json(cfg: CellConfig) -> str:
    return json.dumps(layout(cfg), indent=2) + "\n"
